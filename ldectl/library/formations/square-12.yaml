spec_version: 1
name: square-12
kind: square
side: 4
filled: false
description: "Paper: perimeter of a 4 x 4 grid."
