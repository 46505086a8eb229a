# Franka Panda writing on paper that lies flat on its table. Every key, its default and its
# unit is in torchcalli.robot.config.RobotConfig. Units: mm, s, rad. Frames: base =
# panda_link0 (z up); paper = the character box's top-left corner, x right, y down the
# page, z = press depth (into the paper).
defaults:
  - panda_schema
