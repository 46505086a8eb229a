"""The twin's ``arm`` effect: the planned joint trajectory executed on a simulated Panda.

The robot side plans joint angles that put the brush tip exactly on the writing
program (:mod:`torchcalli.robot.ik`), piecewise linear in time. A real arm does
not follow them exactly: its joint servo needs an error to produce torque and the
links have inertia, so where the plan turns abruptly (a stroke's start and end, a
sharp corner, every kink between dense samples) the tip is carried past the turn,
and a servo without velocity feed-forward trails the command and cuts the corner.
This module runs the plan on a rigid-body simulation of the arm (pybullet,
Featherstone dynamics with the URDF's masses and inertias) under the controller a
Franka Panda runs, and returns where the brush tip really went.

The controller is a joint-space PD law with gravity and Coriolis compensation,
evaluated once per simulation step from the measured state and applied as a
torque (pybullet ``TORQUE_CONTROL``):

    tau = clamp(Kp (q_d - q) + Kd (a dq_d - dq) + C(q, dq) dq + g(q), +-tau_max)

as Franka's joint impedance control runs at 1 kHz (libfranka's
``joint_impedance_control`` example gives Kp, Kd per joint; the robot compensates
gravity itself; Franka datasheet: tau_max = 87 Nm on joints 1-4, 12 Nm on 5-7,
the URDF's ``<limit effort>``). q_d is the plan linearly interpolated in time,
dq_d its slope, fed forward with the fraction a: 1 (the default) is a trajectory
controller, which tracks a constant-velocity plan without lag and overshoots
where it turns; 0 is the impedance example's ``-Kd dq``, which trails the plan by
about (Kd / Kp) v (1.7 mm at 20 mm/s on joints 1-4) and cuts corners.

Why not pybullet's ``POSITION_CONTROL``: its motor is a velocity constraint
inside the solver with dimensionless gains, implicitly stable at any gain, so it
can neither be tuned in Nm/rad like the real servo nor go unstable like a sampled
one. The explicit law here does both; without compensation it equals pybullet's
own ``PD_CONTROL`` plugin to rounding, at a sixth of its cost per step.

Arrays out are numpy float64, as the rest of the twin (:mod:`torchcalli.twin.raster`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import Tensor

from torchcalli.checks import check_enabled, check_ranges
from torchcalli.errors import TorchcalliError
from torchcalli.robot.dynamics import FRANKA_KD_NMS_RAD, FRANKA_KP_NM_RAD, SimulatedArm
from torchcalli.robot.ik import JointTrajectory
from torchcalli.robot.program import SEGMENTS, Program
from torchcalli.robot.stream import JointStream
from torchcalli.robot.urdf import RobotModel

__all__ = [
    "ArmConfig",
    "ArmRun",
    "at_waypoints",
    "execute",
    "stream_plan",
    "validate",
]

#: Simulation steps between checks of the tracking error (one forward-kinematics batch).
CHECK_EVERY = 2000
#: Slack on the joint limits for the planned trajectory, rad (the IK projects onto them).
LIMIT_SLACK_RAD = 1e-9


@dataclass
class ArmConfig:
    """The simulated arm and its joint controller (``twin.arm``).

    Per-joint lists take J values (7 for the Panda) or one value for every joint.
    """

    enabled: bool = False  # execute the plan on the simulated arm (else the tip is exact)
    # run the robot's 1 kHz stream (torchcalli.robot.stream: continuous velocity and
    # acceleration, what a Panda is sent); false: the IK waypoints joined by straight
    # lines, whose velocity jumps at every one (what a real Panda refuses)
    stream: bool = True
    # joint stiffness Kp, Nm/rad; default: libfranka's joint impedance example, a
    # well-tuned servo: on 思 at 20 mm/s the tip is 0.3 mm off on average while
    # writing, ~1 mm where the plan turns sharply (measured on the URDF's inertias)
    position_gain: list[float] = field(default_factory=lambda: list(FRANKA_KP_NM_RAD))
    # joint damping Kd on the velocity error (a dq_d - dq), Nm s/rad; the same example's
    # values: Kd / Kp = 0.08-0.3 s, near critical damping on the URDF's inertias
    velocity_gain: list[float] = field(default_factory=lambda: list(FRANKA_KD_NMS_RAD))
    # motor torque limit as a multiple of the URDF's <limit effort> (87 / 12 Nm, the
    # Franka datasheet's tau_max); the PD torque is clipped to it
    torque_limit_scale: float = 1.0
    # simulation and control rate, Hz (Franka's control loop runs at 1 kHz); the sampled
    # PD loop is unstable once Kd / (I step_hz) > 2 for a mode of inertia I (Jury's
    # test), about 5x the default Kd at 1 kHz on the Panda URDF
    step_hz: float = 1000.0
    gravity: bool = True  # g = 9.81 m/s^2 along base -z in the simulation
    # the controller adds g(q) + C(q, dq) dq from the URDF model, as the Panda does
    # internally; false: the PD law alone holds the arm up (it sags by g / Kp)
    gravity_compensation: bool = True
    # fraction of the plan's joint velocity fed forward into the damping term,
    # Kd (a dq_d - dq): 1 = a trajectory controller (ROS joint_trajectory_controller),
    # the tip lags only where the plan accelerates and overshoots its corners; 0 =
    # libfranka's joint impedance example, Kd dq alone: the tip trails by ~(Kd / Kp) v
    # and cuts corners
    velocity_feedforward: float = 1.0
    # tip farther than this from the program at any waypoint, mm: the arm "cannot follow"
    max_tracking_error_mm: float = 5.0

    def check(self) -> None:
        """Raise a one-line :class:`TorchcalliError` for a setting out of its range."""
        validate(self)


@dataclass(frozen=True, eq=False)
class ArmRun:
    """What the simulated arm did at the K waypoints of a program.

    Attributes:
        t: (K,) s, the waypoint times (``traj.t``).
        q: (K, J) rad, achieved joint angles at those times.
        tip_paper: (K, 3) mm, achieved brush tip in the paper frame (x right, y down,
            z press depth into the paper).
        tracking_error_mm: (K,) distance of the achieved tip from the program's
            waypoint (``traj.program.position``), mm.
        sim_time_s: simulated seconds (steps / step_hz).
        wall_s: wall-clock seconds :func:`execute` took.
    """

    t: np.ndarray
    q: np.ndarray
    tip_paper: np.ndarray
    tracking_error_mm: np.ndarray
    sim_time_s: float
    wall_s: float

    @property
    def real_time_factor(self) -> float:
        """Simulated seconds per wall-clock second (> 1: faster than real time)."""
        return self.sim_time_s / max(self.wall_s, 1e-12)


def _per_joint(name: str, values: list[float] | float, n: int) -> np.ndarray:
    """(J,) float64 from J values or one; finite and >= 0, else a one-line error."""
    if isinstance(values, (int, float)):
        values = [values]
    values = [float(v) for v in values]
    if len(values) not in (1, n):
        raise TorchcalliError(
            f"twin.arm.{name} needs 1 or {n} values (one per joint), got {len(values)}"
        )
    if not all(math.isfinite(v) and v >= 0 for v in values):
        raise TorchcalliError(
            f"twin.arm.{name} must be finite and >= 0 for every joint, got {values}"
        )
    return np.broadcast_to(np.asarray(values, dtype=np.float64), (n,)).copy()


def validate(cfg: ArmConfig) -> None:
    """Raise a one-line :class:`TorchcalliError` naming ``twin.arm.<field>``.

    The loop rate is bounded by what the simulation can hold: Franka's loop runs at
    1 kHz, 20 kHz is finer than any stable servo needs, and every step is one
    pybullet step and a row of the arrays (1e12 Hz asked for terabytes).
    """
    check_enabled("twin.arm", cfg, ("enabled", "stream"))
    check_ranges(
        "twin.arm",
        cfg,
        {
            "position_gain": (0.0, 1e9, True, True, "Nm/rad"),
            "velocity_gain": (0.0, 1e7, True, True, "Nm s/rad"),
            "step_hz": (100.0, 20000.0, True, True, "Hz"),
            "torque_limit_scale": (0.0, 1e4, False, True),
            "max_tracking_error_mm": (0.0, 1000.0, False, True, "mm"),
            "velocity_feedforward": (0.0, 1.0, True, True, "(1: full feed-forward)"),
        },
        lists={"position_gain": None, "velocity_gain": None},
    )


def _check_inputs(traj: JointTrajectory, model: RobotModel, pose: Tensor) -> None:
    """Shapes, finite values, time order and the joint limits of the plan."""
    q, t = traj.q, traj.t
    k, n = len(traj.program), model.n_joints
    if q.ndim != 2 or q.shape != (k, n) or t.shape != (k,) or k < 1:
        raise TorchcalliError(
            f"the joint trajectory must have q (K, {n}) rad and t (K,) s, got q "
            f"{tuple(q.shape)} and t {tuple(t.shape)}; plan it with torchcalli.robot.plan_character"
        )
    if tuple(traj.joint_names) != tuple(model.joint_names):
        raise TorchcalliError(
            f"the joint trajectory's joints {traj.joint_names} are not the model's "
            f"{model.joint_names}; plan it with the same robot model"
        )
    if not (bool(torch.isfinite(q).all()) and bool(torch.isfinite(t).all())):
        raise TorchcalliError("the joint trajectory has a NaN or infinite angle or time; replan it")
    if k > 1 and bool((t[1:] < t[:-1]).any()):
        i = int((t[1:] < t[:-1]).nonzero()[0]) + 1
        raise TorchcalliError(
            f"the joint trajectory goes back in time at waypoint {i} (t = {float(t[i]):.4f} s "
            f"after {float(t[i - 1]):.4f} s); its times must be non-decreasing"
        )
    pose = torch.as_tensor(pose)
    if pose.shape != (4, 4) or not bool(torch.isfinite(pose).all()):
        raise TorchcalliError(
            f"the paper pose must be a finite (4, 4) transform in mm, got shape "
            f"{tuple(pose.shape)}; use torchcalli.robot.program.paper_pose(cfg.paper)"
        )
    lower, upper = model.lower.to(q), model.upper.to(q)
    outside = (q < lower - LIMIT_SLACK_RAD) | (q > upper + LIMIT_SLACK_RAD)
    if bool(outside.any()):
        i, j = (int(v) for v in outside.nonzero()[0])
        raise TorchcalliError(
            f"the joint trajectory puts {model.joint_names[j]} at {float(q[i, j]):.4f} rad at "
            f"t = {float(t[i]):.3f} s (waypoint {i}), outside its limits "
            f"[{float(lower[j]):.4f}, {float(upper[j]):.4f}] rad; replan it with "
            "torchcalli.robot.plan_character for this robot model"
        )


def _commands(t: np.ndarray, q: np.ndarray, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The plan as the controller sees it at the step times.

    Args:
        t: (K,) s, non-decreasing waypoint times.
        q: (K, J) rad.
        times: (n,) s, step times.
    Returns:
        q_d (n, J) rad, the plan linearly interpolated in time, and dq_d (n, J)
        rad/s, the slope of the segment the time lies in (zero after the end).
    """
    if len(t) == 1:
        return np.broadcast_to(q[0], (len(times), q.shape[1])).copy(), np.zeros(
            (len(times), q.shape[1])
        )
    # t[i-1] <= s < t[i]: a repeated time (zero-length step) is skipped over
    i = np.clip(np.searchsorted(t, times, side="right"), 1, len(t) - 1)
    a, b = t[i - 1], t[i]
    span = np.where(b > a, b - a, 1.0)
    w = np.clip((times - a) / span, 0.0, 1.0)[:, None]
    slope = (q[i] - q[i - 1]) / span[:, None]
    after = (times >= t[-1])[:, None]
    return q[i - 1] + w * (q[i] - q[i - 1]), np.where(after, 0.0, slope)


def _sampled_pd_unstable(
    kp: np.ndarray, kd: np.ndarray, mass: np.ndarray, h: float
) -> tuple[bool, bool]:
    """Which gain breaks the sampled joint PD loop of the arm at one posture.

    Bullet integrates semi-implicitly (velocity first, then position with the new
    velocity) and the torque is held over the step h, so the loop
    M ddq = -Kp q - Kd dq, with A = h^2 M^-1 Kp and B = h M^-1 Kd, is
    x' = [[I - A, I - B], [-A, I - B]] x for x = (q, h dq): stable iff the spectral
    radius is below 1. For one joint (a = Kp h^2 / I, b = Kd h / I) this is Jury's
    test, 0 < b < 2 and a + 2 b < 4. The light modes of the coupled arm (the
    smallest eigenvalue of M, ~0.1 kg m^2 on the Panda URDF, far below any single
    joint's inertia) set the bound. Without Kp (A = 0) the loop is unstable iff an
    eigenvalue of B exceeds 2: then the damping is to blame.

    Args:
        kp, kd: (J,) gains, Nm/rad and Nm s/rad.
        mass: (J, J) joint-space inertia matrix, kg m^2.
        h: step, s.
    Returns:
        (velocity gain too high, position gain too high).
    """
    m_inv = np.linalg.inv(mass)
    a, b = h * h * m_inv * kp, h * m_inv * kd  # M^-1 diag(K): scale the columns
    eye = np.eye(len(kp))
    loop = np.block([[eye - a, eye - b], [-a, eye - b]])
    unstable = bool(np.abs(np.linalg.eigvals(loop)).max() > 1.0 + 1e-9)
    velocity_high = bool(np.linalg.eigvals(b).real.max() >= 2.0)
    return velocity_high, unstable and not velocity_high


def _diagnose(
    arm: SimulatedArm, q: np.ndarray, cfg: ArmConfig, kp: np.ndarray, kd: np.ndarray
) -> str:
    """The setting to change when the arm misses the program at joint angles ``q`` (J,).

    In order: a sampled PD loop past its stability bound (:func:`_sampled_pd_unstable`
    with the URDF's inertia matrix there), motors too weak to hold the arm against
    gravity, gravity left uncompensated, else a loop too soft for the program.
    """
    p, cid, body = arm.p, arm.cid, arm.body
    qf = arm.full(q.tolist())
    mass = arm.mass(q)
    velocity_high, position_high = _sampled_pd_unstable(kp, kd, mass, 1.0 / cfg.step_hz)
    zeros = [0.0] * len(qf)
    gravity = np.asarray(p.calculateInverseDynamics(body, qf, zeros, zeros, physicsClientId=cid))
    if velocity_high:
        return "lower twin.arm.velocity_gain (or raise twin.arm.step_hz)"
    if position_high:
        return "lower twin.arm.position_gain (or raise twin.arm.step_hz)"
    if (np.abs(gravity[arm.slots]) > arm.tau_max).any():
        return "raise twin.arm.torque_limit_scale: the motors cannot hold the arm up"
    if cfg.gravity and not cfg.gravity_compensation:
        return "set twin.arm.gravity_compensation=true or raise twin.arm.position_gain"
    if cfg.velocity_feedforward < 1:
        return "raise twin.arm.velocity_feedforward towards 1 or raise twin.arm.position_gain"
    return "raise twin.arm.position_gain (and twin.arm.velocity_gain with it)"


def stream_plan(stream: JointStream, model: RobotModel, pose: Tensor) -> JointTrajectory:
    """The 1 kHz stream as a plan :func:`execute` runs: one waypoint a sample, each with the
    brush tip the stream commands (its forward kinematics) as the target.

    Args:
        stream: the robot's stream (:func:`torchcalli.robot.stream.time_stream`).
        model: the robot it was timed for.
        pose: (4, 4) paper frame in the base frame, mm.
    Returns:
        A :class:`JointTrajectory` of M waypoints 1 / rate_hz apart.
    """
    q = torch.from_numpy(stream.q)
    T = model.fk(q)
    pose = torch.as_tensor(pose, dtype=torch.float64)
    tip = T[:, :3, 3]
    program = Program(
        t=torch.from_numpy(stream.t),
        position=tip,
        position_paper=(tip - pose[:3, 3]) @ pose[:3, :3],
        rotation=T[0, :3, :3],
        segment=torch.from_numpy(stream.segment),
        stroke=torch.from_numpy(stream.stroke),
    )
    zeros = torch.zeros(len(stream.t), dtype=torch.float64)
    return JointTrajectory(
        program=program,
        q=q,
        velocity=torch.from_numpy(stream.dq),
        position_error_mm=zeros,
        orientation_error_deg=zeros,
        time_scale=torch.ones_like(zeros),
        joint_names=tuple(stream.joint_names),
    )


def at_waypoints(
    run: ArmRun, stream: JointStream, program: Program
) -> tuple[np.ndarray, np.ndarray]:
    """When the stream reaches each of the program's K waypoints, and where the arm's tip
    then is: the first sample at or past the waypoint. A transit's inner waypoints, which
    the stream's joint moves leave, keep the program's tip and a neighbouring piece's time.

    Returns:
        t (K,) s, non-decreasing, and tip (K, 3) paper mm.
    """
    tip = program.position_paper.numpy().astype(np.float64).copy()
    k = np.arange(len(program), dtype=np.float64)
    hit = stream.reaching(k)
    on = np.abs(stream.waypoint[hit] - k) < 1.0
    tip[on] = run.tip_paper[hit[on]]
    return stream.t[hit], tip


def _where(traj: JointTrajectory, k: int) -> str:
    program = traj.program
    stroke = int(program.stroke[k])
    of = f" of stroke {stroke}" if stroke >= 0 else ""
    return f"t = {float(traj.t[k]):.3f} s ({SEGMENTS[int(program.segment[k])]}{of})"


def execute(traj: JointTrajectory, model: RobotModel, pose: Tensor, cfg: ArmConfig) -> ArmRun:
    """Run a planned joint trajectory on the simulated arm and measure the brush tip.

    A fresh pybullet physics client in DIRECT mode (disconnected at the end, also
    on an error) loads ``model.urdf`` with a fixed base and the URDF's inertias,
    starts at ``traj.q[0]`` at rest with the fingers held on the brush, and steps
    at ``1 / cfg.step_hz`` under the PD law of the module docstring until the last
    waypoint. The joint angles at each waypoint time are interpolated linearly
    between the two steps around it; the tip is ``model.fk`` of them (brush included).

    Args:
        traj: the planned trajectory, ``traj.q`` (K, J) rad at ``traj.t`` (K,) s.
        model: the robot model it was planned for (URDF, joint names and limits).
        pose: (4, 4) paper frame in the base frame, mm
            (:func:`torchcalli.robot.program.paper_pose`).
        cfg: the arm and its controller.
    Returns:
        :class:`ArmRun` with the achieved joints and tip at the K waypoints.
    Raises:
        TorchcalliError: bad settings, a plan outside the joint limits, or an arm
            that cannot follow (non-finite state, or the tip farther than
            ``cfg.max_tracking_error_mm`` from the program), naming the time and
            the setting to change.
    """
    start = time.perf_counter()
    validate(cfg)
    n = model.n_joints
    kp = _per_joint("position_gain", cfg.position_gain, n)
    kd = _per_joint("velocity_gain", cfg.velocity_gain, n)
    _check_inputs(traj, model, pose)

    t_plan = traj.t.detach().cpu().to(torch.float64).numpy()
    q_plan = traj.q.detach().cpu().to(torch.float64).numpy()
    target = traj.program.position.detach().cpu().to(torch.float64)
    pose = torch.as_tensor(pose, dtype=torch.float64).cpu()
    h = 1.0 / float(cfg.step_hz)
    # waypoint k lies between the states after steps n0_k and n0_k + 1
    rel = (t_plan - t_plan[0]) / h
    n0 = np.floor(rel).astype(np.int64)
    frac = rel - n0
    n_steps = int(n0[-1]) + 1
    wanted = np.unique(np.concatenate((n0, n0 + 1)))
    record = np.zeros(n_steps + 1, dtype=bool)
    record[wanted] = True
    achieved = np.empty((len(t_plan), n))
    alpha = float(cfg.velocity_feedforward)

    arm = SimulatedArm(model)
    try:
        arm.setup(q_plan[0], cfg.step_hz, cfg.gravity, cfg.torque_limit_scale)
        recorded = np.full((len(wanted), n), np.nan)  # the state at each step in `wanted`
        count, done = 0, 0
        for a in range(0, n_steps, CHECK_EVERY):
            b = min(a + CHECK_EVERY, n_steps)
            q_d, dq_d = _commands(t_plan, q_plan, t_plan[0] + np.arange(a, b) * h)
            feed = kp * q_d + kd * (alpha * dq_d)
            states = arm.run(feed, kp, kd, bool(cfg.gravity_compensation), record, a)
            if b == n_steps:
                states.append(arm.angles())  # the state after the last step
            if states:
                recorded[count : count + len(states)] = states
                count += len(states)
            # the waypoints whose two bracketing states are in: interpolate, check
            last = b if b == n_steps else b - 1
            ready = int(np.searchsorted(n0 + 1, last, side="right"))
            if ready > done:
                lo = np.searchsorted(wanted, n0[done:ready])
                w = frac[done:ready, None]
                achieved[done:ready] = (1 - w) * recorded[lo] + w * recorded[lo + 1]
                _check_following(achieved, target, done, ready, traj, model, cfg, arm, kp, kd)
                done = ready
    finally:
        arm.close()

    tip = model.fk(torch.from_numpy(achieved))[:, :3, 3]
    error = (tip - target).norm(dim=-1)
    tip_paper = (tip - pose[:3, 3]) @ pose[:3, :3]  # the paper pose inverted: R^T (x - p)
    return ArmRun(
        t=t_plan.copy(),
        q=achieved,
        tip_paper=tip_paper.numpy(),
        tracking_error_mm=error.numpy(),
        sim_time_s=n_steps * h,
        wall_s=time.perf_counter() - start,
    )


def _check_following(
    achieved: np.ndarray,
    target: Tensor,
    done: int,
    ready: int,
    traj: JointTrajectory,
    model: RobotModel,
    cfg: ArmConfig,
    arm: SimulatedArm,
    kp: np.ndarray,
    kd: np.ndarray,
) -> None:
    """Raise at the first of waypoints ``done:ready`` the arm does not follow, saying why.

    Args:
        achieved: (K, J) rad, filled up to ``ready``.
        target: (K, 3) mm, the program in the base frame.
    """
    q = achieved[done:ready]
    finite = np.isfinite(q).all(axis=1)
    head = "the simulated arm cannot follow the program"
    if not finite.all():
        k = done + int(np.flatnonzero(~finite)[0])
        raise TorchcalliError(
            f"{head}: its state became non-finite at {_where(traj, k)}, the PD loop is "
            "unstable; lower twin.arm.velocity_gain and twin.arm.position_gain or raise "
            "twin.arm.step_hz"
        )
    error = (model.fk(torch.from_numpy(q))[:, :3, 3] - target[done:ready]).norm(dim=-1).numpy()
    bad = np.flatnonzero(~(error <= cfg.max_tracking_error_mm))
    if bad.size:
        i = int(bad[0])
        raise TorchcalliError(
            f"{head}: the brush tip is {error[i]:.1f} mm from it at {_where(traj, done + i)}, "
            f"over twin.arm.max_tracking_error_mm = {cfg.max_tracking_error_mm:g}; "
            f"{_diagnose(arm, q[i], cfg, kp, kd)}"
        )
