# The twin with one effect on: placement (torchcalli/twin/placement.py). The true
# paper lies 0.6 mm lower than the program believes (shallower presses), slightly
# tilted, shifted and turned.
defaults:
  - twin_schema
name: placement
placement:
  enabled: true
  height_mm: -0.6       # < 0: the sheet is lower, the brush presses less
  tilt_deg: [0.3, -0.2] # rises tan(tilt) mm per mm along +x, +y
  shift_mm: [0.8, -0.5]
  rotation_deg: 0.5
