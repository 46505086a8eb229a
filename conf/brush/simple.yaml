# Simple brush (paper section IV-A, Kwok et al.): torchcalli.brush.SimpleBrushConfig.
# A disc of radius radius_slope z + radius_intercept (mm), nothing for z <= 0.
defaults:
  - simple_schema  # torchcalli.config registers the dataclass schema
