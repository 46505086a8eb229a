# python scripts/dataset.py out=DIR chars=embedded
# Every key of the main job (conf/config.yaml) applies, plus those below;
# checked against torchcalli.data.build.DatasetJobConfig.
defaults:
  - dataset_schema
  - brush: dynamic
  - _self_

out: ???            # the dataset folder: shards, index.jsonl, settings.json
chars: embedded     # all (the full database), embedded, characters (思我空) or a file of them
batch_size: 4       # characters per task: one LM batch on one device
shard_size: 256     # characters per shard file, rounded to whole batches
progress: true      # a progress bar on stderr
ray:
  address: null     # null: a local Ray inside the job; auto or ray://host:10001: a cluster
  num_cpus: null    # cores of the local Ray (null: all)
  gpus_per_task: null  # null: 1 where this machine has CUDA
