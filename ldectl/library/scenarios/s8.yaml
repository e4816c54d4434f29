spec_version: 1
name: s8
description: "Paper S8: S3 with the (30, 30, 60) sphere on a random walk, 1.2 m/s, heading redrawn with p = 0.5 per step."
obstacles:
  - position: [30, 30, 60]
    motion: {kind: random_walk, speed: 1.2, turn_probability: 0.5}
  - position: [50, 30, 60]
  - position: [30, 50, 60]
