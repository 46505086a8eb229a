"""The 1 kHz joint stream a Panda accepts: time parameterisation under its joint limits.

The planned joint path (:func:`torchcalli.robot.ik.plan_joints`, one IK solution per
program waypoint) is cut into pieces that start and end at rest, and each piece
is timed on its own:

- a **path piece** (a descent, a stroke, a lift, a straight move of a dip) keeps
  its geometry: a cubic spline through its joint waypoints over the planned time
  s, timed by toppra (Pham & Pham 2018, time-optimal under the joint velocity and
  acceleration limits) with the path speed ds/dt at most 1, so a stroke is
  written at the schedule's speed wherever the limits allow. toppra's profile
  has piecewise-constant path acceleration; a box filter on the path speed
  (Biagiotti & Melchiorri 2012, FIR smoothing) makes the acceleration continuous
  and bounds the jerk, and never leaves the path. A piece is cut where a
  straight move turns (a dip's sweep back from the stone's edge), where its planned
  speed changes (a descent's slower touch) and at a dwell; a stroke is never cut.
- a **transit** (between strokes, to and from the ink stone) leaves the
  Cartesian line: a jerk-limited rest-to-rest joint move by ruckig (Berscheid &
  Kroeger 2021), phase-synchronised, so a straight line in joint space, taking
  at least the planned time (the line at ``motion.transit_speed_mm_s``);
  :mod:`torchcalli.robot.collision` checks it.

Then :func:`check_stream` measures every sample by finite differences, as the
robot's 1 kHz loop sees it, and refuses a stream outside the limits in one line.
Arrays are numpy float64.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from torchcalli.errors import TorchcalliError
from torchcalli.robot.config import RobotConfig, check_stream_config
from torchcalli.robot.program import APPROACH, LIFT, SEGMENTS, TRANSIT, WRITE, Program
from torchcalli.robot.urdf import RobotModel
from torchcalli.schedule import MIN_STEP_MM

__all__ = [
    "JointStream",
    "Limits",
    "check_path",
    "check_stream",
    "stream_limits",
    "stroke_times",
    "time_stream",
]

#: A straight move turning more than this between two steps is cut there (rest).
CORNER_DEG = 30.0
#: A straight move whose planned speed changes by more than this factor (log) is cut.
SPEED_CUT = math.log(1.1)
#: Planned seconds between toppra gridpoints at most (finer where waypoints are denser).
GRID_S = 0.05


@dataclass(frozen=True, eq=False)
class Limits:
    """Joint limits J: position (rad), velocity (rad/s), acceleration (rad/s^2), jerk (rad/s^3)."""

    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray


@dataclass(frozen=True, eq=False)
class JointStream:
    """M samples of the joint trajectory at ``rate_hz``, starting and ending at rest.

    Attributes:
        t: (M,) s, sample k at k / rate_hz.
        q: (M, J) rad.
        dq: (M, J) rad/s, central differences of ``q`` (zero at both ends).
        ddq: (M, J) rad/s^2, central differences of ``dq`` (zero at both ends).
        segment: (M,) index into :data:`~torchcalli.robot.program.SEGMENTS`.
        stroke: (M,) the stroke a sample writes or leads to; -1 for the return.
        waypoint: (M,) fractional index of the program waypoint a sample is at
            (NaN in transits, which leave the program's Cartesian path).
        knot: (M,) bool, the samples listed as waypoints of the ROS trajectory.
        rate_hz: samples per second.
        joint_names: the J joints.
    """

    t: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray
    segment: np.ndarray
    stroke: np.ndarray
    waypoint: np.ndarray
    knot: np.ndarray
    rate_hz: float
    joint_names: tuple[str, ...]

    @property
    def duration(self) -> float:
        """Seconds from the first to the last sample."""
        return float(self.t[-1] - self.t[0])

    def reaching(self, k: np.ndarray) -> np.ndarray:
        """The sample index of the first sample at or past each program waypoint ``k``
        (fractional, (n,)), among the samples on the program's path (transits leave it)."""
        rows = np.flatnonzero(~np.isnan(self.waypoint))
        return rows[np.clip(np.searchsorted(self.waypoint[rows], k - 1e-9), 0, rows.size - 1)]


def stream_limits(model: RobotModel, cfg: RobotConfig) -> Limits:
    """The model's position and velocity limits with the configured acceleration and jerk."""
    n = model.n_joints
    values = {}
    for name in ("acceleration_limit_rad_s2", "jerk_limit_rad_s3"):
        v = np.asarray(getattr(cfg, name), dtype=np.float64)
        if v.shape != (n,):
            raise TorchcalliError(f"robot.{name} needs {n} values (one per joint), got {v.size}")
        values[name] = v
    return Limits(
        lower=model.lower.numpy(),
        upper=model.upper.numpy(),
        velocity=model.velocity_limit.numpy(),
        acceleration=values["acceleration_limit_rad_s2"],
        jerk=values["jerk_limit_rad_s3"],
    )


def _pieces(program: Program) -> list[tuple[str, list[int]]]:
    """Rest-to-rest pieces: ("path", waypoints), ("hold", [k - 1, k]) or ("transit", [a, b])."""
    p, t = program.position.numpy(), program.t.numpy()
    pieces: list[tuple[str, list[int]]] = []
    for a, b, seg, _ in program.runs():
        start = max(a - 1, 0)
        if seg == TRANSIT:
            if b - 1 > start:
                pieces.append(("transit", [start, b - 1]))
            continue
        current = [start]
        for k in range(start + 1, b):
            step = p[k] - p[current[-1]]
            if not np.any(step):  # the same point: a dwell (or a repeated stroke sample)
                if seg != WRITE:
                    if len(current) > 1:
                        pieces.append(("path", current))
                    pieces.append(("hold", [current[-1], k]))
                    current = [current[-1]]
                continue
            if seg != WRITE and len(current) > 1:
                before = p[current[-1]] - p[current[-2]]
                length, previous = np.linalg.norm(step), np.linalg.norm(before)
                cos = step @ before / (length * previous)
                # a change of speed (a descent's slower touch): the spline through both
                # speeds would ring, back and forth along the line
                i, j = current[-1], current[-2]
                ratio = (length / (t[k] - t[i])) / (previous / (t[i] - t[j]))
                if cos < math.cos(math.radians(CORNER_DEG)) or abs(math.log(ratio)) > SPEED_CUT:
                    pieces.append(("path", current))
                    current = [current[-1]]
            current.append(k)
        if len(current) > 1:
            pieces.append(("path", current))
    return pieces


def _samples(duration: float, rate: float) -> np.ndarray:
    """Sample times k T / n for the whole number n = ceil(T rate): the move stretched to whole
    samples (at most one sample longer), which only lowers its speeds."""
    n = max(1, math.ceil(duration * rate - 1e-9))
    return np.arange(n + 1) * (duration / n)


def _path(q: np.ndarray, s: np.ndarray, tip: np.ndarray):
    """A cubic spline through joint waypoints ``q`` (n, J) rad at planned times ``s`` (n,) s,
    with s itself and the brush tip ``tip`` (n, 3) mm as extra coordinates: limits on
    them cap the path speed ds/dt and the tip's acceleration.

    Its parameter is the tip's arc length, scaled to the planned duration: a stroke that
    the schedule slows at a corner is the same curve as at a constant speed (a spline
    in the planned time would round the corner wider)."""
    import toppra

    chord = np.linalg.norm(np.diff(tip, axis=0), axis=1).clip(min=MIN_STEP_MM)
    u = np.concatenate(([0.0], np.cumsum(chord)))
    return toppra.SplineInterpolator(u * (s[-1] / u[-1]), np.column_stack((q, s, tip)))


def _constraints(lim: Limits, cfg: RobotConfig, tip: float) -> list:
    """toppra's constraints on a path of :func:`_path` (built once: each costs a few ms)."""
    from toppra import constraint

    f = float(cfg.stream.plan_fraction)
    # |ds/dt| <= 1: never faster than planned, so a stroke keeps the schedule's speed; the
    # tip's acceleration capped: a servo without acceleration feed-forward misses a turn or
    # a stop by about M ddq / Kp (the twin's arm: 0.7 mm at an L's corner at 20 mm/s)
    vlim = np.concatenate((f * lim.velocity, [1.0], [1e9] * 3))
    alim = np.concatenate((f * lim.acceleration, [1e9], [tip] * 3))
    return [constraint.JointVelocityConstraint(vlim), constraint.JointAccelerationConstraint(alim)]


def _time_path(path, constraints: list, cfg: RobotConfig, slow: float = 1.0) -> np.ndarray | None:
    """The path parameter (m,) at the samples of one path piece: toppra's profile, played
    ``slow`` times slower, then the box filter (None: toppra found no timing within the
    limits)."""
    import toppra

    st = cfg.stream
    rate = float(st.rate_hz)
    s = path.waypoints[0]
    # gridpoints: the waypoints, at most GRID_S apart, finer near the ends where the
    # piece ramps up from rest and down to it (toppra is time-optimal on its grid only)
    near_ends = np.concatenate((np.arange(0, 0.2, 0.005), s[-1] - np.arange(0, 0.2, 0.005)))
    coarse = [
        np.linspace(a, b, max(2, math.ceil((b - a) / GRID_S) + 1))
        for a, b in zip(s[:-1], s[1:], strict=True)
    ]
    grid = np.unique(np.concatenate([*coarse, near_ends[(near_ends > 0) & (near_ends < s[-1])]]))
    algorithm = toppra.algorithm.TOPPRA(constraints, path, gridpoints=grid)
    sdd, sd, _ = algorithm.compute_parameterization(0.0, 0.0)
    if sd is None:
        return None
    # constant path acceleration between gridpoints: dt = 2 ds / (sd_i + sd_i+1)
    sd = np.clip(sd, 0.0, None)
    ds = np.diff(grid)
    t_grid = np.concatenate(([0.0], np.cumsum(2 * ds / np.maximum(sd[:-1] + sd[1:], 1e-12))))
    times = _samples(float(t_grid[-1]) * slow, rate) / slow
    i = np.clip(np.searchsorted(t_grid, times, side="right") - 1, 0, len(ds) - 1)
    tau = times - t_grid[i]
    s_t = np.clip(grid[i] + sd[i] * tau + 0.5 * sdd[i] * tau**2, grid[i], grid[i + 1])
    s_t[-1] = s[-1]
    # the box filter on ds per sample keeps the sum (the path's end) and ramps the speed
    width = max(1, round(float(st.smoothing_s) * rate))
    step = np.convolve(np.diff(s_t), np.full(width, 1.0 / width))
    s_f = np.concatenate(([0.0], np.cumsum(step)))
    s_f[-1] = s[-1]
    return np.minimum(s_f, s[-1])


def _time_transit(
    q0: np.ndarray, q1: np.ndarray, lim: Limits, cfg: RobotConfig, minimum_s: float
) -> np.ndarray:
    """A rest-to-rest ruckig move q0 -> q1 (J,) rad taking at least ``minimum_s``, sampled
    at the rate: (m, J) rad."""
    from ruckig import InputParameter, Result, Ruckig, Synchronization, Trajectory

    n = len(q0)
    f = float(cfg.stream.plan_fraction)
    inp = InputParameter(n)
    inp.current_position, inp.target_position = q0.tolist(), q1.tolist()
    inp.current_velocity = inp.current_acceleration = [0.0] * n
    inp.target_velocity = inp.target_acceleration = [0.0] * n
    inp.max_velocity = (f * lim.velocity).tolist()
    inp.max_acceleration = (f * lim.acceleration).tolist()
    inp.max_jerk = (f * lim.jerk).tolist()
    inp.synchronization = Synchronization.Phase  # every joint on the straight joint-space line
    inp.minimum_duration = minimum_s
    trajectory = Trajectory(n)
    result = Ruckig(n).calculate(inp, trajectory)
    if result not in (Result.Working, Result.Finished):
        raise TorchcalliError(f"ruckig cannot time a transit: {result}")
    times = _samples(float(trajectory.duration), float(cfg.stream.rate_hz))
    out = np.array([trajectory.at_time(float(t))[0] for t in times])
    out[0], out[-1] = q0, q1
    return out


def _derivatives(q: np.ndarray, rate: float) -> list[np.ndarray]:
    """|velocity|, |acceleration| and |jerk| (m + 4 - order, J) of the samples (m, J),
    at rest before and after, by finite differences at ``rate``."""
    padded = np.concatenate((q[:1], q[:1], q, q[-1:], q[-1:]))
    return [np.abs(np.diff(padded, n=order, axis=0)) * rate**order for order in (1, 2, 3)]


def _fractions(q: np.ndarray, lim: Limits, rate: float) -> np.ndarray:
    """(3,) the largest fraction of the velocity, acceleration and jerk limits that
    the samples (m, J), at rest before and after, reach by finite differences."""
    limits = (lim.velocity, lim.acceleration, lim.jerk)
    pairs = zip(_derivatives(q, rate), limits, strict=True)
    return np.array([float((d / limit).max()) for d, limit in pairs])


def time_stream(
    program: Program,
    q: np.ndarray,  # (K, J) rad
    model: RobotModel,
    cfg: RobotConfig,
) -> JointStream:
    """Time the joint path of a program into the 1 kHz stream.

    Args:
        program: the program at its planned times (:func:`build_program`'s).
        q: (K, J) rad, the IK solution of each waypoint.
        model: the robot (joint names, position and velocity limits).
        cfg: the workcell; ``stream`` and the acceleration and jerk limits.
    Returns:
        The :class:`JointStream`. A piece that the filter pushed over
        ``stream.limit_fraction`` of a limit is slowed down as a whole; check the
        result with :func:`check_stream`.
    """
    check_stream_config(cfg)
    logging.getLogger("toppra").setLevel(logging.WARNING)  # two INFO lines a piece otherwise
    lim = stream_limits(model, cfg)
    st = cfg.stream
    rate = float(st.rate_hz)
    q = np.asarray(q, dtype=np.float64)
    n = q.shape[1]
    tip = program.position.numpy()
    t_plan = program.t.numpy()
    segment, stroke = program.segment.numpy(), program.stroke.numpy()
    parts: dict[str, list] = {k: [] for k in ("q", "segment", "stroke", "waypoint", "knot")}
    knot_every = max(1, round(float(st.knot_step_s) * rate))
    on_paper = _constraints(lim, cfg, float(st.tip_acceleration_mm_s2))
    off_paper = _constraints(lim, cfg, 1e9)
    for kind, idx in _pieces(program):
        last = idx[-1]
        if kind == "hold":
            m = max(1, math.ceil((t_plan[last] - t_plan[last - 1]) * rate - 1e-9))
            qs = np.repeat(q[idx[:1]], m + 1, axis=0)
            wp = np.full(m + 1, float(last))
        elif kind == "transit":
            # no faster than planned (robot.motion.transit_speed_mm_s along the line)
            qs = _time_transit(q[idx[0]], q[last], lim, cfg, t_plan[last] - t_plan[idx[0]])
            wp = np.full(len(qs), np.nan)
        else:
            # planned time along the piece, a skipped dwell left out
            steps = t_plan[idx[1:]] - t_plan[np.asarray(idx[1:]) - 1]
            s_way = np.concatenate(([0.0], np.cumsum(steps)))
            path = _path(q[idx], s_way, tip[idx])
            touching = segment[last] in (APPROACH, WRITE, LIFT)
            s_f = _time_path(path, on_paper if touching else off_paper, cfg)
            if s_f is None:
                of = f" of stroke {stroke[last]}" if stroke[last] >= 0 else ""
                raise TorchcalliError(
                    f"robot stream: toppra finds no timing of the {SEGMENTS[segment[last]]}{of} "
                    f"(waypoints {idx[0]}-{last}) within the limits; raise "
                    "robot.stream.plan_fraction or robot.stream.tip_acceleration_mm_s2"
                )
            qs = path(s_f)[:, :n]
            over = _fractions(qs, lim, rate) / float(st.limit_fraction)
            # v, a scale as 1 / c and 1 / c^2 when played c times slower; so does a jerk of
            # sampled steps in acceleration (a / dt), a smooth jerk as 1 / c^3
            stretch = 1.02 * max(over[0], math.sqrt(over[1]), math.sqrt(over[2]))
            if stretch > 1.02:  # the filter overshot: slow the whole piece, its geometry kept
                s_f = _time_path(path, on_paper if touching else off_paper, cfg, stretch)
                qs = path(s_f)[:, :n]
            wp = np.interp(s_f, path.ss_waypoints, np.asarray(idx, dtype=np.float64))
        knot = np.zeros(len(qs), dtype=bool)
        if kind == "path":  # each program waypoint: the first sample at or past it
            hit = np.searchsorted(wp, np.asarray(idx, dtype=np.float64) - 1e-9)
            knot[np.clip(hit, 0, len(qs) - 1)] = True
        else:
            knot[::knot_every] = True
        knot[[0, -1]] = True
        if parts["q"]:
            # the join held for 3 samples: no 4-sample stencil of the jerk then spans two
            # pieces, so the stream's finite differences are each piece's with the robot
            # at rest around it (what the stretch above ensures); a shared sample would
            # add the two pieces' jerks where they meet
            qs, wp = np.concatenate((qs[:1], qs)), np.concatenate((wp[:1], wp))
            knot = np.concatenate(([False], knot))
        parts["q"].append(qs)
        parts["segment"].append(np.full(len(qs), segment[last]))
        parts["stroke"].append(np.full(len(qs), stroke[last]))
        parts["waypoint"].append(wp)
        parts["knot"].append(knot)
    qs = np.concatenate(parts["q"])
    dq = np.gradient(qs, 1.0 / rate, axis=0) if len(qs) > 1 else np.zeros_like(qs)
    dq[[0, -1]] = 0.0
    ddq = np.gradient(dq, 1.0 / rate, axis=0) if len(qs) > 1 else np.zeros_like(qs)
    ddq[[0, -1]] = 0.0  # at rest: the one-sided difference there is no acceleration
    return JointStream(
        t=np.arange(len(qs)) / rate,
        q=qs,
        dq=dq,
        ddq=ddq,
        segment=np.concatenate(parts["segment"]).astype(np.int64),
        stroke=np.concatenate(parts["stroke"]).astype(np.int64),
        waypoint=np.concatenate(parts["waypoint"]),
        knot=np.concatenate(parts["knot"]),
        rate_hz=rate,
        joint_names=tuple(model.joint_names),
    )


def stroke_times(stream: JointStream, program: Program) -> list[np.ndarray]:
    """When the stream writes each sample of each stroke: (M_s,) s per stroke, from when it
    leaves the first sample (after the descent's dwell) to the first sample of the stream
    at or past each later one; the schedule's times (``Result.times``) to compare."""
    out = []
    for a, b, seg, _ in program.runs():
        if seg != WRITE:
            continue
        # it leaves the first sample (waypoint a - 1) after the last stream sample there
        start = stream.t[stream.reaching(np.array([a - 1 + 2e-9]))[0] - 1]
        hit = stream.reaching(np.arange(a, b, dtype=np.float64))
        out.append(np.concatenate(([0.0], stream.t[hit] - start)))
    return out


def _where(stream: JointStream, k: int) -> str:
    stroke = int(stream.stroke[k])
    of = f" of stroke {stroke}" if stroke >= 0 else ""
    return f"t = {float(stream.t[k]):.3f} s ({SEGMENTS[int(stream.segment[k])]}{of})"


def check_stream(
    stream: JointStream,
    lim: Limits,
    fraction: float,  # of each limit, in (0, 1]
) -> dict:
    """Every sample within the position limits and ``fraction`` of the velocity,
    acceleration and jerk limits, by finite differences at the stream's rate with
    the robot at rest before and after (libfranka's own checks work the same way).

    Returns:
        The largest fraction of each limit per joint: {"velocity": [J], ...}.
    Raises:
        TorchcalliError: the first sample over a limit, naming the joint, the
            time and the limit.
    """
    q, names, rate = stream.q, stream.joint_names, stream.rate_hz
    outside = (q < lim.lower - 1e-9) | (q > lim.upper + 1e-9)
    if outside.any():
        k, j = (int(v) for v in np.argwhere(outside)[0])
        raise TorchcalliError(
            f"robot stream: {names[j]} is at {q[k, j]:.4f} rad at {_where(stream, k)}, "
            f"outside its limits [{lim.lower[j]:.4f}, {lim.upper[j]:.4f}] rad"
        )
    report = {}
    for (order, name, unit, limit), d in zip(
        (
            (1, "velocity", "rad/s", lim.velocity),
            (2, "acceleration", "rad/s^2", lim.acceleration),
            (3, "jerk", "rad/s^3", lim.jerk),
        ),
        _derivatives(q, rate),
        strict=True,
    ):
        ratio = d / limit
        over = ratio > fraction
        if over.any():
            i, j = (int(v) for v in np.argwhere(over)[0])
            k = min(max(i - 2 + order // 2, 0), len(q) - 1)
            raise TorchcalliError(
                f"robot stream: {names[j]} {name} {d[i, j]:.4g} {unit} at {_where(stream, k)} "
                f"is over {fraction:g} of its limit {limit[j]:g} {unit}; lower "
                "robot.stream.plan_fraction or raise robot.stream.smoothing_s"
            )
        report[name] = ratio.max(axis=0).tolist()
    return report


def _segment_distance(x: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(n,) distance of points x (n, 3) from the segments a-b (n, 3)."""
    ab = b - a
    u = np.clip(((x - a) * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-300), 0.0, 1.0)
    return np.linalg.norm(x - (a + u[:, None] * ab), axis=-1)


def check_path(
    stream: JointStream,
    program: Program,
    model: RobotModel,
    tol_mm: float,  # mm
) -> float:
    """The brush tip (FK of the stream) within ``tol_mm`` of the program's polyline while it
    writes: the distance to the waypoint step a sample is in, or to the steps either
    side of it.

    Returns:
        The largest distance, mm.
    Raises:
        TorchcalliError: the first sample farther off, naming its time.
    """
    import torch

    rows = np.flatnonzero(stream.segment == WRITE)
    if rows.size == 0:
        return 0.0
    tip = model.fk(torch.from_numpy(stream.q[rows]))[:, :3, 3].numpy()
    points = program.position.numpy()
    k = np.clip(np.floor(stream.waypoint[rows]).astype(np.int64), 0, len(points) - 2)
    off = np.full(rows.size, np.inf)
    for shift in (-1, 0, 1):
        i = np.clip(k + shift, 0, len(points) - 2)
        off = np.minimum(off, _segment_distance(tip, points[i], points[i + 1]))
    worst = int(off.argmax())
    if off[worst] > tol_mm:
        first = int(np.flatnonzero(off > tol_mm)[0])
        raise TorchcalliError(
            f"robot stream: the brush tip is {off[first]:.3f} mm off the planned path at "
            f"{_where(stream, int(rows[first]))}, over robot.stream.path_tolerance_mm = "
            f"{tol_mm:g}: the spline through the stroke's samples rounds a sharp corner; "
            "sample the strokes more densely (optimize.draw_samples) or raise the tolerance"
        )
    return float(off[worst])
