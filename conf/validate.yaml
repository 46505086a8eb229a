# python scripts/validate_sim2real.py [trials=30] [seed=12] [source=twin|families|both] [out=FILE]
# Every key is in the schema, torchcalli.jobs.ValidateJobConfig.
defaults:
  - validate_schema
  - _self_
