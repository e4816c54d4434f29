spec_version: 1
name: shell-64
kind: shell
count: 64
description: "Sixty-four slots spread over a sphere: the largest 3-D swarm of the swarm-size report (ours)."
