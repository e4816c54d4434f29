spec_version: 1
name: rectangle-8
kind: rectangle
rows: 2
cols: 4
description: "Paper: 2 x 4 rectangle."
