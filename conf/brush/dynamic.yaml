# Dynamic brush (paper section IV-B): torchcalli.brush.DynamicBrushConfig holds every key
# and its default, the authors' calibration (z and every length in mm; polynomials
# highest power first, z mm -> mm).
defaults:
  - dynamic_schema  # torchcalli.config registers the dataclass schema
