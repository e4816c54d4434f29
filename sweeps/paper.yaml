# The paper's whole experiment as one sweep (see docs/sweeps.md):
#
#   comparison      every learner on each of the eight paper scenarios, three seeds each, flown on its own
#                   scenario (figure 7: collision and completion per scenario) and on 100 seeded random
#                   scenarios (the random-scenario table: flight time, energy, completion, collision, response);
#   ablation        LDE-MADDPG with the reward presets A-E of paper table 5 on the same scenarios and seeds
#                   (preset A is the comparison's LDE-MADDPG: those cells share their runs);
#   generalisation  LDE-MADDPG trained on s7 with the 9-drone diamond, flown on 12, 25 and 40 drones
#                   (its cells are the comparison's s7 runs, so they cost only the extra evaluations).
#
# Every run has the default budget of `ldectl train` (150k frames, about 10 minutes on 2 cores).
#
#   ldectl sweep run sweeps/paper.yaml                     # on this machine, cores / 2 runs at a time
#   ldectl sweep run sweeps/paper.yaml --executor slurm    # one SLURM job array
#   ldectl report sweeps/paper.yaml --out report/
spec_version: 1
kind: sweep
name: paper
description: "LDE-MADDPG and its baselines on the paper's scenarios, the reward ablation and swarm-size generalisation."

base:
  formation: diamond-9
  device: auto

grids:
  comparison:
    role: comparison
    axes:
      # The paper's full comparison set adds mappo, ippo, tarmac, coma, qmix, vdn and roma: add each here
      # once `ldectl train --algo NAME` knows it (validate names the learners this ldectl trains).
      algorithm: [lde-maddpg, gat-maddpg, maddpg]
      scenario: [s1, s2, s3, s4, s5, s6, s7, s8]
      seed: [0, 1, 2]
    evaluate:
      - {scenario: own, episodes: 100}
      - {random: 100}

  ablation:
    role: ablation
    axes:
      reward: [A, B, C, D, E]
      scenario: [s1, s2, s3, s4, s5, s6, s7, s8]
      seed: [0, 1, 2]
    evaluate:
      - {scenario: own, episodes: 100}

  generalisation:
    role: generalisation
    axes:
      scenario: [s7]
      seed: [0, 1, 2]
    evaluate:
      - {formation: [own, rectangle-12, grid-25, grid-40], episodes: 100}

resources:
  cpus: 2
  mem_gb: 4
  time_min: 60
