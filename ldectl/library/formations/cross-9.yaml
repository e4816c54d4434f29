spec_version: 1
name: cross-9
kind: cross
arm: 2
description: "Paper: centre and four arms of two."
