spec_version: 1
name: circle-16
kind: circle
count: 16
description: "Sixteen on a ring, neighbours 4 m apart."
