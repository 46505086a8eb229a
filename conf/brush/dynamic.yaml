# Dynamic brush (paper section IV-B): torchcalli.brush.DynamicBrushConfig.
# z and every length in mm; polynomials highest power first, z mm -> mm.
defaults:
  - dynamic_schema  # torchcalli.config registers the dataclass schema

kind: dynamic
width: [1.19034619, -0.320286161]  # Width(z): the authors' fit 1.1903 z - 3.2e-4 (m)
drag: [0.66453417, 1.03169]  # Drag(z): 0.6645 z + 1.03e-3 (m)
offset: [-0.0335623343, 0.730804484, -0.211326069]  # Offset(z): -33.56 z^2 + 0.7308 z - 2.1e-4 (m)
offset_scale: 0.5  # the authors' kScaleOffset
offset_z_max: 30.0  # mm, end of the Offset fit's range
inertia_width: 0.02  # K_w, paper eq. (6) (the authors' code: 0)
inertia_drag: 0.02  # K_d, paper eq. (7) (the authors' code: 0)
root_ratio: 0.0  # held point = root + r drag: 0 paper eq. (1), 0.333 the authors' code
direction_eps: 0.001  # mm, keeps a still handle's direction and gradient finite
initial_direction_mm: 1.0  # mm of first motion that sets a dipped brush's direction
