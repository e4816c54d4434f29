spec_version: 1
name: s9
description: "Ours: S3 with the (50, 30, 60) sphere circling that point in the horizontal plane, radius 6 m, 0.2 rad/s."
obstacles:
  - position: [30, 30, 60]
  - position: [50, 30, 60]
    motion: {kind: circular, radius: 6.0, omega: 0.2, plane: xy}
  - position: [30, 50, 60]
