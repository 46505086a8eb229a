# Franka Panda writing on paper that lies flat on its table (torchcalli.robot.config.RobotConfig).
# Units: mm, s, rad. Frames: base = panda_link0 (z up); paper = character box's
# top-left corner, x right, y down the page, z = press depth (into the paper).
enabled: false            # the optimiser also writes <run_dir>/robot/ when true
urdf: null                # null: pybullet_data/franka_panda/panda.urdf; or a path to your URDF
ee_link: panda_hand       # the brush is fixed to this link; its origin is the flange
home_rad: [0.0, -0.7853981633974483, 0.0, -2.356194490192345, 0.0, 1.5707963267948966, 0.7853981633974483]
joint_lower_rad: null     # null: the URDF's safety_controller soft limits (Franka datasheet q_min)
joint_upper_rad: null     # null: soft limits (Franka datasheet q_max)
velocity_limit_rad_s: [2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61]  # Franka datasheet dq_max

paper:                    # paper frame in the base frame
  xyz_mm: [560.0, 60.0, 0.0]
  rpy_rad: [3.141592653589793, 0.0, -1.5707963267948966]  # paper x = base -y, y = base -x, z = base -z
  size_mm: 120.0          # character box
  margin_mm: 30.0         # sheet around it (scene only)

brush:
  length_mm: 200.0        # flange to tip, along the end-effector z axis
  hair_length_mm: 30.0    # the paper's code: 0.03 m (scene only)
  radius_mm: 5.0          # handle radius (scene, finger opening)
  yaw_rad: 0.0            # hand turn about the vertical; 0 = hand x along base +x

ink_stone:                # in the PAPER frame
  center_mm: [190.0, 60.0]
  surface_z_mm: -10.0     # ink surface 10 mm above the paper
  radius_mm: 40.0

dip:                      # paper, "Improving the Sim2Real Gap"; when: schedule.dip_every
  press_depth_mm: 8.0     # push down heavily to flatten the tip
  press_dwell_s: 0.5
  wipe_depth_mm: 2.0      # then to the stone's edge...
  directions: 4           # ...in several directions...
  extent_first: 0.9       # ...with decreasing extent (fractions of the radius)
  extent_last: 0.3
  start_angle_rad: 0.0

motion:
  transit_speed_mm_s: 100.0
  approach_speed_mm_s: 10.0
  dip_speed_mm_s: 20.0
  safe_height_mm: 30.0    # above the paper and above the ink surface
  step_mm: 2.0            # waypoint spacing on straight moves

ik:
  max_iterations: 100
  position_tol_mm: 0.001
  orientation_tol_rad: 1.0e-05
  posture_tol_rad: 1.0e-05
  max_position_error_mm: 0.1
  max_orientation_error_deg: 0.5
  damping: 0.001
  posture_gain: 0.5
  max_step_rad: 0.3
  chunk: 1024
  velocity_margin: 0.9
  max_joint_step_rad: 0.1

export:
  scene: true
  scene_poses: 4
  meshes: visual          # visual or collision
