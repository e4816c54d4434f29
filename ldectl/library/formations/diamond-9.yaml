spec_version: 1
name: diamond-9
kind: diamond
width: 3
description: "Paper: rows 1-2-3-2-1."
