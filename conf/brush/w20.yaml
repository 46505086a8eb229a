# The dynamic brush as the authors' figure of the initial 思 was drawn: offset_scale 1.0,
# root_ratio 0 and no inertia match ../shared/realdata/wang2020/si_simulation/
# simu_init_dynamicBrush.png best (with optimize.init=w20; tests/test_optimize.py).
# The paper's text: inertia K = 0.02 (the default brush=dynamic). The authors' code
# (their parameters.yaml): inertia 0, centerRootRatio 0.333, kScaleOffset 0.5.
defaults:
  - dynamic_schema  # torchcalli.config registers the dataclass schema
offset_scale: 1.0
root_ratio: 0.0
inertia_width: 0.0
inertia_drag: 0.0
