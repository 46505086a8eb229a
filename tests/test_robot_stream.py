"""The 1 kHz joint stream: timing under the Panda's limits, its checks and its files."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
import yaml

from torchcalli.errors import TorchcalliError
from torchcalli.robot.collision import check_transits
from torchcalli.robot.config import RobotConfig
from torchcalli.robot.export import FILES, plan_stream, write_robot_outputs
from torchcalli.robot.ik import plan_joints, solve_ik
from torchcalli.robot.program import (
    APPROACH,
    TRANSIT,
    WRITE,
    build_program,
    paper_pose,
    paper_to_base,
)
from torchcalli.robot.stream import (
    JointStream,
    check_path,
    check_stream,
    stream_limits,
    stroke_times,
    time_stream,
)
from torchcalli.robot.urdf import load_robot
from torchcalli.schedule import Schedule, ScheduleConfig


def corner_stroke() -> torch.Tensor:
    """An L in paper mm, a sample every 0.5 mm, turning 90 degrees at (60, 40)."""
    t = torch.arange(0, 40.5, 0.5, dtype=torch.float64)
    across = torch.stack((20 + t, 40 + 0 * t, 2 + 0 * t), 1)
    down = torch.stack((60 + 0 * t[1:], 40 + t[1:], 2 + 0 * t[1:]), 1)
    return torch.cat((across, down))


@pytest.fixture(scope="module")
def cfg():
    cfg = RobotConfig()
    cfg.dip.directions = 1
    cfg.export.scene = False
    return cfg


@pytest.fixture(scope="module")
def model(cfg):
    return load_robot(cfg)


@pytest.fixture(scope="module")
def planned(cfg, model):
    schedule = Schedule.build(1, ScheduleConfig(dip_every=0))
    home_tip = model.fk(model.home[None])[0, :3, 3]
    program = build_program([corner_stroke()], cfg, start_mm=home_tip, schedule=schedule)
    q = plan_joints(program, model, cfg.ik).q
    return program, q


@pytest.fixture(scope="module")
def stream(planned, model, cfg):
    program, q = planned
    return time_stream(program, q.numpy(), model, cfg)


def differences(q: np.ndarray, rate: float) -> list[np.ndarray]:
    """Velocity, acceleration and jerk by finite differences, at rest before and after."""
    padded = np.concatenate((q[:1], q[:1], q, q[-1:], q[-1:]))
    return [np.diff(padded, n=k, axis=0) * rate**k for k in (1, 2, 3)]


def test_sharp_corner_is_continuous_and_within_the_limits(stream, model, cfg):
    lim = stream_limits(model, cfg)
    v, a, j = differences(stream.q, stream.rate_hz)
    # within 0.9 of every limit, checked here independently of check_stream
    assert (np.abs(v) <= 0.9 * lim.velocity).all()
    assert (np.abs(a) <= 0.9 * lim.acceleration).all()
    assert (np.abs(j) <= 0.9 * lim.jerk).all()
    # continuous: from one millisecond to the next the velocity changes by at most the
    # acceleration limit's worth and the acceleration by the jerk limit's, also across
    # the corner and the joins of the segments (the old waypoints jumped by 0.3 rad/s)
    dt = 1.0 / stream.rate_hz
    assert (np.abs(np.diff(v, axis=0)) <= lim.acceleration * dt).all()
    assert (np.abs(np.diff(a, axis=0)) <= lim.jerk * dt).all()
    # it starts and ends at rest, and check_stream agrees
    assert np.abs(stream.dq[[0, -1]]).max() == np.abs(stream.ddq[[0, -1]]).max() == 0.0
    report = check_stream(stream, lim, 0.9)
    assert max(report["jerk"]) <= 0.9 and max(report["acceleration"]) <= 0.9


def test_stream_keeps_the_writing_speed_and_every_segment(stream, planned):
    program, _ = planned
    # the stroke, 80 mm at 20 mm/s, is written at the schedule's speed but for the
    # ramps at its ends and the slow-down at the corner
    planned_write = float(
        program.t[program.segment == WRITE][-1] - program.t[program.segment == APPROACH][-1]
    )
    timed = (stream.segment == WRITE).sum() / stream.rate_hz
    assert planned_write <= timed <= 1.2 * planned_write
    assert set(np.unique(stream.segment).tolist()) == set(np.unique(program.segment).tolist())
    assert np.array_equal(stream.t, np.arange(len(stream.t)) / 1000.0)


def test_stream_fk_follows_the_planned_tip_path(stream, planned, model):
    program, _ = planned
    rows = np.flatnonzero(stream.segment == WRITE)
    tip = model.fk(torch.from_numpy(stream.q[rows]))[:, :3, 3].numpy()
    # the L's two legs in the base frame; every written sample on one of them
    path = program.position[program.segment == WRITE].numpy()
    a, corner, b = program.position[program.segment == APPROACH][-1].numpy(), path[79], path[-1]

    def off(x, p, r):
        u = np.clip(((x - p) @ (r - p)) / ((r - p) @ (r - p)), 0, 1)
        return np.linalg.norm(x - (p + u[:, None] * (r - p)), axis=1)

    distance = np.minimum(off(tip, a, corner), off(tip, corner, b))
    assert distance.max() < 0.1  # mm, robot.stream.path_tolerance_mm's default is 0.5
    # it reaches the corner and both ends
    assert np.linalg.norm(tip - corner, axis=1).min() < 0.05
    assert np.linalg.norm(tip[[0, -1]] - np.stack((a, b)), axis=1).max() < 0.01


def test_a_tip_off_the_path_is_refused_naming_the_time(stream, planned, model):
    program, _ = planned
    with pytest.raises(
        TorchcalliError, match=r"mm off the planned path at t = [\d.]+ s \(write"
    ) as e:
        check_path(stream, program, model, tol_mm=1e-4)
    assert len(str(e.value).splitlines()) == 1
    assert check_path(stream, program, model, tol_mm=0.5) < 0.1


def test_plan_stream_reports_the_checks(planned, model, cfg):
    program, q = planned
    _, summary = plan_stream(program, q, model, cfg)
    assert summary["max_fraction"]["jerk"] <= 0.9
    assert summary["max_path_error_mm"] < cfg.stream.path_tolerance_mm
    assert summary["checked_samples"] > 0 and summary["min_brush_clearance_mm"] > 20
    # the schedule already ramps the L from rest and slows it for its corner under the
    # tip's acceleration cap, so the stream nearly keeps its times: 4.45 s for the
    # planned 4.30 s (measured; before the schedule ramped, 4.4 s for a planned 4.0 s)
    (slower,) = summary["strokes_slower_than_schedule"]
    assert slower["stroke"] == 0 and 1.0 < slower["timed_s"] / slower["planned_s"] < 1.05
    assert 0.0 < summary["max_time_off_schedule_s"] < 0.16


def test_the_stream_writes_at_the_results_times(stream, planned):
    """Result.times are the robot's: the stream reaches each sample of a stroke at the
    schedule's time to within 0.05 s before a sharp corner (its start: the speed filter
    and the spline's ramp from rest) and within 0.16 s after it (measured 0.047 and
    0.149 s on the L: the spline turns tighter than the samples)."""
    program, _ = planned
    (timed,) = stroke_times(stream, program)
    schedule = Schedule.build(1, ScheduleConfig(dip_every=0))
    expected = schedule.times(corner_stroke()[None])[0].numpy()
    assert timed.shape == expected.shape and timed[0] == 0.0
    off = timed - expected
    assert np.all(off > -0.005) and off.max() < 0.16
    assert abs(off[40]) < 0.05  # before the corner


def transit_stream(model, cfg, start_paper_mm, end_paper_mm) -> JointStream:
    """A ruckig transit between two brush-tip points (3,) in the paper frame, mm."""
    program = build_program([corner_stroke()], cfg, schedule=Schedule.build(1))
    ends = torch.tensor([start_paper_mm, end_paper_mm], dtype=torch.float64)
    position = paper_to_base(ends, paper_pose(cfg.paper))
    q = solve_ik(model, position, program.rotation, cfg.ik).q
    one = dataclasses.replace(
        program,
        t=torch.tensor([0.0, 1.0], dtype=torch.float64),
        position=position,
        position_paper=ends,
        segment=torch.tensor([TRANSIT, TRANSIT]),
        stroke=torch.tensor([0, 0]),
    )
    return time_stream(one, q.numpy(), model, cfg)


def test_transit_through_the_table_is_refused(model, cfg):
    # from 30 mm above the paper to 20 mm into the table (paper z > 0: into it)
    stream = transit_stream(model, cfg, [20.0, 40.0, -30.0], [60.0, 40.0, 20.0])
    with pytest.raises(
        TorchcalliError, match=r"the transit at t = [\d.]+ s brings .* the table"
    ) as e:
        check_transits(stream, model, cfg)
    assert len(str(e.value).splitlines()) == 1
    # the same move kept 10 mm above the paper passes
    clear = transit_stream(model, cfg, [20.0, 40.0, -30.0], [60.0, 40.0, -10.0])
    assert check_transits(clear, model, cfg)["checked_samples"] > 1


def test_transit_into_the_ink_stone_is_refused(model, cfg):
    # from above the stone's centre down to 5 mm below its ink surface
    x, y = cfg.ink_stone.center_mm
    z = cfg.ink_stone.surface_z_mm
    stream = transit_stream(model, cfg, [x, y, z - 30.0], [x, y, z + 5.0])
    with pytest.raises(TorchcalliError, match=r"brush tip [\d.]+ mm from the ink stone"):
        check_transits(stream, model, cfg)


def test_transit_folding_the_wrist_into_the_arm_is_refused(model, cfg):
    # from home to a posture whose wrist (joint 6 at 0.09 rad) folds link 7 onto link 5
    folded = np.array([0.0, -0.706, 0.0, -1.803, 0.0, 0.089, 0.785])
    w = np.linspace(0.0, 1.0, 2001)[:, None]
    q = (1 - w) * model.home.numpy() + w * folded
    stream = JointStream(
        t=np.arange(len(q)) / 1000.0,
        q=q,
        dq=np.gradient(q, 1e-3, axis=0),
        ddq=np.zeros_like(q),
        segment=np.full(len(q), TRANSIT),
        stroke=np.zeros(len(q), dtype=np.int64),
        waypoint=np.full(len(q), np.nan),
        knot=np.zeros(len(q), dtype=bool),
        rate_hz=1000.0,
        joint_names=model.joint_names,
    )
    with pytest.raises(TorchcalliError, match=r"panda_link5 [\d.]+ mm from the arm's panda_link7"):
        check_transits(stream, model, cfg)


def test_a_limit_violation_names_the_joint_the_time_and_the_limit(stream, model, cfg):
    q = stream.q.copy()
    q[5000:, 1] += 1e-4  # a 0.1 mrad step of joint 2 at t = 5 s
    bad = dataclasses.replace(stream, q=q)
    message = (
        r"panda_joint2 acceleration [\d.]+ rad/s\^2 at t = 4\.99\d s .* over 0\.9 of its limit 7\.5"
    )
    with pytest.raises(TorchcalliError, match=message):
        check_stream(bad, stream_limits(model, cfg), 0.9)


def test_violation_writes_no_program(tmp_path, cfg):
    bad = dataclasses.replace(cfg, stream=dataclasses.replace(cfg.stream, clearance_mm=500.0))
    with pytest.raises(TorchcalliError, match="clearance_mm"):
        write_robot_outputs([corner_stroke()], bad, tmp_path / "robot")
    assert not (tmp_path / "robot").exists()


def test_stream_files(tmp_path, cfg):
    out = tmp_path / "robot"
    summary = write_robot_outputs([corner_stroke()], cfg, out, Schedule.build(1))
    assert sorted(p.name for p in out.iterdir()) == sorted(f for f in FILES if f != "scene.glb")
    table = np.loadtxt(out / "stream.csv", delimiter=",", skiprows=1)
    header = (out / "stream.csv").read_text().splitlines()[0].split(",")
    assert header == ["t"] + [f"q{j}" for j in range(1, 8)] + [f"dq{j}" for j in range(1, 8)]
    npz = np.load(out / "stream.npz")
    assert table.shape == (len(npz["t"]), 15) == (summary["stream"]["samples"], 15)
    assert np.allclose(table[:, 1:8], npz["q"], atol=1e-9) and np.allclose(table[:, 0], npz["t"])
    msg = yaml.safe_load((out / "joint_trajectory_ros.yaml").read_text())
    assert msg["joint_names"] == [f"panda_joint{j}" for j in range(1, 8)]
    times = [
        p["time_from_start"]["sec"] + p["time_from_start"]["nanosec"] * 1e-9 for p in msg["points"]
    ]
    assert times[0] == 0 and np.all(np.diff(times) > 0)
    assert abs(times[-1] - npz["t"][-1]) < 1e-9
    knots = np.flatnonzero(npz["knot"])
    assert np.allclose([p["positions"] for p in msg["points"]], npz["q"][knots], atol=1e-9)
    assert np.allclose([p["velocities"] for p in msg["points"]], npz["dq"][knots], atol=1e-7)


@pytest.mark.parametrize(
    "key, value, message",
    [
        ("plan_fraction", 0.95, r"robot.stream.plan_fraction must be in \(0, 0.9\]"),
        ("rate_hz", 0.0, "robot.stream.rate_hz"),
        ("smoothing_s", float("nan"), "robot.stream.smoothing_s"),
    ],
)
def test_bad_stream_settings_are_user_errors(planned, model, cfg, key, value, message):
    program, q = planned
    bad = dataclasses.replace(cfg, stream=dataclasses.replace(cfg.stream, **{key: value}))
    with pytest.raises(TorchcalliError, match=message):
        time_stream(program, q.numpy(), model, bad)


@pytest.mark.parametrize("char", ["思", "我"])
def test_real_characters_stay_within_the_limits(char, model):
    """The medians of 思 and 我, a sample every 0.5 mm along their polylines (sharp
    corners kept), pressed 3 mm, the default workcell and schedule: every sample
    within 0.9 of every limit (the optimised strokes: see the README)."""
    from torchcalli.canvas import Canvas
    from torchcalli.chars import load_character

    strokes = []
    for m in load_character(char).medians_mm(Canvas()):
        m = m.to(torch.float64).numpy()
        arc = np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(m, axis=0), axis=1))))
        s = np.linspace(0.0, arc[-1], max(2, int(arc[-1] / 0.5) + 1))
        xy = np.stack([np.interp(s, arc, m[:, i]) for i in (0, 1)], 1)
        strokes.append(torch.from_numpy(np.column_stack((xy, np.full(len(s), 3.0)))))
    cfg = RobotConfig()
    home_tip = model.fk(model.home[None])[0, :3, 3]
    program = build_program(strokes, cfg, start_mm=home_tip)
    stream = time_stream(program, plan_joints(program, model, cfg.ik).q.numpy(), model, cfg)
    report = check_stream(stream, stream_limits(model, cfg), 0.9)
    assert max(max(v) for v in report.values()) <= 0.9


def test_a_tighter_jerk_limit_slows_the_pieces_the_filter_cannot_smooth(planned, model, cfg):
    """A fiftieth of the datasheet's jerk: toppra and the 30 ms filter overshoot it on the
    descent, the stroke and the dip, and those pieces are slowed as a whole until every
    sample is within 0.9 again; ruckig's transits meet it by themselves."""
    program, q = planned
    tight = dataclasses.replace(cfg, jerk_limit_rad_s3=[v / 50 for v in cfg.jerk_limit_rad_s3])
    stream = time_stream(program, q.numpy(), model, tight)
    report = check_stream(stream, stream_limits(model, tight), 0.9)
    assert max(report["jerk"]) <= 0.9
    default = time_stream(program, q.numpy(), model, cfg)
    assert stream.duration > default.duration


def test_the_descent_touches_slowly_and_rests_before_the_stroke(cfg, model):
    """robot.descent: the stream meets the paper at the touch speed at most and stays at
    rest on the stroke's first sample for the dwell; the stroke's times start after it."""
    touch = dataclasses.replace(cfg.descent, touch_speed_mm_s=2.0, dwell_s=0.3)
    slow = dataclasses.replace(cfg, descent=touch)
    home_tip = model.fk(model.home[None])[0, :3, 3]
    schedule = Schedule.build(1, ScheduleConfig(dip_every=0))
    program = build_program([corner_stroke()], slow, start_mm=home_tip, schedule=schedule)
    q = plan_joints(program, model, slow.ik).q
    stream, summary = plan_stream(program, q, model, slow)
    assert summary["max_fraction"]["jerk"] <= 0.9
    descent = np.flatnonzero((stream.segment == APPROACH) & (stream.stroke == 0))
    tip = model.fk(torch.from_numpy(stream.q[descent]))[:, :3, 3].numpy()
    pose = paper_pose(slow.paper).numpy()
    z = (tip - pose[:3, 3]) @ pose[:3, 2]  # paper z: the press depth
    speed = np.abs(np.diff(z)) * stream.rate_hz
    near = (z[1:] > -touch.touch_height_mm + 0.05) & (z[:-1] > -touch.touch_height_mm + 0.05)
    assert speed[near].max() <= 2.0 * 1.01 and speed.max() > 5.0
    # at rest on the first sample for the dwell, then the stroke
    first = corner_stroke()[0].numpy() @ pose[:3, :3].T + pose[:3, 3]
    resting = np.linalg.norm(tip - first, axis=1) < 1e-3
    assert resting.sum() >= 0.3 * stream.rate_hz
    (timed,) = stroke_times(stream, program)
    assert abs(timed[-1] - schedule.times(corner_stroke()[None])[0, -1].item()) < 0.15
