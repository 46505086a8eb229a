# Several characters at once on this machine (joblib processes):
# python scripts/optimize.py -m char=思,我,空 hydra/launcher=local
# Needs `pip install hydra-joblib-launcher`. Each job uses every core for torch;
# on a small machine one job at a time (the default launcher) is as fast.
defaults:
  - joblib

n_jobs: 2
