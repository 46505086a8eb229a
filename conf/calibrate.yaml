# python scripts/calibrate.py measurements=FILE [out=conf/brush/calibrated.yaml]
# Every key, its default and its unit is in the schema, torchcalli.jobs.CalibrateConfig.
defaults:
  - calibrate_schema
  - _self_
