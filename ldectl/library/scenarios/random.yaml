spec_version: 1
name: random
kind: random
description: "Seeded random scenarios: 1-4 spheres in the spawn-goal corridor, any motion kind, speeds up to 1.5 m/s."
generator:
  count_min: 1
  count_max: 4
