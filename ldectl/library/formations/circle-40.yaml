spec_version: 1
name: circle-40
kind: circle
count: 40
description: "Forty on a ring, neighbours 4 m apart: the 40-drone ring of the swarm-size report (ours)."
