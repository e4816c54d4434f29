spec_version: 1
name: s4
description: "Paper S4: four static spheres on a horizontal circle of radius 15 m around (30, 30, 60)."
obstacles:
  - position: [45, 30, 60]
  - position: [30, 45, 60]
  - position: [15, 30, 60]
  - position: [30, 15, 60]
