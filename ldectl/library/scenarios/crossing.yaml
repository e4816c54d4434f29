spec_version: 1
name: crossing
description: "Hard because the traffic crosses: two streams of five 2.5 m spheres, 9 m apart, cross the corridor at 3 and 3.5 m/s in opposite directions just as the swarm reaches them (35 % and 65 % of the way)."
obstacles:
  - {position: [0.27, 46.93, 42.65], radius: 2.5, motion: {kind: linear, velocity: [2.12, -2.12, 0.00]}}
  - {position: [6.63, 40.57, 42.65], radius: 2.5, motion: {kind: linear, velocity: [2.12, -2.12, 0.00]}}
  - {position: [12.99, 34.21, 42.65], radius: 2.5, motion: {kind: linear, velocity: [2.12, -2.12, 0.00]}}
  - {position: [19.36, 27.84, 42.65], radius: 2.5, motion: {kind: linear, velocity: [2.12, -2.12, 0.00]}}
  - {position: [25.72, 21.48, 42.65], radius: 2.5, motion: {kind: linear, velocity: [2.12, -2.12, 0.00]}}
  - {position: [50.69, 30.11, 78.35], radius: 2.5, motion: {kind: linear, velocity: [-2.47, 2.47, 0.00]}}
  - {position: [57.05, 23.75, 78.35], radius: 2.5, motion: {kind: linear, velocity: [-2.47, 2.47, 0.00]}}
  - {position: [63.42, 17.38, 78.35], radius: 2.5, motion: {kind: linear, velocity: [-2.47, 2.47, 0.00]}}
  - {position: [69.78, 11.02, 78.35], radius: 2.5, motion: {kind: linear, velocity: [-2.47, 2.47, 0.00]}}
  - {position: [76.14, 4.66, 78.35], radius: 2.5, motion: {kind: linear, velocity: [-2.47, 2.47, 0.00]}}
