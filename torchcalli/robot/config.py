"""Workcell configuration: robot, paper, brush, ink stone, motion, IK, exports.

Plain dataclasses, usable as Hydra structured configs (``conf/robot/panda.yaml``
holds the same keys) and from Python without Hydra. Millimetres, seconds and
radians throughout.

Frames:
    base: the robot's base link (``panda_link0``), z up.
    paper: origin at the character box's top-left corner, x right, y down the
        page, z = press depth (z = 0 touches the paper, z > 0 presses in), so on
        a flat table paper +z points down, along base -z.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

from torchcalli.checks import as_config, check_ranges
from torchcalli.errors import TorchcalliError

__all__ = [
    "PANDA_ACCELERATION_LIMIT_RAD_S2",
    "PANDA_HOME_RAD",
    "PANDA_JERK_LIMIT_RAD_S3",
    "PANDA_VELOCITY_LIMIT_RAD_S",
    "BrushConfig",
    "DipConfig",
    "ExportConfig",
    "IKConfig",
    "InkStoneConfig",
    "MotionConfig",
    "PaperConfig",
    "RobotConfig",
    "StreamConfig",
    "TouchConfig",
    "as_robot_config",
    "check_stream_config",
]

#: Franka's "ready" pose (franka_ros / MoveIt): hand pointing straight down.
PANDA_HOME_RAD = [0.0, -math.pi / 4, 0.0, -3 * math.pi / 4, 0.0, math.pi / 2, math.pi / 4]
#: Franka Emika Panda datasheet, joint velocity limits dq_max (rad/s).
PANDA_VELOCITY_LIMIT_RAD_S = [2.1750, 2.1750, 2.1750, 2.1750, 2.6100, 2.6100, 2.6100]
#: mm, bound on every position in the base frame: the Panda reaches 855 mm.
WORKSPACE_MM = 2000.0
TAU = 2 * math.pi
#: The same datasheet, joint acceleration limits ddq_max (rad/s^2).
PANDA_ACCELERATION_LIMIT_RAD_S2 = [15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0]
#: The same datasheet, joint jerk limits dddq_max (rad/s^3).
PANDA_JERK_LIMIT_RAD_S3 = [7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0]


@dataclass
class PaperConfig:
    """Pose of the paper frame in the robot base frame.

    The default lays the paper flat on the robot's table, 0.5 m in front of the
    base: the page's top edge away from the robot, paper x along base -y,
    paper y along base -x, paper z along base -z (rpy = (pi, 0, -pi/2)).
    """

    xyz_mm: list[float] = field(default_factory=lambda: [560.0, 60.0, 0.0])
    rpy_rad: list[float] = field(default_factory=lambda: [math.pi, 0.0, -math.pi / 2])
    size_mm: float = 120.0  # character box side (the paper's code: 0.12 m)
    margin_mm: float = 30.0  # sheet drawn around the box in the scene

    def check(self, prefix: str = "robot.paper") -> None:
        """Within the Panda's workspace: it reaches 855 mm, 2000 mm bounds every pose."""
        angle = (-TAU, TAU, True, True, "rad")
        check_ranges(
            prefix,
            self,
            {
                "xyz_mm": (-WORKSPACE_MM, WORKSPACE_MM, True, True, "mm"),
                "rpy_rad": angle,
                "size_mm": (1.0, 1000.0, True, True, "mm"),
                "margin_mm": (0.0, 1000.0, True, True, "mm"),
            },
            lists={"xyz_mm": 3, "rpy_rad": 3},
        )


@dataclass
class BrushConfig:
    """The brush, mounted as a fixed tool on the end-effector link."""

    length_mm: float = 200.0  # end-effector link origin (flange) to the tip, along its z axis
    hair_length_mm: float = 30.0  # hair length (the paper's code: 0.03 m); scene only
    radius_mm: float = 5.0  # handle radius; scene and finger opening
    yaw_rad: float = 0.0  # hand turn about the vertical; 0 = hand x along base +x (ready pose)

    def check(self, prefix: str = "robot.brush") -> None:
        """A hand-held brush: at most a metre of handle, 200 mm of hair."""
        check_ranges(
            prefix,
            self,
            {
                "length_mm": (0.0, 1000.0, False, True, "mm"),
                "hair_length_mm": (0.0, 200.0, False, True, "mm"),
                "radius_mm": (0.0, 100.0, False, True, "mm"),
                "yaw_rad": (-TAU, TAU, True, True, "rad"),
            },
        )


@dataclass
class InkStoneConfig:
    """A circular ink stone, given in the PAPER frame (mm)."""

    center_mm: list[float] = field(default_factory=lambda: [190.0, 60.0])  # paper (x, y)
    surface_z_mm: float = -10.0  # paper z of the ink surface; < 0: above the paper
    radius_mm: float = 40.0

    def check(self, prefix: str = "robot.ink_stone") -> None:
        """On the table, within the Panda's workspace."""
        check_ranges(
            prefix,
            self,
            {
                "center_mm": (-WORKSPACE_MM, WORKSPACE_MM, True, True, "mm"),
                "surface_z_mm": (-500.0, 500.0, True, True, "mm"),
                "radius_mm": (0.0, 500.0, False, True, "mm"),
            },
            lists={"center_mm": 2},
        )


@dataclass
class DipConfig:
    """Ink dipping (paper, section "Improving the Sim2Real Gap").

    Press down heavily at the stone's centre to flatten the tip, then move to the
    stone's edge in ``directions`` directions with extents falling linearly from
    ``extent_first`` to ``extent_last`` (fractions of the stone's radius). Which
    strokes are dipped is the writing schedule's (:mod:`torchcalli.schedule`).
    """

    press_depth_mm: float = 8.0  # below the ink surface
    press_dwell_s: float = 0.5
    plunge_speed_mm_s: float = 10.0  # into the ink and out of it
    wipe_depth_mm: float = 2.0  # below the ink surface while moving to the edge
    directions: int = 4
    extent_first: float = 0.9
    extent_last: float = 0.3
    start_angle_rad: float = 0.0  # first direction, in the paper frame (0 = paper +x)

    def check(self, prefix: str = "robot.dip") -> None:
        """Depths within the brush's hair, extents fractions of the stone's radius."""
        check_ranges(
            prefix,
            self,
            {
                "press_depth_mm": (0.0, 50.0, True, True, "mm"),
                "press_dwell_s": (0.0, 60.0, True, True, "s"),
                "plunge_speed_mm_s": (0.0, 1700.0, False, True, "mm/s"),
                "wipe_depth_mm": (0.0, 50.0, True, True, "mm"),
                "directions": (1, 64, True, True),
                "extent_first": (0.0, 1.0, False, True, "of the stone's radius"),
                "extent_last": (0.0, 1.0, False, True, "of the stone's radius"),
                "start_angle_rad": (-TAU, TAU, True, True, "rad"),
            },
            integers=("directions",),
        )


@dataclass
class TouchConfig:
    """The descent onto a stroke's first sample (``robot.descent``) or the lift off its
    last (``robot.lift``): straight along the paper's normal, between the safe height
    and the sample, in two speeds.

    The authors' scans begin strokes 2-4 mm late: when and how fast the brush meets
    the paper matters, so its profile is set here, apart from the transits.
    """

    speed_mm_s: float = 10.0  # between the safe height and touch_height_mm above the paper
    # within touch_height_mm of the paper and into it (null: speed_mm_s): a slower touch
    touch_speed_mm_s: float | None = None
    touch_height_mm: float = 2.0
    # at rest on the paper: after the descent, before the stroke moves (the hairs settle
    # and spread); before the lift, after the stroke stops
    dwell_s: float = 0.0

    @property
    def touch_speed(self) -> float:
        """mm/s, the speed while the brush meets the paper or leaves it."""
        return float(self.speed_mm_s if self.touch_speed_mm_s is None else self.touch_speed_mm_s)

    def check(self, prefix: str = "robot.descent") -> None:
        """Speeds below the Panda's 1.7 m/s Cartesian limit (datasheet)."""
        speed = (0.0, 1700.0, False, True, "mm/s")
        check_ranges(
            prefix,
            self,
            {
                "speed_mm_s": speed,
                "touch_speed_mm_s": speed,
                "touch_height_mm": (0.0, 500.0, True, True, "mm"),
                "dwell_s": (0.0, 60.0, True, True, "s"),
            },
            optional=("touch_speed_mm_s",),
        )


@dataclass
class MotionConfig:
    """Speeds and heights of the writing program (the writing speed is the schedule's,
    the descent's and the lift's their own)."""

    transit_speed_mm_s: float = 100.0
    dip_speed_mm_s: float = 20.0
    safe_height_mm: float = 30.0  # above the paper (and above the ink surface)
    step_mm: float = 2.0  # waypoint spacing on straight moves

    def check(self, prefix: str = "robot.motion") -> None:
        """Speeds below the Panda's 1.7 m/s Cartesian limit (datasheet)."""
        speed = (0.0, 1700.0, False, True, "mm/s")
        check_ranges(
            prefix,
            self,
            {
                "transit_speed_mm_s": speed,
                "dip_speed_mm_s": speed,
                "safe_height_mm": (0.0, 500.0, False, True, "mm"),
                "step_mm": (0.0, 100.0, False, True, "mm"),
            },
        )


@dataclass
class IKConfig:
    """Batched damped-least-squares IK and the checks on its result."""

    max_iterations: int = 100
    position_tol_mm: float = 1e-3  # the solver stops below these
    orientation_tol_rad: float = 1e-5
    posture_tol_rad: float = 1e-5  # and once the null-space step is this small
    max_position_error_mm: float = 0.1  # worse than these: out of reach
    max_orientation_error_deg: float = 0.5
    damping: float = 1e-3  # lambda of the damped pseudo-inverse (m, rad)
    posture_gain: float = 0.5  # null-space pull towards the home configuration
    max_step_rad: float = 0.3  # largest joint change per iteration
    chunk: int = 1024  # waypoints solved together, each chunk seeded from the previous one
    velocity_margin: float = 0.9  # retime segments to at most this fraction of the limits
    max_joint_step_rad: float = 0.1  # larger change between waypoints: a branch flip

    def check(self, prefix: str = "robot.ik") -> None:
        """Tolerances and steps of the damped least-squares solver."""
        check_ranges(
            prefix,
            self,
            {
                "max_iterations": (1, 100_000, True, True),
                "position_tol_mm": (0.0, 10.0, False, True, "mm"),
                "orientation_tol_rad": (0.0, 1.0, False, True, "rad"),
                "posture_tol_rad": (0.0, 1.0, False, True, "rad"),
                "max_position_error_mm": (0.0, 100.0, False, True, "mm"),
                "max_orientation_error_deg": (0.0, 180.0, False, True, "degrees"),
                "damping": (0.0, 1e3, False, True),
                "posture_gain": (0.0, 10.0, True, True),
                "max_step_rad": (0.0, math.pi, False, True, "rad"),
                "chunk": (1, 1_000_000, True, True),
                "velocity_margin": (0.0, 1.0, False, True),
                "max_joint_step_rad": (0.0, math.pi, False, True, "rad"),
            },
            integers=("max_iterations", "chunk"),
        )


@dataclass
class StreamConfig:
    """The 1 kHz joint stream: timing under the joint limits, and the checks it must pass."""

    rate_hz: float = 1000.0  # libfranka's control rate
    limit_fraction: float = 0.9  # every sample within this fraction of each joint limit
    plan_fraction: float = 0.75  # toppra and ruckig plan to this fraction; the rest is slack
    smoothing_s: float = 0.03  # box filter on the path speed: continuous acceleration
    # the brush tip's acceleration on descents, strokes, lifts and dips, per axis: turns
    # and stops gentle enough for the joint servo to follow (mm/s^2)
    tip_acceleration_mm_s2: float = 100.0
    # the tip (FK of the stream) off the waypoints' polyline while writing: the spline
    # through a stroke's samples leaves their chords by up to 0.3 mm at 思's sharp 3-D corners
    path_tolerance_mm: float = 0.5
    clearance_mm: float = 5.0  # transits: arm and brush this far from table, stone, the arm
    knot_step_s: float = 0.05  # ROS waypoints along transits and dwells, s apart


@dataclass
class ExportConfig:
    """What ``write_robot_outputs`` writes besides the joint trajectory."""

    scene: bool = True  # scene.glb
    scene_poses: int = 4  # robot poses drawn along the path
    meshes: str = "visual"  # "visual" or "collision" link meshes

    def check(self, prefix: str = "robot.export") -> None:
        check_ranges(
            prefix, self, {"scene_poses": (0, 1000, True, True)}, integers=("scene_poses",)
        )


@dataclass
class RobotConfig:
    """The workcell: a Franka Panda writing on paper lying on its table."""

    enabled: bool = False  # the optimiser writes robot outputs when true
    urdf: str | None = None  # None: pybullet_data's franka_panda/panda.urdf
    ee_link: str = "panda_hand"  # the brush is fixed to this link (its origin is the flange)
    home_rad: list[float] = field(default_factory=lambda: list(PANDA_HOME_RAD))
    # None: the URDF's safety_controller soft limits (= Franka datasheet q_min, q_max),
    # else its hard <limit> values
    joint_lower_rad: list[float] | None = None
    joint_upper_rad: list[float] | None = None
    velocity_limit_rad_s: list[float] | None = field(
        default_factory=lambda: list(PANDA_VELOCITY_LIMIT_RAD_S)
    )  # None: the URDF's <limit velocity>
    acceleration_limit_rad_s2: list[float] = field(
        default_factory=lambda: list(PANDA_ACCELERATION_LIMIT_RAD_S2)
    )
    jerk_limit_rad_s3: list[float] = field(default_factory=lambda: list(PANDA_JERK_LIMIT_RAD_S3))
    paper: PaperConfig = field(default_factory=PaperConfig)
    brush: BrushConfig = field(default_factory=BrushConfig)
    ink_stone: InkStoneConfig = field(default_factory=InkStoneConfig)
    dip: DipConfig = field(default_factory=DipConfig)
    motion: MotionConfig = field(default_factory=MotionConfig)
    descent: TouchConfig = field(default_factory=TouchConfig)
    lift: TouchConfig = field(default_factory=TouchConfig)
    ik: IKConfig = field(default_factory=IKConfig)
    stream: StreamConfig = field(default_factory=StreamConfig)
    export: ExportConfig = field(default_factory=ExportConfig)

    def check(self, prefix: str = "robot") -> None:
        """Raise a one-line :class:`TorchcalliError` naming ``robot.<group>.<field>``
        for a setting out of its range, before any planning."""
        angle = (-TAU, TAU, True, True, "rad")
        check_ranges(
            prefix,
            self,
            {
                "home_rad": angle,
                "joint_lower_rad": angle,
                "joint_upper_rad": angle,
                "velocity_limit_rad_s": (0.0, 100.0, False, True, "rad/s"),
            },
            lists=dict.fromkeys(
                ("home_rad", "joint_lower_rad", "joint_upper_rad", "velocity_limit_rad_s")
            ),
            optional=("joint_lower_rad", "joint_upper_rad", "velocity_limit_rad_s"),
        )
        groups = ("paper", "brush", "ink_stone", "dip", "motion", "descent", "lift", "ik", "export")
        for group in groups:
            getattr(self, group).check(f"{prefix}.{group}")


def as_robot_config(cfg: RobotConfig | Mapping | None) -> RobotConfig:
    """A :class:`RobotConfig` from itself, a Hydra ``DictConfig`` or a plain dict.

    Missing keys take their defaults; an unknown key or a wrong type is a
    :class:`TorchcalliError` naming it.
    """
    return as_config(RobotConfig, cfg, "robot config")


def check_stream_config(cfg: RobotConfig) -> None:
    """The stream's settings and the acceleration and jerk limits, else a one-line error."""
    st = cfg.stream
    ranges = {
        "stream.rate_hz": (st.rate_hz, 0.0, math.inf),
        "stream.limit_fraction": (st.limit_fraction, 0.0, 1.0),
        "stream.plan_fraction": (st.plan_fraction, 0.0, st.limit_fraction),
        "stream.smoothing_s": (st.smoothing_s, 0.0, math.inf),
        "stream.tip_acceleration_mm_s2": (st.tip_acceleration_mm_s2, 0.0, math.inf),
        "stream.path_tolerance_mm": (st.path_tolerance_mm, 0.0, math.inf),
        "stream.clearance_mm": (st.clearance_mm, 0.0, math.inf),
        "stream.knot_step_s": (st.knot_step_s, 0.0, math.inf),
    }
    for name, (value, lo, hi) in ranges.items():
        if not (math.isfinite(value) and lo < value <= hi):
            raise TorchcalliError(f"robot.{name} must be in ({lo:g}, {hi:g}], got {value}")
    for name in ("acceleration_limit_rad_s2", "jerk_limit_rad_s3"):
        values = [float(v) for v in getattr(cfg, name)]
        if not all(math.isfinite(v) and v > 0 for v in values):
            raise TorchcalliError(f"robot.{name} must be > 0 for every joint, got {values}")
