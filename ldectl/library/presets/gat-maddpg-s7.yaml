spec_version: 1
name: gat-maddpg-s7
description: Best trial (0) of study maddpg-family-gat-maddpg, value 0.0000.
algorithm: gat-maddpg
values:
  algorithm.lr_actor: 0.001
  algorithm.lr_critic: 0.001
  algorithm.batch_size: 64
  algorithm.tau: 0.01
  algorithm.gamma: 0.95
  algorithm.shaping.far_gain: 0.08
  algorithm.shaping.near_gain: 1.0
  algorithm.target_noise: 0.1
  training.updates_per_step: 4.0
  training.noise_start: 0.3
  training.random_action_prob: 0.1
study:
  name: maddpg-family-gat-maddpg
  best_trial: 0
  best_value: 0.0
  trials:
    complete: 8
  budget:
    trials: 8
    frames_per_trial: 75000
  objective:
    metric: completion_minus_collision
    scenarios: [s7]
    random: null
    episodes: 100
    seed: 3000000
    checkpoint: best
