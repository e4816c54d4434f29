# GAT-MADDPG with the shared values of the shipped lde-maddpg-s7 preset (its beta and lambda dropped: GAT-MADDPG has no
# local critic). It asks whether the values that make LDE-MADDPG fly s7 also make GAT-MADDPG fly it; see docs/tuning.md.
#   ldectl train --config benchmarks/tuning/gat-with-lde-preset.yaml --seeds 1-3 --steps 75000
spec_version: 1
scenario: s7
formation: diamond-9
algorithm:
  kind: gat-maddpg
  lr_actor: 0.00247759517096838
  lr_critic: 0.0014419212885994892
  batch_size: 128
  tau: 0.002427848551015916
  gamma: 0.97
  shaping: {far_gain: 0.10911323128278679, near_gain: 1.1403935408357593}
  target_noise: 0.1315804540386961
training:
  updates_per_step: 1.0
  noise_start: 0.1645238071539985
  random_action_prob: 0.19593249763961954
