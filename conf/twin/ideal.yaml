# The twin with every effect off: it writes what torchcalli.simulate paints (the zero gap).
# torchcalli.twin.TwinConfig; each effect: enabled and its parameters (see its module).
defaults:
  - twin_schema
