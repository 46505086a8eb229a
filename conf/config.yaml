# torchcalli main job: python scripts/optimize.py char=思
# Every key is checked against torchcalli.config.AppConfig when Hydra composes.
defaults:
  - config_schema
  - brush: dynamic    # dynamic (the paper's) or simple; brush=calibrated after calibrate.py
  - robot: panda
  - _self_

char: 思            # the character itself, U+601D, or hex 601d
device: auto        # auto, cpu, cuda, cuda:N
seed: 0
canvas:
  size_mm: 120.0    # character box (the paper's code: 0.12 m)
  pixels: 128       # optimisation canvas
  eval_pixels: 512  # evaluation and exported images
data:
  source: auto      # auto (embedded, then fetched cache), embedded, cache, or a path
