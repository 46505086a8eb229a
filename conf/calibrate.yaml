# python scripts/calibrate.py measurements=FILE [out=conf/brush/calibrated.yaml]
# Relative paths are taken from the directory the command runs in.
defaults:
  - _self_
  - override hydra/job_logging: stdout
  - override hydra/hydra_logging: disabled

measurements: ???  # table: z (m), width, drag, offset (mm); '#' lines skipped
out: conf/brush/calibrated.yaml  # brush config written for brush=calibrated

hydra:
  output_subdir: null  # nothing but the brush config is written
  run:
    dir: .
