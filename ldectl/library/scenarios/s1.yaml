spec_version: 1
name: s1
description: "Paper S1: one static sphere between spawn and goal."
obstacles:
  - position: [30, 30, 60]
