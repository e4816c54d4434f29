spec_version: 1
name: s2
description: "Paper S2: two static spheres."
obstacles:
  - position: [30, 30, 60]
  - position: [50, 30, 60]
