spec_version: 1
name: rectangle-12
kind: rectangle
rows: 3
cols: 4
description: "Paper: 3 x 4 rectangle."
