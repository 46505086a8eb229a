# The twin with one effect on: bristles (torchcalli/twin/bristles.py), at its default strength.
defaults:
  - twin_schema
name: bristles
bristles:
  enabled: true
