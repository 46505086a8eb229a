"""Writing with a Franka Panda: URDF model, writing program with ink dips, batched IK, exports.

Optimised strokes (paper frame, mm) -> :func:`build_program` (base frame, timed,
with dips) -> :func:`plan_joints` (batched IK, checks, retiming) -> files
(:func:`write_robot_outputs`).
"""

from torchcalli.robot.config import (
    BrushConfig,
    DipConfig,
    ExportConfig,
    IKConfig,
    InkStoneConfig,
    MotionConfig,
    PaperConfig,
    RobotConfig,
    as_robot_config,
)
from torchcalli.robot.export import plan_character, scene_glb, write_robot_outputs
from torchcalli.robot.ik import (
    IKSolution,
    JointTrajectory,
    plan_joints,
    retime,
    solve_ik,
    trajectory_report,
)
from torchcalli.robot.program import SEGMENTS, Program, build_program, paper_pose, paper_to_base
from torchcalli.robot.urdf import RobotModel, default_urdf, load_robot

__all__ = [
    "SEGMENTS",
    "BrushConfig",
    "DipConfig",
    "ExportConfig",
    "IKConfig",
    "IKSolution",
    "InkStoneConfig",
    "JointTrajectory",
    "MotionConfig",
    "PaperConfig",
    "Program",
    "RobotConfig",
    "RobotModel",
    "as_robot_config",
    "build_program",
    "default_urdf",
    "load_robot",
    "paper_pose",
    "paper_to_base",
    "plan_character",
    "plan_joints",
    "retime",
    "scene_glb",
    "solve_ik",
    "trajectory_report",
    "write_robot_outputs",
]
