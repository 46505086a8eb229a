"""The writing program (strokes, lifts, dips, timing) and scripts/robot.py end to end."""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import runpy
import subprocess
import sys

import numpy as np
import pytest
import torch
import trimesh
from scipy.spatial.transform import Rotation

from tests.conftest import REPO, synthetic_strokes
from torchcalli.canvas import Canvas
from torchcalli.errors import TorchcalliError
from torchcalli.optimize import Result
from torchcalli.robot.config import RobotConfig, TouchConfig
from torchcalli.robot.export import FILES, write_robot_outputs
from torchcalli.robot.program import (
    APPROACH,
    DIP,
    LIFT,
    TRANSIT,
    WRITE,
    build_program,
    paper_pose,
)
from torchcalli.schedule import Schedule, ScheduleConfig

SCRIPT = REPO / "scripts" / "robot.py"
FAST = ["robot.export.meshes=collision", "robot.motion.step_mm=10", "robot.dip.directions=2"]


def write_runs(program):
    return [(a, b) for a, b, seg, _ in program.runs() if seg == WRITE]


def test_segments_of_each_stroke_in_order():
    strokes = synthetic_strokes()
    program = build_program(strokes, RobotConfig(), start_mm=torch.tensor([300.0, 0.0, 400.0]))
    labels = [(seg, stroke) for _, _, seg, stroke in program.runs()]
    expected = []
    for s in range(len(strokes)):
        expected += [(TRANSIT, s), (DIP, s), (TRANSIT, s), (APPROACH, s), (WRITE, s), (LIFT, s)]
    assert labels == expected + [(TRANSIT, -1)]
    assert program.n_dips == len(strokes)
    # back where it started
    assert torch.allclose(
        program.position[-1], torch.tensor([300.0, 0.0, 400.0], dtype=torch.float64)
    )


def test_dip_and_lift_between_consecutive_strokes():
    cfg = RobotConfig()
    program = build_program(synthetic_strokes(), cfg)
    z = program.position_paper[:, 2]
    runs = program.runs()
    lifts = [(a, b) for a, b, seg, _ in runs if seg == LIFT]
    approaches = [(a, b) for a, b, seg, _ in runs if seg == APPROACH]
    assert len(lifts) == len(approaches) == 3
    for (_, lifted), (descend, _) in zip(lifts[:-1], approaches[1:], strict=True):
        between = slice(lifted - 1, descend)  # lifted off one stroke .. above the next one
        assert float(z[lifted - 1]) == -cfg.motion.safe_height_mm
        assert bool((program.segment[between] == DIP).any())
        assert float(z[between].max()) < 0  # off the paper all the way


def test_written_waypoints_are_the_strokes_in_the_base_frame():
    cfg = RobotConfig()
    strokes = synthetic_strokes()
    program = build_program(strokes, cfg)
    R = Rotation.from_euler("xyz", cfg.paper.rpy_rad).as_matrix()  # URDF rpy: extrinsic x, y, z
    for (a, b), stroke in zip(write_runs(program), strokes, strict=True):
        # the approach ends on the stroke's first sample, the write covers the rest
        assert torch.equal(program.position_paper[a - 1 : b], stroke)
        expected = stroke.numpy() @ R.T + np.array(cfg.paper.xyz_mm)
        assert np.allclose(program.position[a - 1 : b].numpy(), expected, atol=1e-9)
    # paper on the table: paper x = base -y, y = base -x, z (into the paper) = base -z
    assert np.allclose(
        paper_pose(cfg.paper)[:3, :3].numpy(), [[0, -1, 0], [-1, 0, 0], [0, 0, -1]], atol=1e-12
    )
    # brush vertical, hand as in the ready pose
    assert np.allclose(program.rotation.numpy(), np.diag([1.0, -1.0, -1.0]), atol=1e-12)


def test_speeds_and_spacing():
    cfg = RobotConfig()
    program = build_program(synthetic_strokes(), cfg)
    ds = (program.position[1:] - program.position[:-1]).norm(dim=-1)
    dt = program.t[1:] - program.t[:-1]
    seg = program.segment[1:]
    assert bool((dt > 0).all())
    for label, speed in [
        (TRANSIT, cfg.motion.transit_speed_mm_s),
        (APPROACH, cfg.descent.speed_mm_s),
        (LIFT, cfg.lift.speed_mm_s),
    ]:
        assert torch.allclose(
            ds[seg == label] / dt[seg == label], torch.tensor(speed, dtype=torch.float64)
        )
    # strokes: from rest to rest at most at the writing speed, as the schedule times them
    schedule = Schedule.build(3)
    writing = ds[seg == WRITE] / dt[seg == WRITE]
    assert float(writing.max()) <= schedule.write_speed_mm_s + 1e-9
    assert float(writing.min()) < 0.5 * schedule.write_speed_mm_s  # the ramps from rest
    assert float(ds[seg != WRITE].max()) <= cfg.motion.step_mm + 1e-9
    assert program.duration == pytest.approx(float(program.t[-1]))


def test_descent_and_lift_have_their_own_speeds_and_dwells():
    """robot.descent / robot.lift: fast to touch_height_mm over the paper, slow nearer
    it, and at rest on the stroke's first and last samples for their dwells."""
    touch = TouchConfig(speed_mm_s=40.0, touch_speed_mm_s=4.0, touch_height_mm=3.0, dwell_s=0.25)
    cfg = RobotConfig(descent=touch, lift=dataclasses.replace(touch, dwell_s=0.1))
    stroke = synthetic_strokes()[0]
    program = build_program([stroke], cfg)
    runs = {seg: (a, b) for a, b, seg, st in program.runs() if st == 0 and seg in (APPROACH, LIFT)}
    for seg, dwell, first in ((APPROACH, 0.25, False), (LIFT, 0.1, True)):
        a, b = runs[seg]
        z = program.position_paper[a - 1 : b, 2]
        dt = program.t[a:b] - program.t[a - 1 : b - 1]
        dz = (z[1:] - z[:-1]).abs()
        still = dz < 1e-12
        assert int(still.sum()) == 1 and float(dt[still][0]) == pytest.approx(dwell)
        assert bool(still[0]) == first  # the lift waits first, the descent last
        speed = dz[~still] / dt[~still]
        near = torch.minimum(z[1:], z[:-1])[~still] > -3.0 - 1e-9  # a step within 3 mm of it
        assert torch.allclose(speed[near], torch.tensor(4.0, dtype=torch.float64))
        assert torch.allclose(speed[~near], torch.tensor(40.0, dtype=torch.float64))
    with pytest.raises(TorchcalliError, match=r"robot.descent.touch_speed_mm_s"):
        bad = RobotConfig(descent=TouchConfig(touch_speed_mm_s=0.0))
        build_program([stroke], bad)


def test_dip_presses_then_wipes_with_shrinking_extent():
    cfg = RobotConfig()
    stone, dip = cfg.ink_stone, cfg.dip
    program = build_program(synthetic_strokes()[:1], cfg)
    a, b = next((a, b) for a, b, seg, _ in program.runs() if seg == DIP)
    p = program.position_paper[a:b]
    centre = torch.tensor(stone.center_mm, dtype=torch.float64)
    r = (p[:, :2] - centre).norm(dim=-1)
    assert float(r.max()) <= stone.radius_mm
    deepest = int(p[:, 2].argmax())
    assert float(p[deepest, 2]) == pytest.approx(stone.surface_z_mm + dip.press_depth_mm)
    assert float(r[deepest]) == pytest.approx(0.0, abs=1e-9)
    # it stays pressed for the dwell
    assert float((program.t[a:b][1:] - program.t[a:b][:-1]).max()) == pytest.approx(
        dip.press_dwell_s
    )
    # the farthest point of each outward move: extents 0.9, 0.7, 0.5, 0.3 of the radius,
    # directions 0, 90, 180, 270 degrees
    peaks = [k for k in range(1, len(r) - 1) if r[k] > r[k - 1] and r[k] >= r[k + 1] and r[k] > 1]
    extents = torch.linspace(dip.extent_first, dip.extent_last, dip.directions) * stone.radius_mm
    assert torch.allclose(r[peaks], extents.double())
    angles = torch.atan2(p[peaks, 1] - centre[1], p[peaks, 0] - centre[0])
    expected = torch.remainder(torch.arange(4) * math.pi / 2 + math.pi, 2 * math.pi) - math.pi
    assert torch.allclose(torch.cos(angles - expected.double()), torch.ones(4, dtype=torch.float64))
    # wiping stays in the ink, the brush leaves the stone at the safe height
    assert bool((p[:, 2] > stone.surface_z_mm).any())
    assert float(p[-1, 2]) == pytest.approx(stone.surface_z_mm - cfg.motion.safe_height_mm)


def test_dips_follow_the_schedule():
    cfg, strokes = RobotConfig(), synthetic_strokes()
    once = build_program(strokes, cfg, schedule=Schedule.build(3, ScheduleConfig(dip_every=0)))
    assert [s for _, _, seg, s in once.runs() if seg == DIP] == [0]  # loaded once, then carried
    program = build_program(strokes, cfg, schedule=Schedule.build(3, ScheduleConfig(dip_every=2)))
    assert [s for _, _, seg, s in program.runs() if seg == DIP] == [0, 2]
    with pytest.raises(TorchcalliError, match="covers 2 strokes"):
        build_program(strokes, cfg, schedule=Schedule.build(2))


def test_a_stacked_tensor_is_the_list_of_its_strokes():
    strokes = synthetic_strokes(30)[:2]
    as_list = build_program(strokes, RobotConfig())
    as_tensor = build_program(torch.stack(strokes), RobotConfig())
    assert torch.equal(as_list.position, as_tensor.position)
    assert torch.equal(as_list.t, as_tensor.t)


@pytest.mark.parametrize(
    "bad, message",
    [
        ([], "no stroke"),
        (torch.zeros(5, 3), "list of"),
        ([torch.zeros(5, 2)], r"stroke 0 must be an \(M_s, 3\)"),
        ([torch.zeros(5, 3), torch.zeros(1, 3)], "stroke 1 has 1 sample"),
        ([torch.full((4, 3), float("nan"))], "NaN"),
    ],
)
def test_bad_trajectories_are_user_errors(bad, message):
    with pytest.raises(TorchcalliError, match=message):
        build_program(bad, RobotConfig())


def test_bad_settings_are_user_errors():
    cfg = RobotConfig()
    cfg.motion.transit_speed_mm_s = 0.0
    with pytest.raises(TorchcalliError, match="transit_speed_mm_s"):
        build_program(synthetic_strokes(), cfg)
    with pytest.raises(TorchcalliError, match="write_speed_mm_s"):
        Schedule.build(3, ScheduleConfig(write_speed_mm_s=0.0))


def test_real_character_medians():
    from torchcalli import chars

    medians = chars.load_character("思").medians_mm(Canvas())
    strokes = [torch.cat((m, torch.full((len(m), 1), 3.0, dtype=m.dtype)), dim=1) for m in medians]
    program = build_program(strokes, RobotConfig())
    assert program.n_dips == len(strokes) == 9
    assert len(write_runs(program)) == 9


@pytest.mark.gpu
def test_strokes_on_the_gpu_give_the_same_program():
    strokes = synthetic_strokes()
    cpu = build_program(strokes, RobotConfig())
    gpu = build_program([s.to("cuda", torch.float32) for s in strokes], RobotConfig())
    assert gpu.position.device.type == "cpu"
    assert torch.allclose(gpu.position, cpu.position, atol=1e-4)
    assert torch.allclose(gpu.t, cpu.t, atol=1e-4)


def test_write_robot_outputs_leaves_nothing_on_error(tmp_path):
    cfg = RobotConfig()
    cfg.paper.xyz_mm = [2000.0, 0.0, 0.0]
    with pytest.raises(TorchcalliError, match="out of reach"):
        write_robot_outputs(synthetic_strokes(), cfg, tmp_path / "robot")
    assert not (tmp_path / "robot").exists()


def synthetic_result(trajectory: torch.Tensor, schedule: Schedule | None = None) -> Result:
    """A Result of the optimiser's format around a (S, M, 3) mm trajectory, nothing solved."""
    S, M, _ = trajectory.shape
    schedule = Schedule.build(S) if schedule is None else schedule
    zeros = torch.zeros
    return Result(
        char="测",
        orders=torch.full((S,), 3),
        nodes=zeros(S, 3, 4),
        initial_nodes=zeros(S, 3, 4),
        trajectory=trajectory.float(),
        times=schedule.times(trajectory.float()),
        states=zeros(S, M, 7),
        reference=zeros(S, 8, 8),
        initial=zeros(S, 8, 8),
        optimized=zeros(S, 8, 8),
        cost=zeros(S, 2),
        problem_stroke=torch.arange(S),
        problem_order=torch.full((S,), 3),
        metrics={},
        schedule=schedule,
    )


@pytest.fixture
def run_dir(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    trajectory = torch.stack([s[:30] for s in synthetic_strokes(30)])
    synthetic_result(trajectory).save(run / "result.pt")
    return run


def run_script(*args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, OMP_NUM_THREADS="1")
    return subprocess.run(
        [sys.executable, str(SCRIPT), *args],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=REPO,
        env=env,
    )


def test_script_writes_all_files(run_dir):
    done = run_script(f"run_dir={run_dir}", *FAST)
    assert done.returncode == 0, done.stderr
    out = run_dir / "robot"
    assert sorted(p.name for p in out.iterdir()) == sorted(FILES)
    with open(out / "joint_trajectory.csv", newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0] == ["t", "q1", "q2", "q3", "q4", "q5", "q6", "q7"]
    table = np.array(rows[1:], dtype=np.float64)
    npz = np.load(out / "program.npz")
    assert table.shape == (len(npz["t"]), 8)
    assert np.allclose(table[:, 0], npz["t"]) and np.allclose(table[:, 1:], npz["q"], atol=1e-8)
    assert npz["position_base_mm"].shape == npz["position_paper_mm"].shape == (len(npz["t"]), 3)
    data = json.loads((out / "joint_trajectory.json").read_text())
    assert data["joint_names"][0] == "panda_joint1" and data["summary"]["dips"] == 3
    assert data["summary"]["max_position_error_mm"] < 0.1
    scene = trimesh.load(out / "scene.glb")
    nodes = set(scene.graph.nodes_geometry)
    assert {"paper", "ink_stone", "brush_path", "written_strokes"} <= nodes
    assert any(n.startswith("pose0_panda_link3") for n in nodes)
    assert "测: 3 strokes, 3 dips" in done.stdout


def test_script_follows_the_saved_schedule(run_dir):
    """The run's own schedule (read through load_run): dipped once, one dip."""
    result = Result.load(run_dir / "result.pt")
    once = Schedule.build(3, ScheduleConfig(dip_every=0))
    synthetic_result(result.trajectory, once).save(run_dir / "result.pt")
    done = run_script(f"run_dir={run_dir}", *FAST)
    assert done.returncode == 0, done.stderr
    assert "测: 3 strokes, 1 dips" in done.stdout


def test_script_out_of_reach_exits_2_and_writes_nothing(run_dir):
    done = run_script(f"run_dir={run_dir}", "robot.paper.xyz_mm=[2000,0,0]", *FAST)
    assert done.returncode == 2
    assert done.stderr.startswith("error: waypoint") and "out of reach" in done.stderr
    assert "Traceback" not in done.stderr and len(done.stderr.strip().splitlines()) == 1
    assert not (run_dir / "robot").exists()


@pytest.mark.parametrize(
    "args, message",
    [
        ([], "run_dir is missing"),
        (["run_dir={tmp}/nowhere"], "is not a folder"),
        (["run_dir={tmp}"], "holds no result.pt"),
        (["run_dir={run}", "robot.urdf={tmp}/no/panda.urdf"], "no/panda.urdf"),
    ],
)
def test_script_bad_inputs_exit_2(run_dir, monkeypatch, capsys, args, message):
    tmp = run_dir.parent
    argv = [a.format(tmp=tmp, run=run_dir) for a in args]
    monkeypatch.setattr(sys, "argv", [str(SCRIPT), *argv, *FAST])
    with pytest.raises(SystemExit) as exit_info:
        runpy.run_path(str(SCRIPT), run_name="__main__")
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and message in err and len(err.strip().splitlines()) == 1
    assert not (run_dir / "robot").exists()
