spec_version: 1
name: s7
description: "Paper S7: S3 with the (50, 30, 60) sphere at z(t) = 60 + 8 sin(0.2 pi t)."
obstacles:
  - position: [30, 30, 60]
  - position: [50, 30, 60]
    motion: {kind: harmonic, amplitude: 8.0, omega: 0.6283185307179586, axis: [0, 0, 1]}
  - position: [30, 50, 60]
