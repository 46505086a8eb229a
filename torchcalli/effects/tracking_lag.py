"""``tracking_lag``: the executed path lags the commanded one.

The arm's joints follow their plan through a servo: a real Panda runs a joint PD
law (libfranka's joint impedance gains, gravity and Coriolis compensated), which
needs an error to produce torque, and its links have inertia. With e = q_d - q
the joint error obeys

    M e'' + Kd e' + Kp e = M q_d'' + (1 - a) Kd q_d'

where a is the share of the plan's velocity fed forward: the error is driven by
the plan's accelerations (the stroke's start, end and turns: the tip overshoots
them) and, without full feed-forward, by its velocity (the tip trails by about
(1 - a) (Kd / Kp) v and cuts corners). The brush tip misses the command by
J e. The effect runs this linear system on the commanded path, linearised at the
character box's centre: J, the joint velocity of a tip velocity (the inverse of
the 6-D Jacobian, orientation held) and the URDF's inertia matrix M there
(pybullet's, the same URDF the robot module plans with). Its three parameters
scale the nominal servo: ``time_scale`` s stretches its time constants
(Kp = Kp0 / s^2, Kd = Kd0 rho / s: s = 0 is a perfect servo, the identity),
``damping_scale`` rho its damping ratio, ``feedforward`` is a. What it leaves:
the configuration dependence of J and M across the box, torque limits and
friction (how close it comes to the twin's arm: docs/diagnosis.md).

Each stroke starts in the servo's steady state of the program's descent (straight
down at the approach speed, ``Written.lift_speed_mm_s``); the command between
samples is linear in time (the program's), sampled every :data:`STEP_S` for the
exact discretisation of the servo (matrix exponential, velocity held over a step).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from torchcalli.effects import Effect, Param, Written, catalogued
from torchcalli.robot.config import RobotConfig

#: Time step of the servo's discretisation, s (the twin's path is matched to 0.03 mm
#: at 2 to 20 ms alike: the command is linear between samples ~50 ms apart).
STEP_S = 0.01


@dataclass(frozen=True, eq=False)
class Servo:
    """The arm's joint servo linearised at one configuration, in the paper frame.

    Attributes:
        tip: (3, J) mm/rad, a joint error -> the tip's error.
        joints: (J, 3) rad/mm, a tip velocity -> the joint velocity (orientation held).
        mass: (J, J) kg m^2, the joint-space inertia matrix.
        kp, kd: (J,) the nominal gains, Nm/rad and Nm s/rad.
    """

    tip: torch.Tensor
    joints: torch.Tensor
    mass: torch.Tensor
    kp: torch.Tensor
    kd: torch.Tensor


_SERVOS: dict[str, Servo] = {}


def servo_of(robot: RobotConfig | None) -> Servo:
    """The nominal servo of the workcell ``robot`` (None: the default Panda) at the
    centre of its character box, just on the paper; computed once per setting."""
    from torchcalli.robot.dynamics import FRANKA_KD_NMS_RAD, FRANKA_KP_NM_RAD, mass_matrix
    from torchcalli.robot.ik import solve_ik
    from torchcalli.robot.program import brush_rotation, paper_pose, paper_to_base
    from torchcalli.robot.urdf import load_robot

    robot = RobotConfig() if robot is None else robot
    key = repr(robot)
    if key not in _SERVOS:
        model = load_robot(robot)
        pose = paper_pose(robot.paper)
        half = robot.paper.size_mm / 2
        centre = paper_to_base(torch.tensor([[half, half, 0.0]], dtype=torch.float64), pose)
        rotation = brush_rotation(pose, float(robot.brush.yaw_rad))
        q = solve_ik(model, centre, rotation, robot.ik).q[0]
        jac = model.chain.jacobian(q[None])[0]  # (6, J) base frame, m/rad and rad/rad
        r = pose[:3, :3]
        _SERVOS[key] = Servo(
            tip=(r.T @ jac[:3]) * 1000.0,
            joints=torch.linalg.pinv(jac)[:, :3] @ r / 1000.0,
            mass=torch.from_numpy(mass_matrix(model, q.numpy())),
            kp=torch.tensor(FRANKA_KP_NM_RAD, dtype=torch.float64),
            kd=torch.tensor(FRANKA_KD_NMS_RAD, dtype=torch.float64),
        )
    return _SERVOS[key]


def interp_path(t: torch.Tensor, y: torch.Tensor, grid: torch.Tensor) -> torch.Tensor:
    """(N, K, 3) samples at times t (N, K) -> (N, m, 3) at times grid (N, m), linearly;
    held at the ends."""
    n, k = t.shape
    m = grid.shape[1]
    idx = torch.searchsorted(t.detach().contiguous(), grid.detach().contiguous())
    idx = idx.clamp(1, k - 1)
    t0, t1 = t.gather(1, idx - 1), t.gather(1, idx)
    w = ((grid - t0) / (t1 - t0).clamp_min(1e-12)).clamp(0, 1)[..., None]
    y0 = y.gather(1, (idx - 1)[..., None].expand(n, m, 3))
    y1 = y.gather(1, idx[..., None].expand(n, m, 3))
    return y0 + w * (y1 - y0)


def executed(points: torch.Tensor, theta: torch.Tensor, written: Written) -> torch.Tensor:
    """(N, M, 3) commanded strokes -> where the servoed tip is at their sample times;
    theta (N, 3) = (time_scale > 0, damping_scale, feedforward)."""
    n = points.shape[0]
    servo = servo_of(written.robot)
    tip, to_joints, mass = (v.to(points) for v in (servo.tip, servo.joints, servo.mass))
    j = mass.shape[0]
    scale = theta[:, 0].clamp_min(1e-3)
    kp = servo.kp.to(points)[None] / scale[:, None] ** 2  # (N, J)
    kd = servo.kd.to(points)[None] * (theta[:, 1] / scale)[:, None]
    lag = 1.0 - theta[:, 2]
    # the state (e, e'): e'' = -M^-1 Kp e - M^-1 Kd e' + (1 - a) M^-1 Kd q_d', exactly
    # discretised over a step with q_d' held (Van Loan's block exponential)
    inverse = torch.linalg.inv(mass)
    system = points.new_zeros(n, 3 * j, 3 * j)
    system[:, :j, j : 2 * j] = torch.eye(j, dtype=points.dtype)
    system[:, j : 2 * j, :j] = -inverse[None] * kp[:, None, :]
    system[:, j : 2 * j, j : 2 * j] = -inverse[None] * kd[:, None, :]
    system[:, j : 2 * j, 2 * j :] = torch.eye(j, dtype=points.dtype)
    block = torch.linalg.matrix_exp(system * STEP_S)
    step, gain = block[:, : 2 * j, : 2 * j], block[:, : 2 * j, 2 * j :]
    drive = gain @ (inverse[None] * (kd * lag[:, None])[:, None, :])  # (N, 2J, J) per q_d'

    t = written.times(points)  # (N, M) s
    count = int(math.ceil(float(t[:, -1].max()) / STEP_S)) + 1
    grid = torch.arange(count, dtype=points.dtype) * STEP_S
    command = interp_path(t, points, grid[None].expand(n, count))  # (N, G, 3)
    descent = points.new_tensor([0.0, 0.0, written.lift_speed_mm_s]) @ to_joints.T  # (J,)
    velocity = torch.cat(
        (descent.expand(n, 1, j), ((command[:, 1:] - command[:, :-1]) / STEP_S) @ to_joints.T),
        dim=1,
    )  # (N, G, J): the descent, then each step's
    kick = torch.cat((torch.zeros_like(velocity[:, 1:]), velocity[:, 1:] - velocity[:, :-1]), -1)
    forcing = torch.einsum("nij,ngj->ngi", drive, velocity[:, 1:])  # (N, G-1, 2J)
    # the descent's steady state: e = (1 - a) Kd / Kp q_d', e' = 0
    state = torch.cat(((kd / kp) * lag[:, None] * descent, torch.zeros_like(kp)), dim=1)
    errors = [state[:, :j]]
    for k in range(count - 1):
        state = torch.einsum("nij,nj->ni", step, state + kick[:, k]) + forcing[:, k]
        errors.append(state[:, :j])
    tip_error = torch.stack(errors, dim=1) @ tip.T  # (N, G, 3) mm
    return interp_path(grid[None].expand(n, count), command - tip_error, t)


@catalogued
class TrackingLag(Effect):
    name = "tracking_lag"
    stage = "points"
    doc = "the arm's joint servo is slower (time_scale), less damped or fed forward less"
    # wide scales: a weak prior on the servo (a ninth of the diagnosis' weight); at the
    # others' scales it held time_scale near 0.8-0.9 on 心, three dots and a hook,
    # where the twin's servo was 1.22-1.36 (validation seed 6)
    params = (
        Param("time_scale", 0.0, 1.0, 0.0, 4.0, 3.0, "x nominal"),
        Param("damping_scale", 1.0, 1.0, 0.25, 4.0, 1.5, "x nominal"),
        Param("feedforward", 1.0, 0.5, 0.0, 1.0, 1.5),
    )

    def prepare(self, robot):
        servo_of(robot)

    def points(self, points, theta, written: Written):
        on = (theta[:, 0] > 0).nonzero().flatten()
        if len(on) == 0:
            return points
        return points.index_put((on,), executed(points[on], theta[on], written))
