spec_version: 1
extends: random-fast
name: random-fast-a5
description: "random-fast with an acceleration limit: double-integrator drones that accelerate at most 5 m/s^2, so braking from 10 m/s takes the whole 10 m sensing radius."
drone: {dynamics: double_integrator, a_max: 5.0}
