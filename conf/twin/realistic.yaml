# Every effect on, at strengths that reproduce the size of the real gap measured on the
# authors' scans of their Panda's writing; what each one alone gives: docs/bench_twin.md.
defaults:
  - twin_schema
name: realistic
arm:
  enabled: true
  # a trajectory controller that feeds 90 % of the plan's joint velocity forward: the tip
  # trails straight runs by ~0.1 (Kd / Kp) v = 0.2 mm at 20 mm/s and still overshoots
  # turns; on 思 and 我 it writes 0.3 mm off on average, 1.3-1.5 mm at worst
  velocity_feedforward: 0.9
  # max_tracking_error_mm, 5 mm by default: the worst miss is 3.7 mm, in the fast transits
  # in the air (1.5 mm while writing); a 5 mm miss would put a stroke beside its own
  # width: the arm cannot follow
placement:
  enabled: true
  # the sheet 0.5 mm lower than the touch-off: the soft tip is seen to touch before it
  # bears on the paper and the felt under the sheet gives; every press is 0.5 mm
  # shallower, the mark ~0.6 mm narrower (Width' = 1.19)
  height_mm: -0.5
  # a table levelled by eye: 0.3 / 0.2 deg is 0.3 / 0.2 mm of press across the 60 mm half-box
  tilt_deg: [0.3, -0.2]
  # the sheet laid by hand against the robot's frame: ~1 mm off, turned 0.5 deg
  # (0.5 mm at the box's edge)
  shift_mm: [0.8, -0.5]
  rotation_deg: 0.5
bristles:
  enabled: true
  # the belly spreads 0.6 mm per mm of press, not 0.7: the model's Width(z) was fitted to
  # static presses, and a moving brush's hairs are dragged into the stroke; the straight
  # mark at 20 mm/s (6 seeds) is +3 / -14 / -8 % of Width(z) at z = 2 / 4 / 6 mm
  # (0.7: +11 / -4 / +3 %), as the real strokes are thinner than the simulated ones
  splay_per_mm: 0.6
ink:
  enabled: true
  # a well-loaded brush of this size (30 mm hairs, 2.8 mm belly: ~30 uL of ink) inks
  # ~600 mm^2 of Xuan paper (~0.05 uL soak into a mm^2) and runs dry past half of that
  # (dry_below 0.5): the longest strokes (思 620-670 mm^2, 我 930 mm^2, one dip per
  # stroke) end in dry-brush streaks, the short ones (120-300 mm^2) stay full
  capacity_mm2: 600.0
paper:
  enabled: true  # the defaults: a small bleed (~0.3 mm) and a fibre grain
scan:
  enabled: true
  # dried ink scans dark gray, not black: the authors' scans' ink pixels have a median
  # gray of 10-58 of 255
  ink_black: 40.0
  # the defaults, within the bound on misregistration (<= 1.5 mm, <= 1.5 deg): the sheet
  # ~1 mm and 0.8 deg off on the glass (shift_mm [0.6, -0.8], rotation_deg 0.8), 0.4 %
  # larger (scale 1.004)
