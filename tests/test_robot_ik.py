"""Batched IK of the writing program: accuracy by independent FK, limits, retiming, reach."""

from __future__ import annotations

import re

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from tests.conftest import synthetic_strokes
from torchcalli.errors import TorchcalliError
from torchcalli.robot.config import RobotConfig
from torchcalli.robot.ik import (
    orientation_error_deg,
    plan_joints,
    retime,
    solve_ik,
    trajectory_report,
)
from torchcalli.robot.program import SEGMENTS, TRANSIT, WRITE, Program, build_program
from torchcalli.robot.urdf import load_robot


def small_config() -> RobotConfig:
    cfg = RobotConfig()
    cfg.motion.step_mm = 6.0  # a few hundred waypoints in all
    cfg.dip.directions = 2
    return cfg


@pytest.fixture(scope="module")
def model():
    return load_robot(RobotConfig())


@pytest.fixture(scope="module")
def planned(model):
    cfg = small_config()
    start = model.fk(model.home[None])[0, :3, 3]
    program = build_program(synthetic_strokes(), cfg, start_mm=start)
    return program, plan_joints(program, model, cfg.ik)


def pybullet_tip(urdf, q: np.ndarray, length_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Brush tip (K, 3) m and orientation (K, 3, 3) by pybullet's own forward kinematics."""
    import pybullet as p

    client = p.connect(p.DIRECT)
    try:
        robot = p.loadURDF(str(urdf), useFixedBase=True, physicsClientId=client)
        n = p.getNumJoints(robot, physicsClientId=client)
        links = [p.getJointInfo(robot, j, physicsClientId=client)[12].decode() for j in range(n)]
        hand = links.index("panda_hand")
        pos, rot = [], []
        for row in q:
            for j, value in enumerate(row):
                p.resetJointState(robot, j, float(value), physicsClientId=client)
            state = p.getLinkState(
                robot, hand, computeForwardKinematics=True, physicsClientId=client
            )
            R = Rotation.from_quat(state[5]).as_matrix()
            pos.append(np.array(state[4]) + length_m * R[:, 2])
            rot.append(R)
        return np.stack(pos), np.stack(rot)
    finally:
        p.disconnect(client)


def test_orientation_error_golden():
    R = torch.from_numpy(Rotation.from_euler("z", 30, degrees=True).as_matrix())
    assert torch.allclose(
        orientation_error_deg(R, torch.eye(3, dtype=torch.float64)),
        torch.tensor(30.0, dtype=torch.float64),
    )


def test_solve_ik_reaches_targets_and_batch_equals_loop(model):
    g = torch.Generator().manual_seed(0)
    q_true = model.home + 0.3 * torch.randn(6, model.n_joints, generator=g, dtype=torch.float64)
    q_true = torch.clamp(q_true, model.lower, model.upper)
    T = model.fk(q_true)
    cfg = RobotConfig().ik
    batch = solve_ik(model, T[:, :3, 3], T[:, :3, :3], cfg)
    assert float(batch.position_error_mm.max()) < 1e-3
    assert float(batch.orientation_error_deg.max()) < 1e-3
    for k in range(len(q_true)):
        one = solve_ik(model, T[k : k + 1, :3, 3], T[k, :3, :3], cfg)
        assert torch.allclose(one.q[0], batch.q[k], atol=1e-8)
        assert int(one.iterations[0]) == int(batch.iterations[k])


def test_planned_path_reproduces_program_by_pybullet_fk(model, planned):
    program, traj = planned
    assert 200 <= len(program) <= 1000
    pos, rot = pybullet_tip(model.urdf, traj.q.numpy(), 0.2)
    err_mm = np.linalg.norm(1000 * pos - program.position.numpy(), axis=1)
    R = program.rotation.numpy()
    cos = (np.einsum("ij,kij->k", R, rot) - 1) / 2  # trace(R^T R_k) = sum R * R_k
    err_deg = np.degrees(np.arccos(np.clip(cos, -1, 1)))
    assert err_mm.max() < 0.1 and err_deg.max() < 0.5
    # the brush stays vertical: tip z axis straight down in the base frame
    assert np.allclose(rot[:, :, 2], [0.0, 0.0, -1.0], atol=1e-4)


def test_joint_and_velocity_limits_hold(model, planned):
    program, traj = planned
    q, t = traj.q, traj.t
    assert bool((q >= model.lower).all() and (q <= model.upper).all())
    dt = t[1:] - t[:-1]
    assert bool((dt > 0).all())
    speed = (q[1:] - q[:-1]).abs() / dt[:, None]
    assert bool((speed <= model.velocity_limit).all())
    # one branch all along: no joint moves more than a few hundredths of a radian per step
    assert float((q[1:] - q[:-1]).abs().max()) < 0.05
    report = trajectory_report(traj, model)
    assert report["max_velocity_fraction"] <= 1.0
    assert report["min_joint_limit_margin_rad"] == pytest.approx(
        float(torch.minimum(q - model.lower, model.upper - q).min())
    )


def test_fast_moves_are_slowed_never_clipped(model, planned):
    program, traj = planned
    cfg = small_config()
    cfg.motion.transit_speed_mm_s = 1700.0  # the Panda's Cartesian limit, the most allowed
    fast_program = build_program(synthetic_strokes(), cfg, start_mm=program.position[0])
    fast = plan_joints(fast_program, model, cfg.ik)
    assert torch.allclose(fast.q, traj.q, atol=1e-9)  # same path, same joints
    speed = (fast.q[1:] - fast.q[:-1]).abs() / (fast.t[1:] - fast.t[:-1])[:, None]
    assert float((speed / (cfg.ik.velocity_margin * model.velocity_limit)).max()) <= 1 + 1e-9
    slowed = fast.time_scale > 1
    assert bool(slowed.any())
    assert bool((fast_program.segment[slowed] == TRANSIT).all())  # only the transits
    assert bool((fast.time_scale[fast_program.segment == WRITE] == 1).all())
    report = trajectory_report(fast, model)
    assert {s["segment"] for s in report["slowed_segments"]} == {"transit"}


def test_retime_by_hand():
    # joint 1 limit 1 rad/s at margin 0.5: it may move 0.5 rad per second
    q = torch.zeros(3, 2, dtype=torch.float64)
    q[1, 0], q[2, 0] = 0.25, 0.25 + 1.5  # 0.5x then 3x what the margin allows in 1 s
    program = Program(
        t=torch.tensor([0.0, 1.0, 2.0], dtype=torch.float64),
        position=torch.zeros(3, 3, dtype=torch.float64),
        position_paper=torch.zeros(3, 3, dtype=torch.float64),
        rotation=torch.eye(3, dtype=torch.float64),
        segment=torch.tensor([TRANSIT, TRANSIT, WRITE]),
        stroke=torch.tensor([0, 0, 0]),
    )
    factor = retime(program, q, torch.tensor([1.0, 1.0], dtype=torch.float64), 0.5)
    assert torch.allclose(factor, torch.tensor([1.0, 1.0, 3.0], dtype=torch.float64))


def test_unreachable_paper_names_the_first_waypoint(model):
    cfg = small_config()
    cfg.paper.xyz_mm = [1500.0, 60.0, 0.0]  # 1.5 m in front of the base: out of reach
    start = model.fk(model.home[None])[0, :3, 3]
    program = build_program(synthetic_strokes(), cfg, start_mm=start)
    with pytest.raises(TorchcalliError, match="out of reach") as info:
        plan_joints(program, model, cfg.ik)
    message = str(info.value)
    m = re.search(r"waypoint (\d+) of (\d+) \((\w+)", message)
    assert m and int(m.group(2)) == len(program)
    k = int(m.group(1))
    assert m.group(3) == SEGMENTS[int(program.segment[k])]
    distance = float(re.search(r"stays ([\d.]+) mm", message).group(1))
    assert distance > cfg.ik.max_position_error_mm
    before = solve_ik(model, program.position[:k], program.rotation, cfg.ik)
    assert float(before.position_error_mm.max()) <= cfg.ik.max_position_error_mm
