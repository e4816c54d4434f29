spec_version: 1
name: circle-25
kind: circle
count: 25
description: "Twenty-five on a ring, neighbours 4 m apart (ours)."
