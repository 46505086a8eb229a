"""Batched inverse kinematics of the writing program, and the checks on its result.

A damped-least-squares Newton loop on pytorch-kinematics' batched forward
kinematics and geometric Jacobian solves every waypoint of a program together,
with a null-space pull towards the home configuration that picks one posture of
the redundant arm, so nearby waypoints get nearby solutions. The waypoints go in
chunks, each chunk seeded from the previous chunk's last solution, so the path
stays on one branch. Then: position and orientation errors (out of reach -> error
naming the first waypoint), joint limits, joint jumps between waypoints, and
joint velocity limits, met by slowing whole segments down (never by clipping).
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator
from dataclasses import dataclass

import torch
from torch import Tensor

from torchcalli.errors import TorchcalliError
from torchcalli.robot.config import IKConfig
from torchcalli.robot.program import SEGMENTS, Program
from torchcalli.robot.urdf import TIP_LINK, RobotModel

__all__ = [
    "IKSolution",
    "JointTrajectory",
    "one_thread",
    "orientation_error_deg",
    "plan_joints",
    "retime",
    "solve_ik",
    "trajectory_report",
]


@dataclass(frozen=True, eq=False)
class IKSolution:
    """Joint solutions of K brush-tip targets.

    Attributes:
        q: (K, J) rad.
        position_error_mm: (K,) distance of the brush tip from its target.
        orientation_error_deg: (K,) angle between the tip's and the target's orientation.
        iterations: (K,) Newton iterations each waypoint took.
    """

    q: Tensor
    position_error_mm: Tensor
    orientation_error_deg: Tensor
    iterations: Tensor


@dataclass(frozen=True, eq=False)
class JointTrajectory:
    """A program with its joint path, retimed to the velocity limits.

    Attributes:
        program: the program at the retimed times (``program.t``).
        q: (K, J) rad.
        velocity: (K, J) rad/s, (q_k - q_{k-1}) / (t_k - t_{k-1}); row 0 is zero.
        position_error_mm: (K,) forward kinematics of ``q`` against the program.
        orientation_error_deg: (K,) the same for the orientation.
        time_scale: (K,) how much the step into each waypoint was slowed (1: as planned).
        joint_names: the J joints.
    """

    program: Program
    q: Tensor
    velocity: Tensor
    position_error_mm: Tensor
    orientation_error_deg: Tensor
    time_scale: Tensor
    joint_names: tuple[str, ...]

    @property
    def t(self) -> Tensor:
        """(K,) s."""
        return self.program.t


def orientation_error_deg(rotation: Tensor, target: Tensor) -> Tensor:
    """Angle between two orientations.

    Args:
        rotation: (..., 3, 3).
        target: (..., 3, 3) or (3, 3).
    Returns:
        (...,) degrees.
    """
    R = target.mT @ rotation
    v = torch.stack((R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0]), -1)
    v = torch.cat((v, (R[..., 1, 0] - R[..., 0, 1])[..., None]), -1)
    cos = (R.diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2
    return torch.rad2deg(torch.atan2(v.norm(dim=-1) / 2, cos))


def _newton(
    model: RobotModel, position_m: Tensor, rotation: Tensor, seed: Tensor, cfg: IKConfig
) -> tuple[Tensor, Tensor]:
    """Damped least squares with a null-space posture task (Nakamura 1991; Buss 2004).

    dq = J^T (J J^T + lambda^2 I)^-1 e + (I - J^+ J) k (q_home - q), each step at most
    ``max_step_rad`` per joint, then projected into the joint limits. Converged
    waypoints leave the batch.
    """
    # pytorch_kinematics, imported where it is used: it takes a second (it loads matplotlib)
    from pytorch_kinematics.transforms.rotation_conversions import matrix_to_axis_angle

    chain = model.chain
    tip = int(chain.get_frame_indices(TIP_LINK)[0])
    q = seed.clone()
    iterations = torch.zeros(q.shape[0], dtype=torch.int64)
    active = torch.arange(q.shape[0])
    eye = torch.eye(6, dtype=q.dtype)
    lam2 = float(cfg.damping) ** 2
    tol_p, tol_r = cfg.position_tol_mm / 1000.0, float(cfg.orientation_tol_rad)
    for _ in range(int(cfg.max_iterations)):
        qa = q[active]
        frames = chain.forward_kinematics_tensor(qa)
        T = frames[tip]
        e_p = position_m[active] - T[:, :3, 3]
        e_r = matrix_to_axis_angle(rotation[active] @ T[:, :3, :3].mT)  # base frame, as J's
        e = torch.cat((e_p, e_r), dim=-1)
        J = chain.jacobian_tensor(qa, all_transforms=frames)  # (n, 6, J)
        JJt = J @ J.mT
        pinv = torch.linalg.solve(JJt + lam2 * eye, J).mT  # (n, J, 6), damped: the task step
        # the null-space projector needs the undamped pseudo-inverse, else the posture
        # pull leaks into the task and the error stalls at ~lambda^2 / sigma^2
        exact = torch.linalg.solve(JJt + 1e-12 * eye, J).mT
        posture = cfg.posture_gain * (model.home - qa)
        null = posture - (exact @ (J @ posture[..., None]))[..., 0]
        done = (
            (e_p.norm(dim=-1) < tol_p)
            & (e_r.norm(dim=-1) < tol_r)
            & (null.abs().amax(-1) < cfg.posture_tol_rad)
        )
        dq = (pinv @ e[..., None])[..., 0] + null
        scale = (cfg.max_step_rad / dq.abs().amax(-1).clamp_min(1e-12)).clamp(max=1.0)
        step = torch.clamp(qa + scale[:, None] * dq, model.lower, model.upper)
        moving = active[~done]
        q[moving] = step[~done]
        iterations[moving] += 1
        active = moving
        if active.numel() == 0:
            break
    return q, iterations


def solve_ik(
    model: RobotModel,
    position_mm: Tensor,
    rotation: Tensor,
    cfg: IKConfig,
    seed: Tensor | None = None,
) -> IKSolution:
    """Joint configurations that put the brush tip at K targets, all in one batch.

    Args:
        model: the robot with its brush.
        position_mm: (K, 3) mm, brush-tip targets in the base frame.
        rotation: (K, 3, 3) or (3, 3) target orientations in the base frame.
        cfg: solver settings.
        seed: (K, J) or (J,) rad initial guesses; None: the home configuration.
    Returns:
        :class:`IKSolution` with the errors measured by forward kinematics.
    """
    position_mm = torch.as_tensor(position_mm, dtype=torch.float64)
    if position_mm.ndim != 2 or position_mm.shape[1] != 3:
        raise TorchcalliError(f"IK targets must be (K, 3) mm, got {tuple(position_mm.shape)}")
    k, n = position_mm.shape[0], model.n_joints
    rotation = torch.as_tensor(rotation, dtype=torch.float64).expand(k, 3, 3)
    seed = model.home if seed is None else torch.as_tensor(seed, dtype=torch.float64)
    seed = torch.clamp(seed.expand(k, n), model.lower, model.upper)
    q, iterations = _newton(model, position_mm / 1000.0, rotation, seed, cfg)
    T = model.fk(q)
    return IKSolution(
        q=q,
        position_error_mm=(T[:, :3, 3] - position_mm).norm(dim=-1),
        orientation_error_deg=orientation_error_deg(T[:, :3, :3], rotation),
        iterations=iterations,
    )


@contextlib.contextmanager
def one_thread() -> Iterator[None]:
    """Run on one intra-op thread: the IK's tensors are small (chunk x 4 x 4), and on a
    busy CPU a second thread stalls every small op (the program of 思 on a 2-core CPU
    shared with other jobs: 2 s on one thread, 40 s on two; 0.7 s vs 0.5 s when idle)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


def _out_of_reach(sol: IKSolution, cfg: IKConfig) -> Tensor:
    """(K,) bool: errors beyond the accepted tolerances."""
    return (sol.position_error_mm > cfg.max_position_error_mm) | (
        sol.orientation_error_deg > cfg.max_orientation_error_deg
    )


def _solve_program(model: RobotModel, program: Program, cfg: IKConfig) -> IKSolution:
    """Chunks of consecutive waypoints, each seeded from the previous chunk's last solution.

    A waypoint of a chunk that misses its target is solved again, alone, from its
    predecessor's solution; if it still misses, it is out of reach and nothing
    after it is solved.
    """
    if cfg.chunk < 1:
        raise TorchcalliError(f"robot.ik.chunk must be >= 1, got {cfg.chunk}")
    seed, parts = model.home, []
    with one_thread():
        for a in range(0, len(program), int(cfg.chunk)):
            b = min(a + int(cfg.chunk), len(program))
            part = solve_ik(model, program.position[a:b], program.rotation, cfg, seed=seed)
            fields = {name: value.clone() for name, value in vars(part).items()}
            for i in _out_of_reach(part, cfg).nonzero().flatten().tolist():
                previous = fields["q"][i - 1] if i > 0 else seed
                one = solve_ik(
                    model, program.position[a + i][None], program.rotation, cfg, previous
                )
                if bool(_out_of_reach(one, cfg)[0]):
                    raise TorchcalliError(
                        f"{_where(program, a + i)} is out of reach: the brush tip stays "
                        f"{float(one.position_error_mm[0]):.1f} mm and "
                        f"{float(one.orientation_error_deg[0]):.2f} deg from it; "
                        "place robot.paper.xyz_mm (and the ink stone) where the arm reaches "
                        "with a vertical brush"
                    )
                for name, value in vars(one).items():
                    fields[name][i] = value[0]
            parts.append(IKSolution(**fields))
            seed = fields["q"][-1]
    return IKSolution(
        q=torch.cat([p.q for p in parts]),
        position_error_mm=torch.cat([p.position_error_mm for p in parts]),
        orientation_error_deg=torch.cat([p.orientation_error_deg for p in parts]),
        iterations=torch.cat([p.iterations for p in parts]),
    )


def _where(program: Program, k: int) -> str:
    x, y, z = program.position_paper[k].tolist()
    stroke = int(program.stroke[k])
    of = f" of stroke {stroke}" if stroke >= 0 else ""
    return (
        f"waypoint {k} of {len(program)} ({SEGMENTS[int(program.segment[k])]}{of}, "
        f"paper ({x:.1f}, {y:.1f}, {z:.1f}) mm)"
    )


def retime(program: Program, q: Tensor, velocity_limit: Tensor, margin: float) -> Tensor:
    """Slow whole segments down until every joint stays within ``margin`` of its limit.

    Each run of waypoints with the same segment and stroke is slowed by one
    factor, the largest that any of its steps needs, so a stroke keeps a constant
    writing speed; joints are never clipped.

    Args:
        program: K waypoints at their planned times.
        q: (K, J) rad.
        velocity_limit: (J,) rad/s.
        margin: target fraction of the limits, in (0, 1].
    Returns:
        (K,) factor applied to the step into each waypoint (>= 1; entry 0 is 1).
    """
    dt = program.t[1:] - program.t[:-1]
    need = ((q[1:] - q[:-1]).abs() / (margin * velocity_limit)).amax(-1)
    need = torch.where(dt > 0, need / dt.clamp_min(1e-300), torch.where(need > 0, math.inf, 0.0))
    factor = torch.ones(len(program), dtype=torch.float64)
    for a, b, _, _ in program.runs():
        steps = slice(max(a, 1), b)  # step k leads into waypoint k
        if steps.start < steps.stop:
            factor[steps] = need[steps.start - 1 : steps.stop - 1].max().clamp_min(1.0)
    return factor


def plan_joints(program: Program, model: RobotModel, cfg: IKConfig) -> JointTrajectory:
    """IK of every waypoint, the checks, and retiming to the velocity limits.

    Args:
        program: the writing program (base-frame brush-tip waypoints).
        model: the robot with its brush.
        cfg: solver settings and tolerances.
    Returns:
        The :class:`JointTrajectory`.
    Raises:
        TorchcalliError: a waypoint out of reach (the first one, with its distance),
            a joint jump (branch flip), or a limit still violated after retiming.
    """
    if not 0 < cfg.velocity_margin <= 1:
        raise TorchcalliError(
            f"robot.ik.velocity_margin must be in (0, 1], got {cfg.velocity_margin}"
        )
    sol = _solve_program(model, program, cfg)  # raises at the first waypoint out of reach
    q = sol.q
    outside = (q < model.lower - 1e-9) | (q > model.upper + 1e-9)
    if bool(outside.any()):
        k, j = (int(v) for v in outside.nonzero()[0])
        raise TorchcalliError(f"{_where(program, k)}: {model.joint_names[j]} is outside its limits")
    jump = (q[1:] - q[:-1]).abs().amax(-1)
    if len(program) > 1 and float(jump.max()) > cfg.max_joint_step_rad:
        k = int(jump.argmax()) + 1
        raise TorchcalliError(
            f"{_where(program, k)}: the joints jump by {float(jump.max()):.3f} rad from the "
            f"previous waypoint (an IK branch flip; limit robot.ik.max_joint_step_rad = "
            f"{cfg.max_joint_step_rad}); lower robot.motion.step_mm or move the paper"
        )
    factor = retime(program, q, model.velocity_limit, float(cfg.velocity_margin))
    if not bool(torch.isfinite(factor).all()):
        k = int((~torch.isfinite(factor)).nonzero()[0])
        raise TorchcalliError(f"{_where(program, k)}: the joints move in zero time")
    dt = torch.zeros(len(program), dtype=torch.float64)
    dt[1:] = (program.t[1:] - program.t[:-1]) * factor[1:]
    retimed = program.retimed(program.t[0] + torch.cumsum(dt, dim=0))
    velocity = torch.zeros_like(q)
    velocity[1:] = (q[1:] - q[:-1]) / dt[1:, None].clamp_min(1e-300)
    over = velocity.abs() > model.velocity_limit * (1 + 1e-9)
    if bool(over.any()):
        k, j = (int(v) for v in over.nonzero()[0])
        raise TorchcalliError(
            f"{_where(program, k)}: {model.joint_names[j]} moves at "
            f"{float(velocity[k, j].abs()):.3f} rad/s, over its limit "
            f"{float(model.velocity_limit[j]):.3f} rad/s after retiming"
        )
    return JointTrajectory(
        program=retimed,
        q=q,
        velocity=velocity,
        position_error_mm=sol.position_error_mm,
        orientation_error_deg=sol.orientation_error_deg,
        time_scale=factor,
        joint_names=model.joint_names,
    )


def trajectory_report(traj: JointTrajectory, model: RobotModel) -> dict:
    """Figures of a planned trajectory: errors, limit margins, speeds, slowed segments."""
    q, program = traj.q, traj.program
    margin = torch.minimum(q - model.lower, model.upper - q).amin(0)
    speed = (traj.velocity.abs() / model.velocity_limit).amax(0)
    slowed = [
        {"segment": SEGMENTS[seg], "stroke": stroke, "factor": float(traj.time_scale[a:b].max())}
        for a, b, seg, stroke in program.runs()
        if float(traj.time_scale[a:b].max()) > 1.0
    ]
    jump = (q[1:] - q[:-1]).abs().amax(-1) if len(program) > 1 else q.new_zeros(1)
    return {
        "waypoints": len(program),
        "duration_s": program.duration,
        "max_position_error_mm": float(traj.position_error_mm.max()),
        "max_orientation_error_deg": float(traj.orientation_error_deg.max()),
        "joint_limit_margin_rad": dict(zip(traj.joint_names, margin.tolist(), strict=True)),
        "min_joint_limit_margin_rad": float(margin.min()),
        "peak_velocity_fraction": dict(zip(traj.joint_names, speed.tolist(), strict=True)),
        "max_velocity_fraction": float(speed.max()),
        "max_joint_step_rad": float(jump.max()),
        "slowed_segments": slowed,
    }
