# The value-based learners' search space: one study per learner, the same budget as the MADDPG family's.
#   ldectl tune tune/value-based.yaml --algo qmix      (also vdn, roma)
spec_version: 1
name: value-based
description: >-
  Learning rate, discount, TD(lambda), target interval, the epsilon anneal, the update ratio, the mixer's width
  (QMIX, ROMA) and the progress-shaping gains, for qmix, vdn and roma on s7 with diamond-9. Ranges bracket
  pymarl's defaults (docs/value-based.md).
base:
  scenario: s7
  formation: diamond-9
  training:
    eval_every: 15000
space:
  algorithm.lr: {kind: log_uniform, low: 1.0e-4, high: 3.0e-3}
  algorithm.gamma: {kind: categorical, choices: [0.95, 0.97, 0.99]}
  algorithm.td_lambda: {kind: uniform, low: 0.0, high: 0.9}
  algorithm.target_update_interval: {kind: categorical, choices: [50, 200, 800]}
  algorithm.epsilon_anneal_frames: {kind: categorical, choices: [10000, 25000, 50000]}
  algorithm.mixing_embed_dim: {kind: categorical, choices: [16, 32, 64], algos: [qmix, roma]}
  algorithm.shaping.far_gain: {kind: uniform, low: 0.0, high: 0.3}
  algorithm.shaping.near_gain: {kind: uniform, low: 0.0, high: 2.0}
  training.updates_per_step: {kind: categorical, choices: [0.5, 1.0, 2.0, 4.0]}
objective:
  scenarios: [s7]
  episodes: 100
  seed: 3000000
budget:
  trials: 8
  frames_per_trial: 75000
pruning:
  pruner: median
  startup_trials: 4
  warmup_frames: 60000
