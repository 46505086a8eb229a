# The twin with one effect on: scan (torchcalli/twin/scan.py), at its default strength.
defaults:
  - twin_schema
name: scan
scan:
  enabled: true
