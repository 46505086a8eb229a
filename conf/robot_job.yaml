# python scripts/robot.py run_dir=DIR [robot.paper.xyz_mm=[500,50,0]]
# Every key, its default and its unit is in the schema, torchcalli.jobs.RobotJobConfig;
# the workcell is the robot group (conf/robot/panda.yaml).
defaults:
  - robot_job_schema
  - robot: panda
  - _self_
