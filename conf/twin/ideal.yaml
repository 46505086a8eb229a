# The twin with every effect off: it writes what torchcalli.simulate paints (the zero gap).
# torchcalli.twin.TwinConfig; each effect: enabled and its parameters (see its module).
defaults:
  - twin_schema
name: ideal
supersample: 2  # the world paints at 2x the scan's resolution
