spec_version: 1
name: wedge-7
kind: wedge
count: 7
description: "A V of seven."
