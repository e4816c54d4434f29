spec_version: 1
name: line-5
kind: line
count: 5
description: "Five abreast."
