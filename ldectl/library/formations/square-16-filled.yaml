spec_version: 1
name: square-16-filled
kind: square
side: 4
filled: true
description: "A filled 4 x 4 square."
