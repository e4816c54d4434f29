# The MADDPG family's search space: one study per learner, the same budget for each.
#   ldectl tune tune/maddpg-family.yaml --algo gat-maddpg
spec_version: 1
name: maddpg-family
description: >-
  Learning rates, batch, update ratio, exploration, soft-update rate and discount, the local critic's
  beta and lambda (LDE-MADDPG only), the progress-shaping gains and target smoothing, for lde-maddpg,
  gat-maddpg and maddpg on s7 with diamond-9.
base:
  scenario: s7
  formation: diamond-9
  training:
    eval_every: 15000
space:
  # batch × updates per step sets a trial's cost: at most twice the defaults' (64 × 4), so 8 trials of one learner fit
  # about an hour on a 2-core machine (batch 512 × 4 updates took 40 min for one LDE-MADDPG trial).
  algorithm.lr_actor: {kind: log_uniform, low: 1.0e-4, high: 3.0e-3}
  algorithm.lr_critic: {kind: log_uniform, low: 3.0e-4, high: 3.0e-3}
  algorithm.batch_size: {kind: categorical, choices: [32, 64, 128]}
  algorithm.tau: {kind: log_uniform, low: 0.002, high: 0.05}
  algorithm.gamma: {kind: categorical, choices: [0.95, 0.97, 0.99]}
  algorithm.beta: {kind: uniform, low: 0.0, high: 1.0, algos: [lde-maddpg]}
  algorithm.lam: {kind: log_uniform, low: 0.1, high: 3.0, algos: [lde-maddpg]}
  algorithm.shaping.far_gain: {kind: uniform, low: 0.0, high: 0.3}
  algorithm.shaping.near_gain: {kind: uniform, low: 0.0, high: 2.0}
  algorithm.target_noise: {kind: uniform, low: 0.0, high: 0.3}
  training.updates_per_step: {kind: categorical, choices: [1.0, 2.0, 4.0]}
  training.noise_start: {kind: uniform, low: 0.1, high: 0.5}
  training.random_action_prob: {kind: uniform, low: 0.0, high: 0.3}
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
