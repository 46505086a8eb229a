"""A run directory of ``scripts/optimize.py`` is complete or marked ``INCOMPLETE``."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest
import torch

from tests.conftest import REPO
from torchcalli import pipeline
from torchcalli.brush import DynamicBrushConfig
from torchcalli.config import to_app_config
from torchcalli.errors import Interrupted, TorchcalliError
from torchcalli.io import INCOMPLETE
from torchcalli.optimize import Result
from torchcalli.schedule import Schedule

FAST = {"optimize": {"enabled": False}, "tensorboard": False, "canvas": {"eval_pixels": 128}}


def test_a_finished_run_has_no_marker(tmp_path):
    pipeline.run(to_app_config({"char": "一", **FAST}), tmp_path)
    assert not (tmp_path / INCOMPLETE).exists()
    assert (tmp_path / "metrics.json").is_file()
    pipeline.load_run(tmp_path)  # readable


#: A calibrated dynamic brush: every field off its default.
CALIBRATED = {
    "kind": "dynamic",
    "width": [1.31, -0.25],
    "drag": [0.58, 1.2],
    "offset": [-0.03, 0.7, -0.2],
    "offset_scale": 0.4,
    "offset_z_max": 25.0,
    "inertia_width": 0.05,
    "inertia_drag": 0.03,
    "root_ratio": 0.333,
    "direction_eps": 2e-3,
    "initial_direction_mm": 1.5,
}


def test_a_calibrated_brush_and_the_schedule_survive_without_hydra(tmp_path):
    """Result.save/load and load_run of a run without .hydra/ keep the run's own brush
    config (not its kind's defaults) and its schedule."""
    schedule = {"dip_every": 0, "write_speed_mm_s": 30.0}
    app = to_app_config({"char": "二", **FAST, "brush": CALIBRATED, "schedule": schedule})
    pipeline.run(app, tmp_path)
    assert not (tmp_path / ".hydra").exists()
    result, loaded = pipeline.load_run(tmp_path)
    assert result.brush == DynamicBrushConfig(**CALIBRATED) and loaded.brush == result.brush
    assert result.schedule == Schedule((True, False), 30.0, write_acceleration_mm_s2=100.0)
    again = Result.load(tmp_path / "result.pt")
    assert again.brush == result.brush and again.schedule == result.schedule


def test_a_result_of_an_older_version_still_loads(tmp_path):
    """A result.pt without brush and schedule: its kind's defaults, metrics' schedule."""
    pipeline.run(to_app_config({"char": "二", **FAST, "brush": CALIBRATED}), tmp_path)
    data = torch.load(tmp_path / "result.pt", weights_only=True)
    assert data["brush"] == CALIBRATED and data["schedule"]["dipped"] == [True, True]
    del data["brush"], data["schedule"]
    torch.save(data, tmp_path / "result.pt")
    result, app = pipeline.load_run(tmp_path)
    assert result.brush == DynamicBrushConfig() and app.brush == DynamicBrushConfig()
    assert result.schedule == Schedule.from_dict(result.metrics["schedule"])
    del data["metrics"]["schedule"], data["breaks"]
    data["metrics"]["brush"] = "simple"
    torch.save(data, tmp_path / "result.pt")
    result = Result.load(tmp_path / "result.pt")
    assert result.brush.kind == "simple"
    assert result.schedule.all_dipped and len(result.schedule) == 2


def test_interrupted_while_writing_marks_the_run(tmp_path, monkeypatch):
    """Ctrl-C after some images are written: the run says so, and readers refuse it."""
    written = []

    def write_png(path, image):
        if len(written) == 3:
            raise KeyboardInterrupt
        written.append(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(b"")

    monkeypatch.setattr(pipeline, "write_png", write_png)
    with pytest.raises(Interrupted, match="interrupted during writing the outputs"):
        pipeline.run(to_app_config({"char": "一", **FAST}), tmp_path)
    reason = (tmp_path / INCOMPLETE).read_text(encoding="utf-8")
    assert reason.strip() == "interrupted by Ctrl-C during writing the outputs"
    assert not (tmp_path / "metrics.json").exists()


def test_a_late_failure_keeps_the_solve_and_marks_the_run(tmp_path, monkeypatch):
    """The robot program fails after the solve: the optimisation's outputs and metrics are
    written, the run is marked with the reason, and robot.py, Result.load and load_run
    refuse it with one line."""
    import torchcalli.robot

    def fail(*args, **kwargs):
        raise TorchcalliError("waypoint 7 is out of reach")

    monkeypatch.setattr(torchcalli.robot, "write_robot_outputs", fail)
    cfg = to_app_config({"char": "一", **FAST, "robot": {"enabled": True}})
    with pytest.raises(TorchcalliError, match="out of reach"):
        pipeline.run(cfg, tmp_path)
    marker = (tmp_path / INCOMPLETE).read_text(encoding="utf-8").strip()
    assert marker == "the robot program failed: waypoint 7 is out of reach"
    assert (tmp_path / "result.pt").is_file()
    metrics = (tmp_path / "metrics.json").read_text(encoding="utf-8")
    assert '"error": "waypoint 7 is out of reach"' in metrics
    for read in (pipeline.load_run, lambda d: Result.load(d / "result.pt")):
        with pytest.raises(TorchcalliError, match="is an incomplete run .*out of reach"):
            read(tmp_path)
    done = subprocess.run(
        [sys.executable, str(REPO / "scripts" / "robot.py"), f"run_dir={tmp_path}"],
        capture_output=True,
        text=True,
    )
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2 and len(lines) == 1 and "incomplete run" in lines[0]
    assert not (tmp_path / "robot").exists()


def test_an_unreachable_workcell_is_refused_before_the_solve(tmp_path):
    """The robot program of the initial trajectory is planned before any work."""
    cfg = to_app_config(
        {"char": "一", "robot": {"enabled": True, "paper": {"xyz_mm": [2000.0, 0.0, 0.0]}}}
    )
    with pytest.raises(TorchcalliError, match="out of reach"):
        pipeline.run(cfg, tmp_path / "run")
    assert not (tmp_path / "run").exists()


def test_ctrl_c_during_the_solve(tmp_path):
    """One line, exit 130, the run marked, no result; scripts/simulate.py refuses it."""
    run = tmp_path / "run"
    cmd = [sys.executable, str(REPO / "scripts" / "optimize.py"), "char=思", "tensorboard=false"]
    job = subprocess.Popen(
        [*cmd, f"hydra.run.dir={run}"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=dict(os.environ, OMP_NUM_THREADS="1"),
        # a shell without job control starts background jobs with SIGINT ignored
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    deadline = time.monotonic() + 120
    while not (run / INCOMPLETE).exists() and job.poll() is None:
        assert time.monotonic() < deadline, "the solve did not start"
        time.sleep(0.05)
    time.sleep(0.5)  # inside the solve
    job.send_signal(signal.SIGINT)
    _, err = job.communicate(timeout=120)
    lines = err.strip().splitlines()
    assert job.returncode == 130, err
    assert lines == [f"error: interrupted during the solve: {run} is marked INCOMPLETE"]
    assert (run / INCOMPLETE).read_text().strip() == "interrupted by Ctrl-C during the solve"
    assert not (run / "result.pt").exists()
    with pytest.raises(TorchcalliError, match="incomplete run .interrupted by Ctrl-C"):
        pipeline.load_run(run)  # what diagnose.py and write_twin.py read
    (run / "trajectory.json").write_text('{"strokes": [[[1, 1, 1], [2, 2, 2]]]}')
    done = subprocess.run(
        [
            sys.executable,
            str(REPO / "scripts" / "simulate.py"),
            f"trajectory={run / 'trajectory.json'}",
            f"out={tmp_path / 'x.png'}",
        ],
        capture_output=True,
        text=True,
    )
    assert done.returncode == 2 and "incomplete run" in done.stderr
    assert not (tmp_path / "x.png").exists()


def test_a_run_of_an_older_version_loads_in_todays_settings(tmp_path):
    """A run saved before robot.descent/lift and the schedule's acceleration: its
    approach speed becomes theirs and its schedule's constant speed is kept."""
    from omegaconf import OmegaConf

    pipeline.run(to_app_config({"char": "一", **FAST}), tmp_path)
    old = OmegaConf.to_container(OmegaConf.structured(to_app_config({"char": "一", **FAST})))
    for key in ("descent", "lift"):
        del old["robot"][key]
    del old["robot"]["dip"]["plunge_speed_mm_s"]
    del old["schedule"]["write_acceleration_mm_s2"]
    old["robot"]["motion"]["approach_speed_mm_s"] = 7.5
    (tmp_path / ".hydra").mkdir()
    (tmp_path / ".hydra" / "config.yaml").write_text(OmegaConf.to_yaml(old))
    _, app = pipeline.load_run(tmp_path)
    assert app.robot.descent.speed_mm_s == app.robot.lift.speed_mm_s == 7.5
    assert app.robot.dip.plunge_speed_mm_s == 7.5
    assert app.schedule.write_acceleration_mm_s2 is None
