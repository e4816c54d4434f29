spec_version: 1
name: random-fast
kind: random
description: "Hard because the obstacles are fast: 3-6 spheres of 5 m cross the corridor at 2-5 m/s, so a sphere first sensed 10 m away can close in under a second."
generator:
  count_min: 3
  count_max: 6
  speed_min: 2.0
  speed_max: 5.0
  motion_kinds: [linear, harmonic, circular, random_walk]
