spec_version: 1
name: grid-40
kind: grid
count: 40
description: "A filled grid of 40 slots, rows of 7: the largest swarm of the size-generalisation test (ours)."
