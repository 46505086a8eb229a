"""The writing program: strokes, lifts, transits and ink dips as timed brush-tip waypoints.

For each stroke: (dip at the ink stone,) move above its start, descend, write the
dense optimised trajectory at the writing speed, lift. The dip follows the paper's
section "Improving the Sim2Real Gap": press down heavily at the stone's centre to
flatten the tip, then move to the stone's edge in several directions with
decreasing extent; it restores the brush state the optimiser assumes at a stroke's
start (w = d = o = 0). The brush stays perpendicular to the paper (vertical on a
flat table) with a fixed turn about its axis.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import torch
from torch import Tensor

from torchcalli.errors import TorchcalliError
from torchcalli.robot.config import PaperConfig, RobotConfig, TouchConfig
from torchcalli.robot.urdf import rpy_to_matrix
from torchcalli.schedule import MIN_STEP_MM, Schedule

__all__ = [
    "APPROACH",
    "DIP",
    "LIFT",
    "SEGMENTS",
    "TRANSIT",
    "WRITE",
    "Program",
    "brush_rotation",
    "build_program",
    "check_on_sheet",
    "paper_pose",
    "paper_to_base",
]

#: Segment labels, indexed by ``Program.segment``.
SEGMENTS = ("approach", "write", "lift", "dip", "transit")
APPROACH, WRITE, LIFT, DIP, TRANSIT = range(len(SEGMENTS))


@dataclass(frozen=True, eq=False)
class Program:
    """K timed waypoints of the brush tip.

    Attributes:
        t: (K,) s, non-decreasing from 0.
        position: (K, 3) mm, brush tip in the robot base frame.
        position_paper: (K, 3) mm, the same in the paper frame (z < 0: above the paper).
        rotation: (3, 3) brush-tip orientation in the base frame, the same at every
            waypoint (tip z axis = paper +z, into the paper).
        segment: (K,) int64 index into :data:`SEGMENTS`: the motion that arrives at
            the waypoint (the approach ends on a stroke's first sample, the write
            covers the rest).
        stroke: (K,) int64, the stroke a waypoint writes or leads to; -1 for the
            return at the end.
    """

    t: Tensor
    position: Tensor
    position_paper: Tensor
    rotation: Tensor
    segment: Tensor
    stroke: Tensor

    def __len__(self) -> int:
        return int(self.t.shape[0])

    @property
    def duration(self) -> float:
        """Seconds from the first to the last waypoint."""
        return float(self.t[-1] - self.t[0])

    def runs(self) -> list[tuple[int, int, int, int]]:
        """Maximal runs of waypoints with the same segment and stroke.

        Returns:
            (start, stop, segment, stroke) per run, ``stop`` exclusive.
        """
        key = self.segment * (int(self.stroke.max()) + 2) + (self.stroke + 1)
        change = torch.ones_like(key, dtype=torch.bool)
        change[1:] = key[1:] != key[:-1]
        starts = change.nonzero().flatten().tolist() + [len(self)]
        return [
            (a, b, int(self.segment[a]), int(self.stroke[a]))
            for a, b in zip(starts[:-1], starts[1:], strict=True)
        ]

    @property
    def n_dips(self) -> int:
        """Number of ink dips."""
        return sum(1 for run in self.runs() if run[2] == DIP)

    def retimed(self, t: Tensor) -> Program:
        """The same waypoints at new times ``t`` (K,) s."""
        return replace(self, t=t)


def paper_pose(paper: PaperConfig) -> Tensor:
    """The paper frame in the base frame.

    Args:
        paper: ``xyz_mm`` (3,) and ``rpy_rad`` (3,), URDF fixed-axis roll-pitch-yaw.
    Returns:
        (4, 4) float64, translation in mm.
    """
    xyz, rpy = list(paper.xyz_mm), list(paper.rpy_rad)
    if len(xyz) != 3 or len(rpy) != 3 or not all(math.isfinite(v) for v in xyz + rpy):
        raise TorchcalliError(
            "robot.paper.xyz_mm and robot.paper.rpy_rad need 3 finite numbers each, "
            f"got {xyz} and {rpy}"
        )
    T = torch.eye(4, dtype=torch.float64)
    T[:3, :3] = rpy_to_matrix(torch.tensor(rpy, dtype=torch.float64))
    T[:3, 3] = torch.tensor(xyz, dtype=torch.float64)
    return T


def paper_to_base(points: Tensor, pose: Tensor) -> Tensor:
    """Paper-frame points to the base frame.

    Args:
        points: (..., 3) mm, paper frame.
        pose: (4, 4) paper frame in the base frame (:func:`paper_pose`).
    Returns:
        (..., 3) mm, base frame.
    """
    return points @ pose[:3, :3].T + pose[:3, 3]


def brush_rotation(pose: Tensor, yaw: float) -> Tensor:
    """Orientation of the brush tip: z along paper +z, x towards base x turned by ``yaw``.

    On a flat table with yaw = 0 this is the Panda's ready pose: hand z straight
    down, hand x along base +x.

    Args:
        pose: (4, 4) paper frame in the base frame.
        yaw: rad, turn about the base z axis.
    Returns:
        (3, 3) rotation in the base frame.
    """
    z = pose[:3, 2]
    c, s = math.cos(yaw), math.sin(yaw)
    x = torch.tensor([c, s, 0.0], dtype=torch.float64)
    if abs(float(x @ z)) > 0.99:  # paper on a wall: use base y turned by yaw instead
        x = torch.tensor([-s, c, 0.0], dtype=torch.float64)
    x = x - (x @ z) * z
    x = x / x.norm()
    return torch.stack((x, torch.linalg.cross(z, x), z), dim=1)


class _Waypoints:
    """Accumulates paper-frame waypoints with the time step into each."""

    def __init__(self, start: Tensor, stroke: int) -> None:
        self.points, self.dt = [start[None]], [torch.zeros(1, dtype=torch.float64)]
        self.segment, self.stroke = [TRANSIT], [stroke]

    @property
    def here(self) -> Tensor:
        return self.points[-1][-1]

    def add(self, points: Tensor, dt: Tensor, segment: int, stroke: int) -> None:
        """Append ``points`` (n, 3), each ``dt`` (n,) s after the one before."""
        self.points.append(points)
        self.dt.append(dt)
        self.segment += [segment] * len(points)
        self.stroke += [stroke] * len(points)

    def path(self, points: Tensor, speed: float, segment: int, stroke: int) -> None:
        """Follow ``points`` (n, 3) at ``speed`` mm/s."""
        previous = torch.cat((self.here[None], points[:-1]))
        ds = (points - previous).norm(dim=-1).clamp_min(MIN_STEP_MM)
        self.add(points, ds / speed, segment, stroke)

    def line(self, to: Tensor, speed: float, step: float, segment: int, stroke: int) -> None:
        """Straight to ``to`` (3,) at ``speed`` mm/s, a waypoint every ``step`` mm or less."""
        length = float((to - self.here).norm())
        if length < MIN_STEP_MM:
            return
        n = max(1, math.ceil(length / step))
        s = torch.arange(1, n + 1, dtype=torch.float64)[:, None] / n
        self.path(self.here + s * (to - self.here), speed, segment, stroke)

    def dwell(self, seconds: float, segment: int, stroke: int) -> None:
        """Stay still for ``seconds``."""
        if seconds > 0:
            self.add(
                self.here[None],
                torch.tensor([float(seconds)], dtype=torch.float64),
                segment,
                stroke,
            )


def _touch(w: _Waypoints, to: Tensor, touch: TouchConfig, step: float, segment: int, s: int):
    """A descent (to a stroke's first sample ``to``) or a lift (from its last to ``to``
    above it), straight: ``touch.speed_mm_s`` above ``touch.touch_height_mm`` over the
    paper, ``touch.touch_speed`` below it, ``touch.dwell_s`` at rest on the sample."""
    lift = segment == LIFT
    top, bottom = (to, w.here) if lift else (w.here, to)
    knee = max(-float(touch.touch_height_mm), float(top[2]))  # paper z: below is nearer
    legs = [(to, touch.speed_mm_s)]  # the sample itself above the knee: one speed
    if knee < float(bottom[2]):
        mid = torch.cat((bottom[:2], bottom.new_tensor([knee])))
        fast, slow = touch.speed_mm_s, touch.touch_speed
        legs = [(mid, slow), (to, fast)] if lift else [(mid, fast), (to, slow)]
    if lift:
        w.dwell(touch.dwell_s, segment, s)
    for point, speed in legs:
        w.line(point, speed, step, segment, s)
    if not lift:
        w.dwell(touch.dwell_s, segment, s)


def _check_strokes(trajectory: list[Tensor] | Tensor) -> list[Tensor]:
    if isinstance(trajectory, Tensor) and trajectory.ndim == 3:
        trajectory = list(trajectory.unbind(0))
    if not isinstance(trajectory, (list, tuple)):
        raise TorchcalliError(
            "the trajectory must be a list of (M_s, 3) tensors or an (S, M, 3) tensor, in mm"
        )
    if len(trajectory) == 0:
        raise TorchcalliError("the trajectory has no stroke: nothing to write")
    strokes = []
    for s, stroke in enumerate(trajectory):
        if not isinstance(stroke, Tensor) or stroke.ndim != 2 or stroke.shape[1] != 3:
            shape = tuple(stroke.shape) if isinstance(stroke, Tensor) else type(stroke).__name__
            raise TorchcalliError(f"stroke {s} must be an (M_s, 3) tensor in mm, got {shape}")
        if stroke.shape[0] < 2:
            raise TorchcalliError(f"stroke {s} has {stroke.shape[0]} sample; it needs at least 2")
        stroke = stroke.detach().to("cpu", torch.float64)
        if not bool(torch.isfinite(stroke).all()):
            raise TorchcalliError(f"stroke {s} has a NaN or infinite coordinate")
        strokes.append(stroke)
    return strokes


def check_on_sheet(trajectory: list[Tensor] | Tensor, paper: PaperConfig) -> None:
    """Refuse strokes that leave the sheet, before any planning.

    The sheet is the character box (``paper.size_mm``) with ``paper.margin_mm``
    around it; |z| is at most :data:`torchcalli.simulate.MAX_Z_MM`. A trajectory
    scaled by 1e6 was otherwise cut into waypoints for a minute (12 GB) before the
    IK blamed ``robot.paper.xyz_mm``.

    Args:
        trajectory: S tensors (M_s, 3) mm (or one (S, M, 3) tensor), paper frame.
        paper: the paper's size and margin.
    """
    from torchcalli.simulate import MAX_Z_MM

    size, margin = float(paper.size_mm), float(paper.margin_mm)
    lo, hi = -margin, size + margin
    for s, stroke in enumerate(_check_strokes(trajectory)):
        xy, z = stroke[:, :2], stroke[:, 2]
        if not bool(((xy >= lo) & (xy <= hi)).all() & (z.abs() <= MAX_Z_MM).all()):
            raise TorchcalliError(
                f"the trajectory leaves the sheet in stroke {s}: x, y must be within {lo:g} to "
                f"{hi:g} mm (robot.paper.size_mm {size:g} and margin_mm {margin:g}) and |z| "
                f"<= {MAX_Z_MM:g} mm, got x, y {float(xy.min()):g} to {float(xy.max()):g}, "
                f"z {float(z.min()):g} to {float(z.max()):g}"
            )


def _dip(w: _Waypoints, cfg: RobotConfig, stroke: int) -> None:
    """Paper, "Improving the Sim2Real Gap": press to flatten, then edges with shrinking extent."""
    m, d, stone = cfg.motion, cfg.dip, cfg.ink_stone
    cx, cy = (float(v) for v in stone.center_mm)
    zs = float(stone.surface_z_mm)

    def at(x: float, y: float, z: float) -> Tensor:
        return torch.tensor([x, y, z], dtype=torch.float64)

    w.line(at(cx, cy, zs - m.safe_height_mm), m.transit_speed_mm_s, m.step_mm, TRANSIT, stroke)
    w.line(at(cx, cy, zs + d.press_depth_mm), d.plunge_speed_mm_s, m.step_mm, DIP, stroke)
    w.dwell(d.press_dwell_s, DIP, stroke)
    w.line(at(cx, cy, zs + d.wipe_depth_mm), d.plunge_speed_mm_s, m.step_mm, DIP, stroke)
    for k in range(d.directions):
        frac = k / (d.directions - 1) if d.directions > 1 else 0.0
        extent = (d.extent_first + frac * (d.extent_last - d.extent_first)) * stone.radius_mm
        angle = d.start_angle_rad + 2 * math.pi * k / d.directions
        edge = at(
            cx + extent * math.cos(angle), cy + extent * math.sin(angle), zs + d.wipe_depth_mm
        )
        w.line(edge, m.dip_speed_mm_s, m.step_mm, DIP, stroke)
        w.line(at(cx, cy, zs + d.wipe_depth_mm), m.dip_speed_mm_s, m.step_mm, DIP, stroke)
    w.line(at(cx, cy, zs - m.safe_height_mm), d.plunge_speed_mm_s, m.step_mm, DIP, stroke)


def build_program(
    trajectory: list[Tensor] | Tensor,
    cfg: RobotConfig,
    start_mm: Tensor | None = None,
    schedule: Schedule | None = None,
) -> Program:
    """The whole writing program of a character.

    Args:
        trajectory: S tensors (M_s, 3) mm in the paper frame (or one (S, M, 3)
            tensor), the optimised dense trajectory of each stroke (z = press
            depth), in writing order.
        cfg: the workcell (paper pose, brush, ink stone, dip, motion).
        start_mm: (3,) mm, base frame, where the brush tip starts and returns
            (e.g. the tip at the home configuration); None: above the first
            stroke's start at the safe height.
        schedule: when to dip and how fast to write (:mod:`torchcalli.schedule`);
            None: dip before every stroke, write at 20 mm/s.
    Returns:
        The :class:`Program`, K waypoints. Strokes are written at the schedule's
        speed along their 3-D path, each stroke's samples at
        ``schedule.times`` after its first; straight moves get a waypoint every
        ``motion.step_mm`` at their own speeds.
    """
    strokes = _check_strokes(trajectory)
    cfg.check()
    check_on_sheet(strokes, cfg.paper)
    schedule = Schedule.build(len(strokes)) if schedule is None else schedule
    schedule.check_strokes(len(strokes))
    pose = paper_pose(cfg.paper)
    m = cfg.motion
    safe = -float(m.safe_height_mm)
    if start_mm is None:
        start = torch.cat((strokes[0][0, :2], torch.tensor([safe], dtype=torch.float64)))
    else:
        start_mm = torch.as_tensor(start_mm, dtype=torch.float64).reshape(3)
        start = (start_mm - pose[:3, 3]) @ pose[:3, :3]  # base -> paper
    w = _Waypoints(start, stroke=0)
    for s, points in enumerate(strokes):
        if schedule.dipped[s]:
            _dip(w, cfg, s)
        first, last = points[0], points[-1]
        above_first = torch.cat((first[:2], first.new_tensor([safe])))
        above_last = torch.cat((last[:2], last.new_tensor([safe])))
        w.line(above_first, m.transit_speed_mm_s, m.step_mm, TRANSIT, s)
        _touch(w, first, cfg.descent, m.step_mm, APPROACH, s)
        w.add(points[1:], schedule.times(points[None])[0].diff(), WRITE, s)
        _touch(w, above_last, cfg.lift, m.step_mm, LIFT, s)
    w.line(start, m.transit_speed_mm_s, m.step_mm, TRANSIT, -1)

    position_paper = torch.cat(w.points)
    t = torch.cumsum(torch.cat(w.dt), dim=0)
    return Program(
        t=t,
        position=paper_to_base(position_paper, pose),
        position_paper=position_paper,
        rotation=brush_rotation(pose, float(cfg.brush.yaw_rad)),
        segment=torch.tensor(w.segment, dtype=torch.int64),
        stroke=torch.tensor(w.stroke, dtype=torch.int64),
    )
