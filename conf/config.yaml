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
optimize:
  enabled: true     # false: reference and initial images and trajectories only
  orders: [3, 4, 5, 6, 7, 8]
  samples: 50       # dense samples per stroke while optimising (the paper's code)
  draw_samples: 200 # dense samples of the exported trajectory
  z0: 2.25          # initial press depth, mm (the paper's code)
  z_max: 12.0       # node press depth bound, mm
  beta: 0.01        # lift-off regulariser on every node's z^2 (paper eq. (17))
  beta_end: 1.0     # extra weight on the last node: lift at the stroke's end
  dtype: float32
schedule:           # torchcalli.schedule.ScheduleConfig: read by the optimiser, robot and twin
  dip_every: 1      # dip before every stroke (the paper); 0: once, later strokes carry the brush state
  write_speed_mm_s: 20.0  # brush-tip speed along its 3-D path while writing
solver:             # torchcalli.lm.LMConfig
  max_iters: 40
  lambda_init: 0.01 # the paper's code: 1e3
  cost_tol: 1.0e-4
  step_tol: 1.0e-4
tensorboard: true   # events under <run dir>/tensorboard
