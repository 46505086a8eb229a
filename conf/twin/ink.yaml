# The twin with one effect on: ink (torchcalli/twin/ink.py), at its default strength.
defaults:
  - twin_schema
name: ink
ink:
  enabled: true
