spec_version: 1
name: fast
description: "Hard because the obstacles are fast: five spheres at 2.5-4.8 m/s (the paper's limit is 1.5), one flying down the corridor at the swarm and one timed to cross its path, so a drone that dodges late is hit."
obstacles:
  - {position: [11.6, 48.4, 60.0], motion: {kind: linear, velocity: [2.83, -2.83, 0.0]}}
  - position: [50, 30, 60]
    motion: {kind: harmonic, amplitude: 8.0, omega: 0.6, axis: [0, 0, 1]}
  - position: [30, 50, 60]
    motion: {kind: circular, radius: 6.0, omega: 0.75, plane: xz}
  - {position: [46.0, 46.0, 90.0], radius: 4.0, motion: {kind: linear, velocity: [-1.18, -1.18, -2.5]}}
  - {position: [20.0, 20.0, 35.0], radius: 4.0, motion: {kind: random_walk, speed: 2.5, turn_probability: 0.3}}
