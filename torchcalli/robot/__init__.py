"""Writing with a Franka Panda: URDF model, writing program with ink dips, batched IK, exports.

Optimised strokes (paper frame, mm) -> :func:`build_program` (base frame, timed,
with dips) -> :func:`plan_joints` (batched IK, checks, retiming) -> :func:`plan_stream`
(the 1 kHz stream under the joint limits, checked) -> files (:func:`write_robot_outputs`).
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
    StreamConfig,
    as_robot_config,
)

# The kinematics and export modules pull in pytorch-kinematics and trimesh (over a
# second of start-up): they load on first use, so importing the configs stays cheap.
_LAZY = {
    "load_joint_trajectory": "export",
    "plan_character": "export",
    "plan_stream": "export",
    "scene_glb": "export",
    "write_robot_outputs": "export",
    "IKSolution": "ik",
    "JointTrajectory": "ik",
    "plan_joints": "ik",
    "retime": "ik",
    "solve_ik": "ik",
    "trajectory_report": "ik",
    "check_transits": "collision",
    "JointStream": "stream",
    "check_path": "stream",
    "check_stream": "stream",
    "time_stream": "stream",
    "SEGMENTS": "program",
    "Program": "program",
    "build_program": "program",
    "paper_pose": "program",
    "paper_to_base": "program",
    "RobotModel": "urdf",
    "default_urdf": "urdf",
    "load_robot": "urdf",
}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f"torchcalli.robot.{_LAZY[name]}"), name)
    raise AttributeError(f"module 'torchcalli.robot' has no attribute {name!r}")


__all__ = [
    "SEGMENTS",
    "BrushConfig",
    "DipConfig",
    "ExportConfig",
    "IKConfig",
    "IKSolution",
    "InkStoneConfig",
    "JointStream",
    "JointTrajectory",
    "MotionConfig",
    "PaperConfig",
    "Program",
    "RobotConfig",
    "RobotModel",
    "StreamConfig",
    "as_robot_config",
    "build_program",
    "check_path",
    "check_stream",
    "check_transits",
    "default_urdf",
    "load_joint_trajectory",
    "load_robot",
    "paper_pose",
    "paper_to_base",
    "plan_character",
    "plan_joints",
    "plan_stream",
    "retime",
    "scene_glb",
    "solve_ik",
    "time_stream",
    "trajectory_report",
    "write_robot_outputs",
]
