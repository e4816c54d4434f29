# One LDE-MADDPG policy for swarms of 9 to 25 drones on random scenarios (docs/swarm-sizes.md).
spec_version: 1
name: mixed-9-25
scenario: random
formation: diamond-9
formations:
  draw: weighted
  members:
    - formation: diamond-9
      weight: 2
    - formation: circle-16
      weight: 2
    - formation: grid-25
      weight: 2
    - generate: grid
      counts: [9, 25]
    - generate: circle
      counts: [9, 25]
budget: {steps: 120000}
training:
  eval_every: 20000
  eval_episodes: 40
  held_out_formations: [grid-40]
