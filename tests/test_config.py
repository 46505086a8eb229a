"""Every config group composes and builds what it describes; the main job end to end."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
import torch
from hydra import compose, initialize_config_dir

from tests.conftest import REPO
from torchcalli.brush import DynamicBrush, SimpleBrush
from torchcalli.brush.config import DynamicBrushConfig
from torchcalli.config import AppConfig, to_app_config
from torchcalli.errors import TorchcalliError
from torchcalli.optimize import optimize_character, setup
from torchcalli.robot.config import RobotConfig


def _compose(*overrides: str):
    with initialize_config_dir(config_dir=str(REPO / "conf"), version_base=None):
        return compose(config_name="config", overrides=list(overrides))


@pytest.mark.parametrize("brush, cls", [("dynamic", DynamicBrush), ("simple", SimpleBrush)])
def test_main_config_composes_and_builds(brush, cls):
    cfg = _compose(f"brush={brush}", "robot=panda")
    app = to_app_config(cfg)
    assert isinstance(app, AppConfig) and isinstance(app.robot, RobotConfig)
    su = setup(cfg)
    assert isinstance(su.brush, cls)
    assert su.canvas.pixels == 128 and su.device == torch.device("cpu")
    assert app.solver.max_iters == AppConfig().solver.max_iters


def test_yaml_defaults_equal_the_python_defaults():
    # the Python API without Hydra and the command line start from the same settings
    assert to_app_config(_compose()) == AppConfig()


def test_typos_and_wrong_types_fail_when_composing():
    with pytest.raises(Exception, match="widht"):
        _compose("brush.widht=[1.0]")
    with pytest.raises(Exception, match="max_iters"):
        _compose("solver.max_iters=lots")
    with pytest.raises(Exception, match="radius_slope"):
        _compose("brush=dynamic", "brush.radius_slope=1.0")


def test_to_app_config_from_dicts():
    app = to_app_config({"char": "永", "brush": {"kind": "simple"}})
    assert app.char == "永" and app.brush.kind == "simple"
    with pytest.raises(TorchcalliError, match="unknown brush"):
        to_app_config({"brush": {"kind": "felt"}})
    with pytest.raises(TorchcalliError, match="bad config"):
        to_app_config({"canvas": {"pixel": 3}})


def test_main_job_writes_every_output(tmp_path):
    run = tmp_path / "run"
    cmd = [
        sys.executable,
        str(REPO / "scripts" / "optimize.py"),
        "char=二",
        "canvas.pixels=64",
        "canvas.eval_pixels=128",
        "optimize.orders=[3,4]",
        "optimize.samples=20",
        "optimize.draw_samples=40",
        "solver.max_iters=3",
        f"hydra.run.dir={run}",
    ]
    done = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert done.returncode == 0, done.stderr
    for name in [
        "reference.png",
        "initial.png",
        "optimized.png",
        "overlay.png",
        "overlay_initial.png",
        "summary.png",
        "result.pt",
        "trajectory.json",
        "metrics.json",
        "strokes/01_reference.png",
        "strokes/02_optimized.png",
    ]:
        assert (run / name).is_file(), name
    assert list((run / "tensorboard").glob("events.out.tfevents.*"))
    m = json.loads((run / "metrics.json").read_text(encoding="utf-8"))
    assert m["char"] == "二" and len(m["strokes"]) == 2
    for key in ("iou", "iou_512"):
        assert set(m[key]) == {"initial", "optimized"}
    assert {"order", "iou"} <= set(m["strokes"][0]) and m["time_s"]["total"] > 0
    assert "problems running" in done.stdout + done.stderr  # progress lines
    assert "IoU" in done.stdout  # summary table
    # trajectory.json is what scripts/simulate.py reads
    out = tmp_path / "sim.png"
    sim = [
        sys.executable,
        str(REPO / "scripts" / "simulate.py"),
        f"trajectory={run / 'trajectory.json'}",
        f"out={out}",
        "canvas.pixels=64",
    ]
    done = subprocess.run(sim, capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert done.returncode == 0, done.stderr
    assert out.is_file()
    traj = json.loads((run / "trajectory.json").read_text(encoding="utf-8"))
    assert len(traj["strokes"]) == 2 and len(traj["strokes"][0]) == 40
    assert len(traj["t_s"][0]) == 40
    assert traj["orders"] == [st["order"] for st in m["strokes"]]


def test_unknown_group_option_is_one_line(tmp_path):
    cmd = [sys.executable, str(REPO / "scripts" / "optimize.py"), "brush=felt"]
    done = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert done.returncode == 2
    assert done.stderr.strip().count("\n") == 0 and "dynamic, simple" in done.stderr


@pytest.mark.parametrize("preset", sorted(p.stem for p in (REPO / "conf" / "twin").glob("*.yaml")))
def test_every_twin_preset_composes_and_builds(preset):
    from hydra import compose as compose_job
    from hydra.core.config_store import ConfigStore

    from torchcalli.twin import EFFECTS, TwinConfig, as_twin_config

    ConfigStore.instance().store(name="twin_only", node={"defaults": [{"twin": preset}]})
    with initialize_config_dir(config_dir=str(REPO / "conf"), version_base=None):
        cfg = compose_job(config_name="twin_only")
    twin = as_twin_config(cfg.twin)
    assert isinstance(twin, TwinConfig) and twin.name == preset
    on = twin.enabled
    if preset == "ideal":
        assert on == []
    elif preset == "realistic":
        assert on == [e for e in EFFECTS if e != "contact"]
    elif preset == "wang2020":  # the realistic world with the contact of real writing
        assert on == list(EFFECTS)
    else:
        assert on == [preset]


def test_a_dict_config_without_a_brush_takes_the_dynamic_one():
    # the brush is a config group on the command line; from Python it defaults
    cfg = to_app_config({"seed": 1})
    assert isinstance(cfg.brush, DynamicBrushConfig) and cfg.seed == 1
    assert type(to_app_config({"brush": {"kind": "simple"}}).brush).__name__ == "SimpleBrushConfig"
    # and the error of a bad character then names the character
    with pytest.raises(TorchcalliError, match=r"character Ω \(U\+03A9\) is not in"):
        optimize_character("Ω", {"seed": 1})
