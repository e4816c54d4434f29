spec_version: 1
name: crossing
description: "Hard because the traffic crosses: two sheets of fifteen 2.5 m spheres (3 rows of 5, 7 m apart along the motion, 6 m across) sweep through the corridor at 3 and 3.5 m/s in opposite directions just as the swarm reaches them (about 35 % and 65 % of the way); only moving gaps of 1-2 m lead through."
observation: {max_obstacles: 8}
obstacles:
  - {position: [0.62, 39.51, 45.97], radius: 2.5, motion: {kind: linear, velocity: [2.12, -2.12, 0.00]}}
  - {position: [5.57, 34.56, 45.97], radius: 2.5, motion: {kind: linear, velocity: [2.12, -2.12, 0.00]}}
  - {position: [10.52, 29.61, 45.97], radius: 2.5, motion: {kind: linear, velocity: [2.12, -2.12, 0.00]}}
  - {position: [15.47, 24.66, 45.97], radius: 2.5, motion: {kind: linear, velocity: [2.12, -2.12, 0.00]}}
  - {position: [20.42, 19.71, 45.97], radius: 2.5, motion: {kind: linear, velocity: [2.12, -2.12, 0.00]}}
  - {position: [4.15, 43.05, 42.65], radius: 2.5, motion: {kind: linear, velocity: [2.12, -2.12, 0.00]}}
  - {position: [9.10, 38.10, 42.65], radius: 2.5, motion: {kind: linear, velocity: [2.12, -2.12, 0.00]}}
  - {position: [14.05, 33.15, 42.65], radius: 2.5, motion: {kind: linear, velocity: [2.12, -2.12, 0.00]}}
  - {position: [19.00, 28.20, 42.65], radius: 2.5, motion: {kind: linear, velocity: [2.12, -2.12, 0.00]}}
  - {position: [23.95, 23.25, 42.65], radius: 2.5, motion: {kind: linear, velocity: [2.12, -2.12, 0.00]}}
  - {position: [7.69, 46.58, 39.33], radius: 2.5, motion: {kind: linear, velocity: [2.12, -2.12, 0.00]}}
  - {position: [12.64, 41.63, 39.33], radius: 2.5, motion: {kind: linear, velocity: [2.12, -2.12, 0.00]}}
  - {position: [17.59, 36.68, 39.33], radius: 2.5, motion: {kind: linear, velocity: [2.12, -2.12, 0.00]}}
  - {position: [22.54, 31.73, 39.33], radius: 2.5, motion: {kind: linear, velocity: [2.12, -2.12, 0.00]}}
  - {position: [27.49, 26.78, 39.33], radius: 2.5, motion: {kind: linear, velocity: [2.12, -2.12, 0.00]}}
  - {position: [49.98, 23.75, 81.67], radius: 2.5, motion: {kind: linear, velocity: [-2.47, 2.47, 0.00]}}
  - {position: [54.93, 18.80, 81.67], radius: 2.5, motion: {kind: linear, velocity: [-2.47, 2.47, 0.00]}}
  - {position: [59.88, 13.85, 81.67], radius: 2.5, motion: {kind: linear, velocity: [-2.47, 2.47, 0.00]}}
  - {position: [64.83, 8.90, 81.67], radius: 2.5, motion: {kind: linear, velocity: [-2.47, 2.47, 0.00]}}
  - {position: [69.78, 3.95, 81.67], radius: 2.5, motion: {kind: linear, velocity: [-2.47, 2.47, 0.00]}}
  - {position: [53.52, 27.28, 78.35], radius: 2.5, motion: {kind: linear, velocity: [-2.47, 2.47, 0.00]}}
  - {position: [58.47, 22.33, 78.35], radius: 2.5, motion: {kind: linear, velocity: [-2.47, 2.47, 0.00]}}
  - {position: [63.42, 17.38, 78.35], radius: 2.5, motion: {kind: linear, velocity: [-2.47, 2.47, 0.00]}}
  - {position: [68.37, 12.43, 78.35], radius: 2.5, motion: {kind: linear, velocity: [-2.47, 2.47, 0.00]}}
  - {position: [73.32, 7.48, 78.35], radius: 2.5, motion: {kind: linear, velocity: [-2.47, 2.47, 0.00]}}
  - {position: [57.05, 30.82, 75.03], radius: 2.5, motion: {kind: linear, velocity: [-2.47, 2.47, 0.00]}}
  - {position: [62.00, 25.87, 75.03], radius: 2.5, motion: {kind: linear, velocity: [-2.47, 2.47, 0.00]}}
  - {position: [66.95, 20.92, 75.03], radius: 2.5, motion: {kind: linear, velocity: [-2.47, 2.47, 0.00]}}
  - {position: [71.90, 15.97, 75.03], radius: 2.5, motion: {kind: linear, velocity: [-2.47, 2.47, 0.00]}}
  - {position: [76.85, 11.02, 75.03], radius: 2.5, motion: {kind: linear, velocity: [-2.47, 2.47, 0.00]}}
