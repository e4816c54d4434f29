spec_version: 1
name: s3
description: "Paper S3: three static spheres."
obstacles:
  - position: [30, 30, 60]
  - position: [50, 30, 60]
  - position: [30, 50, 60]
