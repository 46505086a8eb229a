# torchcalli main job: python scripts/optimize.py char=思
# Every key, its default and its unit is in the schema, torchcalli.config.AppConfig;
# `python scripts/optimize.py --cfg job` prints them all. Override any on the command
# line: char=永, optimize.orders=[3,4,5], canvas.pixels=256, schedule.dip_every=0.
defaults:
  - config_schema
  - brush: dynamic    # dynamic (the paper's), simple, w20 (as the authors' figure); calibrated after calibrate.py
  - robot: panda
  - _self_
