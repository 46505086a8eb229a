# python scripts/dataset.py out=DIR chars=embedded
# Every key of the main job (conf/config.yaml) applies, plus out, chars, batch_size,
# shard_size, progress and ray.*: the schema, torchcalli.jobs.DatasetJobConfig,
# holds each with its default and meaning.
defaults:
  - dataset_schema
  - brush: dynamic
  - _self_
