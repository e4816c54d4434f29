# The on-policy learners' search space: one study per learner, the same budget as the MADDPG family's.
#   ldectl tune tune/on-policy.yaml --algo mappo      (also ippo, tarmac, coma)
spec_version: 1
name: on-policy
description: >-
  Learning rates, discount, rollout length, passes and minibatches, PPO's clip and GAE lambda, the entropy
  weight, COMA's TD(lambda) and target interval, and the progress-shaping gains, for mappo, ippo, tarmac and
  coma on s7 with diamond-9. Ranges bracket the reference implementations' defaults (docs/on-policy.md).
base:
  scenario: s7
  formation: diamond-9
  training:
    eval_every: 15000
space:
  algorithm.lr_actor: {kind: log_uniform, low: 1.0e-4, high: 3.0e-3}
  algorithm.lr_critic: {kind: log_uniform, low: 1.0e-4, high: 3.0e-3}
  algorithm.gamma: {kind: categorical, choices: [0.95, 0.97, 0.99]}
  algorithm.rollout_steps: {kind: categorical, choices: [20, 40, 80]}
  algorithm.minibatches: {kind: categorical, choices: [1, 2, 4]}
  algorithm.epochs: {kind: categorical, choices: [5, 10, 15], algos: [mappo, ippo, tarmac]}
  algorithm.clip: {kind: uniform, low: 0.1, high: 0.3, algos: [mappo, ippo, tarmac]}
  algorithm.gae_lambda: {kind: uniform, low: 0.9, high: 1.0, algos: [mappo, ippo, tarmac]}
  algorithm.entropy_coef: {kind: log_uniform, low: 1.0e-4, high: 3.0e-2}
  algorithm.td_lambda: {kind: uniform, low: 0.6, high: 1.0, algos: [coma]}
  algorithm.target_update_interval: {kind: categorical, choices: [5, 20, 80], algos: [coma]}
  algorithm.shaping.far_gain: {kind: uniform, low: 0.0, high: 0.3}
  algorithm.shaping.near_gain: {kind: uniform, low: 0.0, high: 2.0}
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
