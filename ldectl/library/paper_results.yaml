# What the LDE-MADDPG paper reports, printed by `ldectl report` beside our numbers.
# Rates are fractions. Each claim is one of: value, pm (mean and std), range (low and high over the
# scenarios named), at_least, at_most. `source` is the paper's section and figure.
schema: 1
paper: "LDE-MADDPG: Locally-decoupled and Embedding-enhanced MADDPG for drone swarm obstacle avoidance"
claims:
  # V.D, figure 7: collision rate per scenario, as a range over the static (s1-s4) and dynamic (s5-s8) scenarios
  - {part: comparison, metric: collision_rate, scenarios: [s1, s2, s3, s4], subject: lde-maddpg, range: [0.021, 0.042], source: "§V.D, Fig. 7(a)"}
  - {part: comparison, metric: collision_rate, scenarios: [s1, s2, s3, s4], subject: gat-maddpg, range: [0.056, 0.089], source: "§V.D, Fig. 7(a)"}
  - {part: comparison, metric: collision_rate, scenarios: [s1, s2, s3, s4], subject: tarmac, range: [0.073, 0.114], source: "§V.D, Fig. 7(a)"}
  - {part: comparison, metric: collision_rate, scenarios: [s1, s2, s3, s4], subject: maddpg, range: [0.127, 0.186], source: "§V.D, Fig. 7(a)"}
  - {part: comparison, metric: collision_rate, scenarios: [s1, s2, s3, s4], subject: qmix, range: [0.145, 0.203], source: "§V.D, Fig. 7(a)"}
  - {part: comparison, metric: collision_rate, scenarios: [s5, s6, s7, s8], subject: lde-maddpg, range: [0.038, 0.072], source: "§V.D, Fig. 7(b)"}
  - {part: comparison, metric: collision_rate, scenarios: [s5, s6, s7, s8], subject: qmix, range: [0.275, 0.342], source: "§V.D, Fig. 7(b)"}
  # V.E, figure 8: 100 random scenarios
  - {part: random, metric: flight_time_s, subject: lde-maddpg, pm: [22.3, 1.2], source: "§V.E, Fig. 8"}
  - {part: random, metric: energy_kj, subject: lde-maddpg, pm: [9.8, 0.6], source: "§V.E, Fig. 8"}
  - {part: random, metric: completion_rate, subject: lde-maddpg, value: 0.975, source: "§V.E, Fig. 8"}
  - {part: random, metric: flight_time_s, subject: gat-maddpg, value: 25.4, source: "§V.E, Fig. 8"}
  - {part: random, metric: energy_kj, subject: gat-maddpg, value: 10.5, source: "§V.E, Fig. 8"}
  - {part: random, metric: completion_rate, subject: gat-maddpg, value: 0.941, source: "§V.E, Fig. 8"}
  - {part: random, metric: completion_rate, subject: tarmac, value: 0.903, source: "§V.E, Fig. 8"}
  - {part: random, metric: flight_time_s, subject: qmix, value: 39.2, source: "§V.E, Fig. 8"}
  # V.C, figure 6: reward ablation (presets of table 5; the prose attaches these numbers to the presets named)
  - {part: ablation, metric: response_time_s, subject: A, range: [0.32, 0.42], source: "§V.C, Fig. 6(a)"}
  - {part: ablation, metric: response_time_s, subject: C, at_least: 0.68, source: "§V.C, Fig. 6(a)",
     note: "the prose's order of removal differs from table 5: there, C is the first preset without the obstacle penalty"}
  - {part: ablation, metric: completion_rate, subject: A, at_least: 0.92, source: "§V.C, Fig. 6(b)", note: "in every scenario"}
  - {part: ablation, metric: completion_rate, subject: C, at_least: 0.587, source: "§V.C, Fig. 6(b)",
     note: "as low as 58.7 % in the complex dynamic scenarios"}
  # V.A, figure 4: training on s7 with the 9-drone diamond
  - {part: training, metric: swarm_reward_positive_episode, subject: lde-maddpg, value: 94, source: "§V.A, Fig. 4(b)",
     note: "the swarm reward turns positive near training episode 94 of 200"}
