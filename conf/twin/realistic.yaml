# Every effect on, at strengths that reproduce the size of the real gap measured on the
# authors' scans of their Panda's writing (IoU 0.44-0.64 against their simulation, 0.78-0.84
# of its ink): see benchmarks/bench_twin.py and the README.
defaults:
  - twin_schema
name: realistic
arm:
  enabled: true
calibration:
  enabled: true
  height_mm: -0.6
  tilt_deg: [0.3, -0.2]
  shift_mm: [0.8, -0.5]
  rotation_deg: 0.5
bristles:
  enabled: true
ink:
  enabled: true
paper:
  enabled: true
scan:
  enabled: true
