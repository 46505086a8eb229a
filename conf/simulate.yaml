# python scripts/simulate.py trajectory=FILE out=PNG [brush=simple|dynamic] [canvas.pixels=512]
# Every key, its default and its unit is in the schema, torchcalli.jobs.SimulateConfig.
defaults:
  - simulate_schema
  - brush: dynamic
  - _self_
