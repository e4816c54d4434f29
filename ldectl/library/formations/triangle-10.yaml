spec_version: 1
name: triangle-10
kind: triangle
rows: 4
description: "Paper: triangle of rows 1-2-3-4."
