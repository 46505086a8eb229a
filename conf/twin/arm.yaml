# The twin with one effect on: arm (torchcalli/twin/arm.py), at its default strength.
defaults:
  - twin_schema
name: arm
arm:
  enabled: true
