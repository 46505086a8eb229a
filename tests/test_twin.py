"""The writing twin end to end: the zero gap, each effect's direction, seeds, the script."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import cv2
import numpy as np
import pytest
import torch

from tests.conftest import REPO, twin, unsolved_run
from torchcalli.canvas import Canvas
from torchcalli.chars import load_character
from torchcalli.config import AppConfig, CanvasConfig, OptimizeConfig
from torchcalli.errors import TorchcalliError
from torchcalli.optimize import composite, initial_result, iou, setup
from torchcalli.schedule import ScheduleConfig
from torchcalli.simulate import as_brush, simulate
from torchcalli.twin import TwinConfig, write_twin

SCRIPT = REPO / "scripts" / "write_twin.py"


def app(pixels: int = 256, **schedule) -> AppConfig:
    return AppConfig(
        device="cpu",
        tensorboard=False,
        canvas=CanvasConfig(eval_pixels=pixels),
        optimize=OptimizeConfig(draw_samples=200),
        schedule=ScheduleConfig(**schedule),
    )


def initial(char: str, cfg: AppConfig):
    """The result of the initial trajectory (along the medians): no solve needed."""
    return initial_result(load_character(char), setup(cfg))


def simulated(result, cfg: AppConfig) -> torch.Tensor:
    canvas = Canvas(size_mm=cfg.canvas.size_mm, pixels=cfg.canvas.eval_pixels)
    brush = as_brush(cfg.brush)
    return composite(simulate(result.trajectory, brush, canvas, schedule=result.schedule))


def ink(scan) -> torch.Tensor:
    """Ink of a twin scan: 1 - gray / 255."""
    return 1.0 - scan.observed.double() / 255.0


@pytest.fixture(scope="module")
def yong():
    cfg = app()
    return initial("永", cfg), cfg


@pytest.mark.parametrize("char", ["一", "永", "我"])
def test_zero_gap_every_effect_off(char):
    cfg = app(pixels=512)
    result = initial(char, cfg)
    scan = write_twin(result, TwinConfig(), cfg)
    assert scan.observed.shape == (512, 512) and scan.observed.dtype == torch.uint8
    sim = simulated(result, cfg)
    assert float(iou(ink(scan), sim)) >= 0.98
    assert scan.captures.shape == (len(result.orders), 512, 512)
    assert torch.equal(scan.captures[-1], scan.observed)  # the camera saw the same page


def test_the_page_grows_stroke_by_stroke(yong):
    result, cfg = yong
    scan = write_twin(result, TwinConfig(), cfg)
    inked = [(c < 128).sum().item() for c in scan.captures]
    assert all(b > a for a, b in zip(inked, inked[1:], strict=False))


@pytest.mark.parametrize("height, more", [(1.0, True), (-0.8, False)])
def test_paper_plane_height(yong, height, more):
    """A sheet nearer the brush presses it deeper: wider strokes; a farther one thins them."""
    result, cfg = yong
    ideal = ink(write_twin(result, TwinConfig(), cfg))
    moved = ink(write_twin(result, twin(placement={"height_mm": height}), cfg))
    area, area0 = float((moved > 0.5).sum()), float((ideal > 0.5).sum())
    assert (area > 1.1 * area0) if more else (area < 0.9 * area0)


def test_far_paper_breaks_strokes(yong):
    result, cfg = yong
    ideal = ink(write_twin(result, TwinConfig(), cfg)) > 0.5
    far = ink(write_twin(result, twin(placement={"height_mm": -1.6}), cfg)) > 0.5
    n0 = cv2.connectedComponents(ideal.numpy().astype(np.uint8))[0]
    n1 = cv2.connectedComponents(far.numpy().astype(np.uint8))[0]
    assert n1 > n0  # lifted between samples: the strokes fall apart


def test_ink_runs_low_without_dipping_and_the_dip_restores_it():
    low = {"capacity_mm2": 250.0}  # about the area of the first two strokes
    carried = app(dip_every=0)
    dipped = app(dip_every=1)
    result = initial("三", carried)
    dry = write_twin(result, twin(ink=low), carried).captures
    wet = write_twin(initial("三", dipped), twin(ink=low), dipped).captures

    def stroke_ink(captures, s):  # ink each stroke added to the page
        before = captures[s - 1] if s else torch.full_like(captures[0], 255)
        return int(((captures[s] < 128) & (before >= 128)).sum())

    assert stroke_ink(dry, 2) < 0.7 * stroke_ink(wet, 2)  # the third stroke, never re-dipped
    assert stroke_ink(dry, 0) == pytest.approx(stroke_ink(wet, 0), rel=0.02)


def test_ink_thins_the_later_part_of_a_long_stroke():
    cfg = app()
    result = initial("一", cfg)
    full = ink(write_twin(result, TwinConfig(), cfg)) > 0.5
    low = ink(write_twin(result, twin(ink={"capacity_mm2": 150.0}), cfg)) > 0.5  # ~2/3 of it
    cols = full.any(0).nonzero().flatten()
    first, last = int(cols.min()), int(cols.max())
    third = (last - first) // 3
    start = slice(first, first + third)
    end = slice(last - third, last)
    assert float(low[:, start].sum()) == pytest.approx(float(full[:, start].sum()), rel=0.1)
    assert float(low[:, end].sum()) < 0.6 * float(full[:, end].sum())


def test_paper_bleed_widens_and_more_when_the_brush_dwells():
    fast_cfg, slow_cfg = app(write_speed_mm_s=40.0), app(write_speed_mm_s=5.0)
    areas = {}
    for name, cfg in (("fast", fast_cfg), ("slow", slow_cfg)):
        result = initial("一", cfg)
        ideal = ink(write_twin(result, TwinConfig(), cfg))
        bled = ink(write_twin(result, twin(paper={"grain_strength": 0.0}), cfg))
        areas[name] = float((bled > 0.25).sum()) / float((ideal > 0.25).sum())
    assert areas["fast"] > 1.0
    assert areas["slow"] > areas["fast"]


def test_misregistration_shifts_the_page_by_the_set_amount(yong):
    result, cfg = yong
    ideal = ink(write_twin(result, TwinConfig(), cfg)).numpy()
    scan_cfg = {"shift_mm": [2.0, -1.5], "rotation_deg": 0.0, "scale": 1.0, "noise": 0.0}
    shifted = 1.0 - write_twin(result, twin(scan=scan_cfg), cfg).observed.double().numpy() / 255
    (dx, dy), _ = cv2.phaseCorrelate(ideal, shifted)
    mm = cfg.canvas.size_mm / cfg.canvas.eval_pixels
    assert dx * mm == pytest.approx(2.0, abs=0.1) and dy * mm == pytest.approx(-1.5, abs=0.1)


def test_same_seed_same_scan_another_seed_another_noise(yong):
    result, cfg = yong
    world = twin(scan={}, paper={}, ink={})
    a = write_twin(result, world, cfg, seed=3)
    b = write_twin(result, world, cfg, seed=3)
    c = write_twin(result, world, cfg, seed=4)
    assert torch.equal(a.observed, b.observed) and torch.equal(a.captures, b.captures)
    assert not torch.equal(a.observed, c.observed)
    assert a.truth["seed"] == 3 and a.truth["enabled"] == ["ink", "paper", "scan"]


def test_bad_seed_and_settings():
    cfg = app()
    result = initial("一", cfg)
    with pytest.raises(TorchcalliError, match="seed"):
        write_twin(result, TwinConfig(), cfg, seed=-1)
    with pytest.raises(TorchcalliError, match="twin.ink.capacity_mm2"):
        write_twin(result, twin(ink={"capacity_mm2": -5.0}), cfg)


# --------------------------------------------------------------------------- the script


def run_script(*args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, OMP_NUM_THREADS="1")
    return subprocess.run(
        [sys.executable, str(SCRIPT), *args], capture_output=True, text=True, env=env, cwd=REPO
    )


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """A run directory of scripts/optimize.py for 二, no solve, small images."""
    out = tmp_path_factory.mktemp("run")
    unsolved_run(out, "二", 128)
    return out


def test_script_writes_scan_captures_and_truth(run_dir):
    done = run_script(f"run_dir={run_dir}", "twin=scan", "seed=7")
    assert done.returncode == 0, done.stderr
    out = run_dir / "twin" / "scan"
    observed = cv2.imread(str(out / "observed.png"), cv2.IMREAD_UNCHANGED)
    assert observed.shape == (128, 128) and observed.dtype == np.uint8
    assert sorted(p.name for p in (out / "captures").iterdir()) == ["01.png", "02.png"]
    truth = json.loads((out / "truth.json").read_text())
    assert truth["seed"] == 7 and truth["preset"] == "scan" and truth["enabled"] == ["scan"]
    assert truth["effects"]["scan"]["enabled"] is True
    # same seed, same scan, bit for bit
    again = run_script(f"run_dir={run_dir}", "twin=scan", "seed=7")
    assert again.returncode == 0, again.stderr
    assert np.array_equal(observed, cv2.imread(str(out / "observed.png"), cv2.IMREAD_UNCHANGED))


@pytest.mark.parametrize(
    "args, message",
    [
        (["twin=felt"], "no twin option 'felt'"),
        (["twin=ink", "twin.ink.capacity=3"], "unknown setting twin.ink.capacity"),
        (["twin=ideal", "twin.placement.tilt_deg=[50,0]"], "tilt_deg"),
        (["twin=arm", "twin.arm.step_hz=-1"], "step_hz"),
    ],
)
def test_script_user_errors(run_dir, args, message):
    done = run_script(f"run_dir={run_dir}", *args)
    assert done.returncode == 2, done.stderr
    assert message in done.stderr and len(done.stderr.strip().splitlines()) == 1
    assert not (run_dir / "twin" / args[0].split("=")[1]).exists()


def test_script_without_a_result(tmp_path):
    done = run_script(f"run_dir={tmp_path}")
    assert done.returncode == 2 and "holds no result.pt" in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1 and not (tmp_path / "twin").exists()


@pytest.mark.slow  # 30 s: the whole program of 二 simulated at 1 kHz
def test_the_simulated_arm_can_run_the_robots_stream():
    """twin.arm.stream: the arm runs the 1 kHz stream and the brush writes at its times."""
    cfg = app()
    result = initial("二", cfg)
    ideal = ink(write_twin(result, TwinConfig(), cfg))
    scan = write_twin(result, twin(arm={"stream": True}), cfg)
    truth = scan.truth["arm"]
    assert truth["stream"] and 0 < truth["writing_max_tracking_error_mm"] < 1.0
    assert float(iou(ink(scan), ideal)) > 0.9


def test_the_simulated_arm_moves_the_ink_more_at_higher_writing_speed():
    """The arm executes the program: its lag shifts the marks, more when writing faster."""
    lag = {"velocity_feedforward": 0.0, "max_tracking_error_mm": 40.0}
    ious = []
    for speed in (10.0, 40.0):
        cfg = app(write_speed_mm_s=speed)
        result = initial("二", cfg)
        ideal = ink(write_twin(result, TwinConfig(), cfg))
        scan = write_twin(result, twin(arm=lag), cfg)
        assert scan.truth["arm"]["real_time_factor"] > 0
        ious.append(float(iou(ink(scan), ideal)))
    assert ious[1] < ious[0] < 1.0
