# python scripts/calibrate.py measurements=FILE [out=conf/brush/calibrated.yaml]
# Every key, its default and its unit is in the schema, torchcalli.config.CalibrateConfig.
# Relative paths are taken from the directory the command runs in.
defaults:
  - calibrate_schema
  - _self_
  - override hydra/job_logging: stdout
  - override hydra/hydra_logging: disabled

hydra:
  output_subdir: null  # nothing but the brush config is written
  run:
    dir: .
