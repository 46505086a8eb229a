# Simple brush (paper section IV-A, Kwok et al.): torchcalli.brush.SimpleBrushConfig.
# A disc of radius radius_slope z + radius_intercept (mm), nothing for z <= 0.
defaults:
  - simple_schema  # torchcalli.config registers the dataclass schema

kind: simple
radius_slope: 0.595173095  # half the calibrated Width(z) slope 1.1903
radius_intercept: 0.0  # the paper: radius proportional to z (the authors' code: -0.160)
