# python scripts/dataset.py out=DIR chars=embedded
# The main job's solve settings (config.SolveConfig) apply, plus out, chars, batch_size,
# shard_size, progress and ray.*: the schema, torchcalli.jobs.DatasetJobConfig,
# holds each with its default and meaning.
defaults:
  - dataset_schema
  - brush: dynamic
  - _self_
