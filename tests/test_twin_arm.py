"""The twin's arm effect: a planned joint trajectory executed on the simulated Panda."""

from __future__ import annotations

import math
from dataclasses import replace
from functools import cache

import numpy as np
import pytest
import torch

from torchcalli.errors import TorchcalliError
from torchcalli.robot.config import MotionConfig, RobotConfig
from torchcalli.robot.dynamics import SimulatedArm
from torchcalli.robot.export import plan_character
from torchcalli.robot.ik import JointTrajectory
from torchcalli.robot.program import APPROACH, LIFT, WRITE, Program, paper_pose
from torchcalli.schedule import Schedule
from torchcalli.twin import arm as arm_module
from torchcalli.twin.arm import ArmConfig, ArmRun, execute

#: The corner of the L stroke and the end of the straight one, paper mm.
CORNER = np.array([60.0, 60.0])
LINE_END = np.array([90.0, 60.0])
#: A lagging controller trails by (Kd / Kp) v: ~7 mm at 80 mm/s, beyond the default limit.
LAGGING = ArmConfig(velocity_feedforward=0.0, max_tracking_error_mm=50.0)


def _l_stroke() -> torch.Tensor:
    """(121, 3) mm: 30 mm right along y = 60, a sharp 90 degree turn, 30 mm down; 2 mm deep."""
    a = torch.arange(0.0, 30.0 + 1e-9, 0.5, dtype=torch.float64)
    right = torch.stack((30 + a, 60 + 0 * a, 2 + 0 * a), dim=1)
    down = torch.stack((60 + 0 * a[1:], 60 + a[1:], 2 + 0 * a[1:]), dim=1)
    return torch.cat((right, down))


def _line() -> torch.Tensor:
    """(121, 3) mm: 60 mm straight to the right along y = 60, 2 mm deep."""
    a = torch.arange(0.0, 60.0 + 1e-9, 0.5, dtype=torch.float64)
    return torch.stack((30 + a, 60 + 0 * a, 2 + 0 * a), dim=1)


def _window(traj: JointTrajectory, a: int, b: int) -> JointTrajectory:
    """Waypoints a..b-1 of a plan, from t = 0: the arm starts there at rest."""
    p = traj.program
    program = Program(
        t=p.t[a:b] - p.t[a],
        position=p.position[a:b],
        position_paper=p.position_paper[a:b],
        rotation=p.rotation,
        segment=p.segment[a:b],
        stroke=p.stroke[a:b],
    )
    return JointTrajectory(
        program=program,
        q=traj.q[a:b],
        velocity=traj.velocity[a:b],
        position_error_mm=traj.position_error_mm[a:b],
        orientation_error_deg=traj.orientation_error_deg[a:b],
        time_scale=traj.time_scale[a:b],
        joint_names=traj.joint_names,
    )


@cache
def _plan(shape: str, speed: float):
    """(model, stroke plan from its approach to its lift, paper pose) of one synthetic stroke.

    One stroke, no dip, 10 mm above the paper: the descent, the writing at ``speed``
    mm/s and the lift (a waypoint every mm, to see the tip while it leaves the paper),
    without the long transits.
    """
    cfg = RobotConfig(motion=MotionConfig(step_mm=1.0, safe_height_mm=10.0))
    strokes = [_l_stroke() if shape == "L" else _line()]
    model, traj, _ = plan_character(strokes, cfg, Schedule(dipped=(False,), write_speed_mm_s=speed))
    segment = traj.program.segment
    a = int((segment == APPROACH).nonzero()[0]) - 1  # at rest above the stroke's start
    b = int((segment == LIFT).nonzero()[-1]) + 1
    return model, _window(traj, a, b), paper_pose(cfg.paper)


@cache
def _run(shape: str, speed: float, lagging: bool = False) -> ArmRun:
    """The stroke on the default arm, or on the lagging controller (no feed-forward)."""
    model, traj, pose = _plan(shape, speed)
    return execute(traj, model, pose, LAGGING if lagging else ArmConfig())


def _written(shape: str, speed: float, lagging: bool = False) -> tuple:
    """(commanded, achieved) (n, 3) paper mm from the stroke's first sample to its last,
    and the waypoint indices of those two samples."""
    _, traj, _ = _plan(shape, speed)
    run = _run(shape, speed, lagging)
    k = (traj.program.segment == WRITE).nonzero().flatten()
    a, b = int(k[0]) - 1, int(k[-1]) + 1  # the approach ends on the first sample
    return traj.program.position_paper[a:b].numpy(), run.tip_paper[a:b], a, b - 1


def _distance_to_polyline(point: np.ndarray, path: np.ndarray) -> float:
    """Distance in the paper plane from (2,) ``point`` to the (n, 2) polyline ``path``, mm."""
    a, d = path[:-1], path[1:] - path[:-1]
    s = np.clip(((point - a) * d).sum(-1) / np.maximum((d * d).sum(-1), 1e-30), 0.0, 1.0)
    return float(np.linalg.norm(a + s[:, None] * d - point, axis=-1).min())


# ------------------------------------------------------------------ physics


def test_run_matches_the_plan_shapes_and_frames():
    """The achieved tip in the paper frame is the base-frame tip moved by the inverse pose."""
    model, traj, pose = _plan("line", 20.0)
    run = _run("line", 20.0)
    k = len(traj.t)
    assert run.t.shape == (k,) and run.q.shape == (k, 7) and run.tip_paper.shape == (k, 3)
    np.testing.assert_array_equal(run.t, traj.t.numpy())
    # start at rest on the plan: no error at t = 0
    assert run.tracking_error_mm[0] < 1e-3
    # the tracking error is the paper-frame distance too (the paper pose is rigid)
    gap = np.linalg.norm(run.tip_paper - traj.program.position_paper.numpy(), axis=-1)
    np.testing.assert_allclose(gap, run.tracking_error_mm, atol=1e-9)
    base = model.fk(torch.from_numpy(run.q))[:, :3, 3]
    back = torch.from_numpy(run.tip_paper) @ pose[:3, :3].T + pose[:3, 3]
    torch.testing.assert_close(back, base, rtol=0, atol=1e-9)
    assert run.sim_time_s == pytest.approx(float(traj.t[-1]), abs=2e-3)
    assert run.real_time_factor > 0


def test_lagging_controller_cuts_the_corner_more_when_faster():
    """Without velocity feed-forward the tip trails the command and cuts inside the corner."""
    cut = {}
    for speed in (20.0, 80.0):
        commanded, achieved, _, _ = _written("L", speed, lagging=True)
        assert _distance_to_polyline(CORNER, commanded[:, :2]) < 1e-9  # the plan turns on it
        cut[speed] = _distance_to_polyline(CORNER, achieved[:, :2])
        # the point nearest the corner lies inside the turn (left of x = 60, below y = 60)
        near = achieved[np.argmin(np.linalg.norm(achieved[:, :2] - CORNER, axis=-1)), :2]
        assert near[0] < CORNER[0] and near[1] > CORNER[1]
    assert cut[20.0] > 0.2  # ~0.6 mm at 20 mm/s
    assert cut[80.0] > 2 * cut[20.0]  # ~2.2 mm at 80 mm/s


def test_feedforward_controller_overshoots_the_corner_more_when_faster():
    """With full velocity feed-forward the tip is on the command until the turn, then the
    arm's inertia carries it past the corner: the path swings outside it (x > 60)."""
    swing = {}
    for speed in (20.0, 80.0):
        commanded, achieved, _, _ = _written("L", speed)
        assert commanded[:, 0].max() == pytest.approx(CORNER[0], abs=1e-9)
        swing[speed] = achieved[:, 0].max() - CORNER[0]
    assert swing[20.0] > 0.2  # ~0.7 mm at 20 mm/s
    assert swing[80.0] > 2 * swing[20.0]  # ~2.9 mm at 80 mm/s


def test_lagging_controller_falls_short_of_a_fast_stroke_end():
    """When the command reaches the stroke's last sample the tip is still behind it along
    the stroke, by about (Kd / Kp) v: more at 80 than at 20 mm/s."""
    behind = {}
    for speed in (20.0, 80.0):
        commanded, achieved, _, _ = _written("line", speed, lagging=True)
        np.testing.assert_allclose(commanded[-1, :2], LINE_END, atol=1e-9)
        behind[speed] = LINE_END[0] - achieved[-1, 0]
        kp, kd = LAGGING.position_gain[0], LAGGING.velocity_gain[0]  # joints 1-4
        assert behind[speed] == pytest.approx(kd / kp * speed, rel=0.3)
    assert behind[20.0] > 0.5
    assert behind[80.0] > 3 * behind[20.0]


def test_feedforward_controller_overruns_a_fast_stroke_end():
    """With feed-forward the tip reaches the stroke's end on time, then overruns it while
    the brush still presses the paper (the lift has begun): more at 80 than at 20 mm/s."""
    overrun = {}
    for speed in (20.0, 80.0):
        _, traj, _ = _plan("line", speed)
        _, achieved, _, _ = _written("line", speed)
        assert abs(achieved[-1, 0] - LINE_END[0]) < 0.05  # on time at the last sample
        run = _run("line", speed)
        lift = (traj.program.segment == LIFT).numpy()
        pressing = lift & (run.tip_paper[:, 2] > 0)
        assert pressing.any()
        overrun[speed] = run.tip_paper[pressing, 0].max() - LINE_END[0]
    assert overrun[20.0] > 0.2  # ~0.6 mm
    assert overrun[80.0] > 2 * overrun[20.0]  # ~2.5 mm


@pytest.mark.parametrize("lagging", [False, True])
@pytest.mark.parametrize("speed", [20.0, 80.0])
def test_catalog_tracking_lag_predicts_the_simulated_arm(speed, lagging):
    """The diagnosis' model of the arm, at the nominal servo and the controller's
    feed-forward, puts the tip where the simulated arm does: the linear joint servo at
    the box centre leaves a few percent of the tip's miss."""
    from torchcalli.effects import Written, get

    commanded, achieved, _, _ = _written("L", speed, lagging)
    stroke = torch.from_numpy(commanded)[None]
    np.testing.assert_allclose(commanded, _l_stroke().numpy(), atol=1e-9)
    cfg = RobotConfig(motion=MotionConfig(step_mm=1.0, safe_height_mm=10.0))
    written = Written(speed, torch.zeros(1, dtype=torch.float64), 120.0, 10.0, cfg)
    feedforward = LAGGING.velocity_feedforward if lagging else ArmConfig().velocity_feedforward
    theta = torch.tensor([[1.0, 1.0, feedforward]], dtype=torch.float64)
    predicted = get("tracking_lag").points(stroke, theta, written)[0].numpy()
    off = np.linalg.norm(achieved - commanded, axis=-1).mean()
    miss = np.linalg.norm(achieved - predicted, axis=-1).mean()
    # measured: the command 0.10, 1.36, 1.34 and 5.8 mm off (feed-forward and lagging at
    # 20 mm/s, then at 80), the model 0.004, 0.020, 0.061 and 0.075 mm
    assert off > 0.05
    assert miss < 0.1 * off, (off, miss)


def test_stiff_gains_follow_the_plan():
    """As the joint servo stiffens the achieved tip converges to the plan: the simulation,
    the joint mapping, the brush tool and the paper frame agree with the planner's."""
    worst = []
    model, traj, pose = _plan("L", 20.0)
    for scale, hz in ((1.0, 1000.0), (10.0, 1000.0), (300.0, 4000.0)):
        kp = [scale * g for g in ArmConfig().position_gain]
        # Kd ~ sqrt(Kp): the same damping ratio at every stiffness; a faster loop keeps
        # the sampled servo stable (Kd h / I < 2 on the lightest mode, I ~ 0.1 kg m^2)
        kd = [math.sqrt(scale) * g for g in ArmConfig().velocity_gain]
        cfg = ArmConfig(position_gain=kp, velocity_gain=kd, torque_limit_scale=100.0, step_hz=hz)
        worst.append(float(execute(traj, model, pose, cfg).tracking_error_mm.max()))
    assert worst[0] > 2 * worst[1] > 20 * worst[2]  # ~0.74, 0.24, 0.005 mm
    assert worst[2] < 0.01  # mm, over the whole descent, L stroke and lift


def test_gravity_compensation_cancels_gravity():
    """The controller adds g(q) of the same URDF, so the arm moves as if weightless; without
    the compensation the PD springs carry the arm's weight and the tip sags."""
    model, traj, pose = _plan("line", 20.0)
    weightless = execute(traj, model, pose, ArmConfig(gravity=False))
    compensated = _run("line", 20.0)
    np.testing.assert_allclose(compensated.q, weightless.q, rtol=0, atol=1e-9)
    sagging = execute(
        traj, model, pose, ArmConfig(gravity_compensation=False, max_tracking_error_mm=1e3)
    )
    assert sagging.tracking_error_mm.mean() > 100 * compensated.tracking_error_mm.mean()
    # the tip sinks: paper +z (press depth) is base -z on the table
    sink = sagging.tip_paper[:, 2] - traj.program.position_paper[:, 2].numpy()
    assert np.median(sink) > 10.0  # ~30 mm: g(q) / Kp at the shoulder and elbow


def test_pd_law_equals_pybullets_pd_control():
    """The explicit torque loop is the PD law pybullet's own PD_CONTROL plugin applies
    (no compensation, no gravity: the plugin has neither)."""
    import pybullet as p

    model, traj, pose = _plan("line", 80.0)
    traj = _window(traj, 0, 40)
    cfg = ArmConfig(gravity=False, gravity_compensation=False)
    run = execute(traj, model, pose, cfg)

    arm = SimulatedArm(model)
    try:
        arm.setup(traj.q[0].numpy(), cfg.step_hz, cfg.gravity, cfg.torque_limit_scale)
        t, q = traj.t.numpy(), traj.q.numpy()
        steps = int(t[-1] * cfg.step_hz) + 2
        q_d, dq_d = arm_module._commands(t, q, np.arange(steps) * (1.0 / cfg.step_hz))
        states = []
        for i in range(steps):
            states.append(arm.angles())
            p.setJointMotorControlArray(
                arm.body,
                arm.arm,
                p.PD_CONTROL,
                targetPositions=q_d[i].tolist(),
                targetVelocities=dq_d[i].tolist(),
                positionGains=cfg.position_gain,
                velocityGains=cfg.velocity_gain,
                forces=arm.tau_max.tolist(),
                physicsClientId=arm.cid,
            )
            p.stepSimulation(physicsClientId=arm.cid)
    finally:
        arm.close()
    states = np.asarray(states)
    at = t * cfg.step_hz
    n0 = np.floor(at).astype(int)
    w = (at - n0)[:, None]
    reference = (1 - w) * states[n0] + w * states[n0 + 1]
    np.testing.assert_allclose(run.q, reference, rtol=0, atol=1e-12)


def test_same_input_same_output():
    model, traj, pose = _plan("L", 80.0)
    first = execute(traj, model, pose, ArmConfig())
    second = execute(traj, model, pose, ArmConfig())
    np.testing.assert_array_equal(first.q, second.q)
    np.testing.assert_array_equal(first.tip_paper, second.tip_paper)
    np.testing.assert_array_equal(first.tracking_error_mm, second.tracking_error_mm)


# ------------------------------------------------------------------ errors


@pytest.mark.parametrize(
    ("settings", "fix"),
    [
        # Kd / I h far past 2 at 1 kHz: the sampled damping loop chatters and diverges
        ({"velocity_gain": [5000.0], "torque_limit_scale": 1e3}, "lower twin.arm.velocity_gain"),
        ({"position_gain": [1e7], "torque_limit_scale": 1e3}, "lower twin.arm.position_gain"),
        ({"position_gain": [0.5], "velocity_gain": [0.5]}, "raise twin.arm.position_gain"),
        ({"torque_limit_scale": 0.05}, "raise twin.arm.torque_limit_scale"),
        ({"gravity_compensation": False}, "twin.arm.gravity_compensation=true"),
    ],
)
def test_arm_that_cannot_follow_raises_one_line(settings, fix):
    model, traj, pose = _plan("L", 20.0)
    with pytest.raises(TorchcalliError) as info:
        execute(traj, model, pose, ArmConfig(**settings))
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith("the simulated arm cannot follow the program")
    assert " at t = " in message and fix in message


@pytest.mark.parametrize(
    ("settings", "name"),
    [
        ({"step_hz": 0.0}, "twin.arm.step_hz"),
        ({"step_hz": -1000.0}, "twin.arm.step_hz"),
        ({"step_hz": math.nan}, "twin.arm.step_hz"),
        ({"position_gain": [-1.0]}, "twin.arm.position_gain"),
        ({"velocity_gain": [50.0, 50.0]}, "twin.arm.velocity_gain"),
        ({"torque_limit_scale": 0.0}, "twin.arm.torque_limit_scale"),
        ({"max_tracking_error_mm": -1.0}, "twin.arm.max_tracking_error_mm"),
        ({"velocity_feedforward": 1.5}, "twin.arm.velocity_feedforward"),
        ({"stream": "yes"}, "twin.arm.stream"),
    ],
)
def test_impossible_settings_raise(settings, name):
    model, traj, pose = _plan("line", 20.0)
    with pytest.raises(TorchcalliError, match=name.replace(".", r"\.")):
        execute(traj, model, pose, ArmConfig(**settings))


def test_joint_target_outside_the_limits_raises():
    model, traj, pose = _plan("line", 20.0)
    q = traj.q.clone()
    q[7, 3] = model.upper[3] + 0.05  # panda_joint4, whose upper limit is -0.0698 rad
    bad = replace(traj, q=q)
    with pytest.raises(TorchcalliError) as info:
        execute(bad, model, pose, ArmConfig())
    message = str(info.value)
    assert "\n" not in message and "panda_joint4" in message
    assert f"t = {float(traj.t[7]):.3f} s" in message


def _off_polyline(points: np.ndarray, path: np.ndarray) -> np.ndarray:
    """(n,) distance of (n, 3) points from the (m, 3) polyline ``path``, mm."""
    a, d = path[:-1], path[1:] - path[:-1]
    x = points[:, None, :] - a[None]
    s = np.clip((x * d).sum(-1) / np.maximum((d * d).sum(-1), 1e-30), 0.0, 1.0)
    return np.linalg.norm(x - s[..., None] * d, axis=-1).min(axis=1)


def test_arm_tracks_the_stream_better_than_the_waypoints():
    """Same L stroke, same gains: the 1 kHz stream, continuous in velocity and
    acceleration, keeps the tip nearer the written path than the waypoints joined
    by straight lines, whose velocity jumps at every one."""
    from torchcalli.robot.stream import time_stream
    from torchcalli.twin.arm import at_waypoints, stream_plan

    model, traj, pose = _plan("L", 20.0)
    cfg = RobotConfig(motion=MotionConfig(step_mm=1.0, safe_height_mm=10.0))
    stream = time_stream(traj.program, traj.q.numpy(), model, cfg)
    on_stream = execute(stream_plan(stream, model, pose), model, pose, ArmConfig())
    old = _run("L", 20.0)
    commanded, _, a, b = _written("L", 20.0)
    before = _off_polyline(old.tip_paper[a : b + 1], commanded)
    after = _off_polyline(on_stream.tip_paper[stream.segment == WRITE], commanded)
    # measured: mean 0.053 against 0.075 mm, worst 0.49 against 0.67 mm (at the corner
    # the stream slows to robot.stream.tip_acceleration_mm_s2; the waypoints do not)
    assert after.mean() < 0.8 * before.mean() and after.max() < 0.8 * before.max()
    # when and where the stream passes the program's waypoints, for the rest of the twin
    t, tips = at_waypoints(on_stream, stream, traj.program)
    first = int(np.flatnonzero(stream.waypoint >= a)[0])
    np.testing.assert_array_equal(tips[a], on_stream.tip_paper[first])
    assert t[a] == stream.t[first] and tips.shape == (len(traj.t), 3)
    assert np.all(np.diff(t) >= 0) and t[-1] == stream.t[-1]
