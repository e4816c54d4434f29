spec_version: 1
name: s6
description: "Paper S6: S3 with the (30, 50, 60) sphere oscillating along z, A = 8 m, omega = 0.1 pi rad/s (numbers ours)."
obstacles:
  - position: [30, 30, 60]
  - position: [50, 30, 60]
  - position: [30, 50, 60]
    motion: {kind: harmonic, amplitude: 8.0, omega: 0.3141592653589793, axis: [0, 0, 1]}
