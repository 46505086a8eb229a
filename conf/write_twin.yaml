# python scripts/write_twin.py run_dir=DIR [twin=realistic] [seed=0]
# Every key is in the schema, torchcalli.jobs.TwinJobConfig; the world is the twin group.
defaults:
  - write_twin_schema
  - _self_
  - twin: ideal
