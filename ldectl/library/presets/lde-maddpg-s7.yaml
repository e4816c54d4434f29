spec_version: 1
name: lde-maddpg-s7
description: Best trial (3) of study maddpg-family-lde-maddpg, value 1.0000.
algorithm: lde-maddpg
values:
  algorithm.lr_actor: 0.00247759517096838
  algorithm.lr_critic: 0.0014419212885994892
  algorithm.batch_size: 128
  algorithm.tau: 0.002427848551015916
  algorithm.gamma: 0.97
  algorithm.beta: 0.1289262976548533
  algorithm.lam: 0.2923653641656045
  algorithm.shaping.far_gain: 0.10911323128278679
  algorithm.shaping.near_gain: 1.1403935408357593
  algorithm.target_noise: 0.1315804540386961
  training.updates_per_step: 1.0
  training.noise_start: 0.1645238071539985
  training.random_action_prob: 0.19593249763961954
study:
  name: maddpg-family-lde-maddpg
  best_trial: 3
  best_value: 1.0
  trials:
    complete: 4
    pruned: 4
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
