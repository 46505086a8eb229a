# python scripts/simulate.py trajectory=FILE out=PNG [brush=simple|dynamic] [canvas.pixels=512]
# Every key, its default and its unit is in the schema, torchcalli.config.SimulateConfig.
# Relative paths are taken from the directory the command runs in.
defaults:
  - simulate_schema
  - brush: dynamic
  - _self_
  - override hydra/job_logging: stdout
  - override hydra/hydra_logging: disabled

hydra:
  output_subdir: null  # nothing but the PNG is written
  run:
    dir: .
