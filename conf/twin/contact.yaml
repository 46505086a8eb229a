# The twin with one effect on: contact (torchcalli/twin/contact.py), at its default strength.
defaults:
  - twin_schema
name: contact
contact:
  enabled: true
