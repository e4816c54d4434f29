spec_version: 1
name: maddpg-s7
description: Best trial (6) of study maddpg-family-maddpg, value 0.0967.
algorithm: maddpg
values:
  algorithm.lr_actor: 0.0013817079636027371
  algorithm.lr_critic: 0.00031584235664130946
  algorithm.batch_size: 128
  algorithm.tau: 0.02808480069551265
  algorithm.gamma: 0.99
  algorithm.shaping.far_gain: 0.14352974398185492
  algorithm.shaping.near_gain: 1.4741764313234325
  algorithm.target_noise: 0.05892901001693057
  training.updates_per_step: 4.0
  training.noise_start: 0.11373836591709502
  training.random_action_prob: 0.21280112199737378
study:
  name: maddpg-family-maddpg
  best_trial: 6
  best_value: 0.09666666666666668
  trials:
    complete: 7
    pruned: 1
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
