# The twin with one effect on: paper (torchcalli/twin/paper.py), at its default strength.
defaults:
  - twin_schema
name: paper
paper:
  enabled: true
