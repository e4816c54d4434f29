spec_version: 1
name: shell-40
kind: shell
count: 40
description: "Forty slots spread over a sphere: a 3-D swarm of the swarm-size report (ours)."
