# The realistic world with the contact the paper authors' scans show (strokes starting
# 2-4 mm late, hook flicks lost, widths compressed, each stroke about 1 mm off and
# differently on each sheet) and their scanning (the page 1-3 mm off and 2-5 % small).
# docs/decomposition.md gives its gap taken apart against the authors' scans.
defaults:
  - realistic
  - _self_
name: wang2020
contact:
  enabled: true
  touch_mm: 3.0     # the median start is 2.1-4.2 mm late
  ramp_mm: 1.5
  # a flick at a light press loses its tail: with the press response below, 0.5 left
  # the ends on 思 0.09 missing and 0.44 extra, 1.5 mm 0.25 and 0.20 (the scans' 0.20, 0.21)
  release_mm: 1.5
  # each stroke about 1 mm off ((x, y) sigma 0.8) and pressed about 0.5 mm more or less,
  # new at each execution: the random part of 思's scans (0.150 against their 0.147)
  scatter_mm: 0.8
  press_scatter_mm: 0.5
  # the arm's lag and the bristles' drag already move the marks along the stroke: on 思,
  # a further 1 mm of trail left the ends short (0.35 of their ink missing against the
  # scans' 0.20), 1 mm of lead overshot them (0.57 extra against 0.21)
  trail_mm: 0.0
  # the widths of real strokes vary less than the model's (the authors' scans: 0.77 w +
  # 0.83 mm of the simulated w): on 思 at gain 0.6 about 6 mm, 0.70 w + 0.93 mm (release
  # 1.5 mm; 0.78 w + 0.76 mm at 0.5); at 1 (as commanded) 1.09 w - 1.34 mm
  press_gain: 0.6
  press_pivot_mm: 6.0
placement:
  # the sheet where the program believes it (realistic: 0.5 mm low): on 思 the strokes
  # were then 0.85 of the simulated width (0.75 with realistic's; the scans 0.93)
  height_mm: 0.0
scan:
  shift_mm: [-1.7, 1.4]
  rotation_deg: 0.3
  scale: 0.97
