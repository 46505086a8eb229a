# One SLURM job a character: python scripts/optimize.py -m char=思,我,空 hydra/launcher=slurm
# Needs `pip install hydra-submitit-launcher`; any key can be overridden, e.g.
# hydra.launcher.partition=gpu hydra.launcher.gpus_per_node=1.
defaults:
  - submitit_slurm

timeout_min: 30
nodes: 1
tasks_per_node: 1
cpus_per_task: 2
gpus_per_node: 0
mem_gb: 8
partition: null
