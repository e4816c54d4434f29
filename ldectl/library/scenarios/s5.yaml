spec_version: 1
name: s5
description: "Paper S5: S1's sphere moving at constant velocity (1.2, 0.8, 0) m/s."
obstacles:
  - position: [30, 30, 60]
    motion: {kind: linear, velocity: [1.2, 0.8, 0.0]}
