# python scripts/simulate.py trajectory=FILE out=PNG [brush=simple|dynamic] [canvas.pixels=512]
# Every key is checked against the schema in scripts/simulate.py (SimulateConfig).
# Relative paths are taken from the directory the command runs in.
defaults:
  - simulate_schema
  - brush: dynamic
  - _self_
  - override hydra/job_logging: stdout
  - override hydra/hydra_logging: disabled

trajectory: ???  # JSON {"strokes": [[[x, y, z], ...], ...]} (mm) or .pt: (S, M, 3) or list of (M_s, 3)
out: ???         # PNG written: white paper, dark ink, all strokes composited
device: cpu      # cpu, cuda, cuda:N or auto
schedule:        # the file's schedule wins (a run's trajectory.json, result.pt) unless set here
  dip_every: 1   # schedule.dip_every=0: stroke s starts from stroke s-1's final state
  write_speed_mm_s: 20.0
canvas:
  size_mm: 120.0  # character box
  pixels: 128     # raster side (512 to evaluate)
splat:
  teardrop_splats: 4  # Gaussians per teardrop mark
  sharpness: 5.0      # outline this many sigmas out, before the blur
  blur_mm: 0.25       # anti-aliasing filter sigma, mm
  cutoff: 0.0001      # density below which a splat's tail is dropped

hydra:
  output_subdir: null  # nothing but the PNG is written
  run:
    dir: .
