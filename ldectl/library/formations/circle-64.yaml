spec_version: 1
name: circle-64
kind: circle
count: 64
description: "Sixty-four on a ring, neighbours 4 m apart (ours)."
