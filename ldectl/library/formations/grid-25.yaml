spec_version: 1
name: grid-25
kind: grid
count: 25
description: "A filled 5 x 5 grid."
