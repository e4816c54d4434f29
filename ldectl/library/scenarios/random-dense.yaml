spec_version: 1
name: random-dense
kind: random
description: "Hard because there is little room: 12-20 spheres of 2.5-4 m fill the spawn-goal corridor, drifting at up to 1.5 m/s, and every detour pushes neighbours together."
observation: {max_obstacles: 8}
generator:
  count_min: 12
  count_max: 20
  radius: 2.5
  radius_max: 4.0
  corridor_start: 0.15
  corridor_end: 0.85
  lateral_max: 8.0
  min_gap: 1.5
  speed_min: 0.0
  speed_max: 1.5
