spec_version: 1
name: grid-64
kind: grid
count: 64
description: "A filled 8 x 8 grid of 64 slots: the largest swarm of the swarm-size report (ours)."
