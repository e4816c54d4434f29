spec_version: 1
name: dense
description: "Hard because there is little room: 16 spheres of 2.7-4 m (episode 1 of random-dense, frozen), four of them static, the rest drifting at up to 1.5 m/s, fill the corridor."
observation: {max_obstacles: 8}
obstacles:
  - {position: [20.87, 10.88, 21.52], radius: 3.76, motion: {kind: random_walk, speed: 1.431, turn_probability: 0.5}}
  - {position: [9.77, 17.1, 18.33], radius: 3.28, motion: {kind: random_walk, speed: 0.42, turn_probability: 0.5}}
  - {position: [37.87, 39.22, 88.07], radius: 3.5, motion: {kind: harmonic, amplitude: 6.086, omega: 0.1663, phase: 3.8519, axis: [-0.1869, -0.9207, 0.3427]}}
  - {position: [29.61, 26.7, 44.28], radius: 2.97}
  - {position: [19.17, 29.52, 38.61], radius: 3.52, motion: {kind: linear, velocity: [0.507, 0.113, 0.238]}}
  - {position: [45.48, 50.16, 90.86], radius: 3.49, motion: {kind: harmonic, amplitude: 2.55, omega: 0.0172, phase: 4.9624, axis: [0.2533, -0.1763, -0.9512]}}
  - {position: [16.44, 24.52, 29.06], radius: 3.31, motion: {kind: linear, velocity: [0.389, 0.688, -0.187]}}
  - {position: [43.29, 38.2, 73.28], radius: 3.23}
  - {position: [31.19, 31.74, 73.6], radius: 3.83, motion: {kind: harmonic, amplitude: 2.223, omega: 0.5355, phase: 5.891, axis: [0.0472, -0.5018, -0.8637]}}
  - {position: [47.46, 40.22, 90.84], radius: 3.84, motion: {kind: linear, velocity: [-0.382, -0.122, -1.195]}}
  - {position: [31.89, 24.24, 56.52], radius: 2.66, motion: {kind: circular, radius: 7.938, omega: -0.1557, phase: 3.5757, plane: xz}}
  - {position: [49.06, 50.72, 89.66], radius: 3.14, motion: {kind: circular, radius: 5.834, omega: -0.2187, phase: 5.6049, plane: xy}}
  - {position: [33.35, 24.95, 59.62], radius: 3.96, motion: {kind: random_walk, speed: 0.233, turn_probability: 0.5}}
  - {position: [32.02, 37.26, 55.5], radius: 2.93}
  - {position: [14.56, 9.37, 28.33], radius: 2.92, motion: {kind: linear, velocity: [-0.408, 0.033, -0.348]}}
  - {position: [36.88, 35.21, 79.5], radius: 2.86}
