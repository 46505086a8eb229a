"""The diagnosis on twin scans whose effect it is not told: verdicts, fitted values, re-planning."""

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
from torchcalli.chars import load_character
from torchcalli.config import AppConfig, CanvasConfig, OptimizeConfig
from torchcalli.errors import TorchcalliError
from torchcalli.lm import LMConfig
from torchcalli.optimize import initial_result, optimize_loaded, setup
from torchcalli.sim2real.catalog import CATALOG, save_effects
from torchcalli.sim2real.diagnose import DiagnoseConfig
from torchcalli.sim2real.model import Layout, Scene, render
from torchcalli.sim2real.run import diagnose, observed_ink
from torchcalli.sim2real.validate import _reference_iou
from torchcalli.simulate import as_brush
from torchcalli.twin import TwinConfig, write_twin

CHAR = "大"  # three strokes (in TUNED: the validation never draws it)


def app(effects: str | None = None) -> AppConfig:
    cfg = AppConfig(
        device="cpu",
        tensorboard=False,
        canvas=CanvasConfig(eval_pixels=256),
        optimize=OptimizeConfig(orders=[4], draw_samples=200),
        solver=LMConfig(max_iters=15, cost_tol=1e-4, step_tol=1e-4),
    )
    cfg.sim2real.effects = effects
    return cfg


@pytest.fixture(scope="module")
def run():
    cfg = app()
    return optimize_loaded([load_character(CHAR)], setup(cfg))[0], cfg


def diagnosed(run, world: TwinConfig, seed: int = 0):
    result, cfg = run
    scan = write_twin(result, world, cfg, seed=seed)
    return diagnose(result, cfg, observed_ink(scan.observed), DiagnoseConfig())


def test_ideal_is_none(run):
    d = diagnosed(run, twin(scan={"shift_mm": [0.0, 0.0], "rotation_deg": 0.0, "scale": 1.0}))
    assert d.report["verdict"] == {"primary": "none", "effects": []}
    assert d.report["gap"]["iou"] >= 0.97


@pytest.mark.xfail(
    strict=True,
    reason="known limitation: a lower sheet narrows every mark by Width's slope times the "
    "height, which width_scale also explains; on this three-stroke character height_offset "
    "shrinks the held-out gap by 56 % and width_scale by 54 %, and the penalty for the "
    "height's three parameters picks width_scale (on 思 height_offset is found, -0.77 mm "
    "for -0.8 mm)",
)
def test_calibration_is_height_offset_near_the_true_height(run):
    d = diagnosed(run, twin(calibration={"height_mm": -1.0}))
    assert d.report["verdict"]["primary"] == "height_offset"
    height = d.report["chosen"]["params"]["height_offset"]["height_mm"]
    assert height == pytest.approx(-1.0, abs=0.35)
    assert d.report["chosen"]["heldout_shrink"] >= 0.5


@pytest.mark.xfail(
    strict=True,
    reason="known limitation: the catalog's lag (the path trailing by T v) explains a "
    "quarter to a half of the twin arm's gap on 思 and 爱, but on most characters the "
    "arm's overshoot and configuration-dependent lag are better fitted by paper_bleed or "
    "left unexplained (here on 大: unexplained; 1 of 5 arm trials in the validation)",
)
def test_lagging_arm_is_tracking_lag(run):
    # the validation's softer servo: gains halved, little velocity feed-forward, so
    # each joint trails its plan by about (1 - 0.24) (Kd / Kp) v (0.09 s on joints 1-4)
    world = twin(arm={"velocity_feedforward": 0.24, "max_tracking_error_mm": 40.0})
    world.arm.position_gain = [0.5 * g for g in world.arm.position_gain]
    world.arm.velocity_gain = [0.5**0.5 * g for g in world.arm.velocity_gain]
    d = diagnosed(run, world)
    assert d.report["verdict"]["primary"] == "tracking_lag"
    lag = d.report["chosen"]["params"]["tracking_lag"]
    # the executed path trails the command (a lag, not a lead), by a few hundredths of
    # a second: the same order as the joints' own lag
    assert 0.01 < (lag["lag_xx_s"] + lag["lag_yy_s"]) / 2 < 0.2
    assert d.report["chosen"]["heldout_shrink"] >= 0.2


def test_ink_running_dry_is_ink_depletion(run):
    d = diagnosed(run, twin(ink={"capacity_mm2": 250.0}))  # runs dry in each long stroke
    assert d.report["verdict"]["primary"] == "ink_depletion"
    fitted = d.report["chosen"]["params"]["ink_depletion"]
    assert fitted["rate_per_100mm2"] > 0.2
    # it runs dry after a share of the 250 mm^2 load: the twin's wetness falls below
    # half its load
    assert 25.0 < fitted["onset_mm2"] < 250.0


def test_bleeding_paper_is_paper_bleed(run):
    world = twin(paper={"wicking_mm_per_sqrt_s": 3.0, "carried": 0.8, "max_spread_mm": 2.5})
    d = diagnosed(run, world)
    assert d.report["verdict"]["primary"] == "paper_bleed"
    assert d.report["chosen"]["params"]["paper_bleed"]["sigma_mm"] > 0.2


def test_a_faint_bleed_is_not_taken_for_the_scans_noise(run):
    """A bleed the scan shows at IoU 0.98 (noise alone: 0.99 and above) is found."""
    d = diagnosed(run, twin(paper={"wicking_mm_per_sqrt_s": 1.6, "carried": 0.66}))
    assert 0.97 < d.report["gap"]["iou"] < 0.985
    assert d.report["verdict"]["primary"] == "paper_bleed"


def test_misregistered_scan_is_registration_with_the_set_transform(run):
    world = twin(scan={"shift_mm": [1.5, -1.0], "rotation_deg": 1.5, "scale": 1.01})
    d = diagnosed(run, world)
    assert "registration" in d.report["verdict"]["effects"]
    reg = d.report["registration"]
    assert reg["shift_mm"] == pytest.approx([1.5, -1.0], abs=0.15)
    assert reg["rotation_deg"] == pytest.approx(1.5, abs=0.15)
    assert reg["scale"] == pytest.approx(1.01, abs=0.004)


def test_a_small_shift_of_the_writing_stays_in_the_gap(run):
    """A shift within what differently written ink gives (a lagging arm's few tenths of
    a mm) is not the page's: the scan is taken as it lies, not registered away."""
    result, cfg = run
    scan = write_twin(result, TwinConfig(name="ideal"), cfg)
    ink = observed_ink(scan.observed)
    px = 0.3 / cfg.canvas.eval_canvas().mm_per_px  # 0.3 mm along x
    shifted = cv2.warpAffine(ink, np.float32([[1, 0, px], [0, 1, 0]]), ink.shape[::-1])
    d = diagnose(result, cfg, shifted, DiagnoseConfig())
    reg = d.report["registration"]
    assert not reg["significant"]
    assert abs(reg["shift_mm"][0]) == pytest.approx(0.3, abs=0.1)  # found, and reported
    assert d.report["gap"]["iou"] < reg["iou_after"] - 0.02  # but left in the gap
    # what is left is the catalog's to explain: a shift, which its registration fits
    assert d.report["verdict"]["primary"] == "registration"
    fitted = d.report["chosen"]["params"]["registration"]
    assert abs(fitted["shift_x_mm"]) == pytest.approx(0.3, abs=0.1), fitted
    assert abs(fitted["shift_y_mm"]) < 0.1, fitted


@pytest.mark.parametrize("name, values", [("width_scale", [0.8]), ("brush_response", [4.0])])
def test_effects_without_a_twin_counterpart_are_found_in_their_own_model(run, name, values):
    """Catalog effects the twin has no module for: an observation the model writes with
    the effect at a known value is diagnosed as that effect, near that value."""
    result, cfg = run
    layout = Layout.of()
    theta = layout.column("identity").clone()
    theta[layout.slices[layout.index(name)]] = torch.tensor(values, dtype=torch.float64)
    scene = Scene(
        result.trajectory.double(),
        result.schedule,
        as_brush(cfg.brush),
        cfg.canvas.eval_canvas(),
        cfg.splat,
    )
    with torch.no_grad():
        observed = render(scene, layout, theta[None], layout.mask([name])[None])[0].numpy()
    d = diagnose(result, cfg, observed, DiagnoseConfig())
    assert d.report["verdict"]["primary"] == name
    fitted = list(d.report["chosen"]["params"][name].values())
    assert fitted == pytest.approx(values, rel=0.25)


def test_bristles_are_not_confidently_attributed(run):
    d = diagnosed(run, twin(bristles={}))
    chosen = d.report["chosen"]
    confident = chosen is not None and chosen["heldout_shrink"] >= 0.5
    assert d.report["verdict"]["primary"] == "unexplained" or not confident


def test_replanning_with_the_fitted_effect_writes_closer_to_the_reference(run, tmp_path):
    result, cfg = run
    world = twin(calibration={"height_mm": -1.0})
    d = diagnosed(run, world)
    effects = tmp_path / "effects.yaml"
    effects.write_text(save_effects(d.effects), encoding="utf-8")
    adapted_cfg = app(str(effects))
    adapted = optimize_loaded([load_character(CHAR)], setup(adapted_cfg))[0]
    character = load_character(CHAR)
    before = _reference_iou(write_twin(result, world, cfg), character, cfg)
    after = _reference_iou(write_twin(adapted, world, cfg), character, cfg)
    assert after > before + 0.02


def test_unknown_effect_in_an_effects_file_is_a_user_error(tmp_path):
    path = tmp_path / "effects.yaml"
    path.write_text("effects:\n  - name: gremlins\n    params: {}\n", encoding="utf-8")
    cfg = app(str(path))
    with pytest.raises(TorchcalliError, match="unknown effect 'gremlins'"):
        setup(cfg)


# --------------------------------------------------------------------------- the script


def script(*args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, OMP_NUM_THREADS="1")
    return subprocess.run(
        [sys.executable, str(REPO / "scripts" / "diagnose.py"), *args],
        capture_output=True,
        text=True,
        env=env,
        cwd=REPO,
    )


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory, run):
    """A run directory with its twin scan (the page misregistered)."""
    out = tmp_path_factory.mktemp("run")
    unsolved_run(out, CHAR, 256)
    from torchcalli.pipeline import load_run

    result, cfg = load_run(out)
    world = twin(scan={"shift_mm": [1.5, -1.0], "rotation_deg": 1.5, "scale": 1.01})
    scan = write_twin(result, world, cfg)
    cv2.imwrite(str(out / "scan.png"), scan.observed.numpy())
    return out


def test_script_writes_the_diagnosis(run_dir):
    done = script(f"run_dir={run_dir}", f"observed={run_dir / 'scan.png'}")
    assert done.returncode == 0, done.stderr
    out = run_dir / "diagnosis"
    report = json.loads((out / "diagnosis.json").read_text())
    assert set(report) >= {"verdict", "gap", "effects", "where", "registration"}
    assert "registration" in report["verdict"]["effects"]
    assert {e["name"] for e in report["effects"]} == set(CATALOG)
    for e in report["effects"]:
        assert set(e) >= {"name", "params", "gap_before", "gap_after", "heldout_shrink"}
    assert {"iou", "pixel_error", "contour_mm"} <= set(report["gap"])
    assert len(report["where"]) == 3 and "parts" in report["where"][0]
    for name in ("report.md", "overlay.png", "strokes.png", "effects.yaml"):
        assert (out / name).is_file()
    assert any((out / "tensorboard").iterdir())
    assert (out / "effects.yaml").read_text().startswith("effects:")


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda d: d / "missing.png", "cannot read scan"),
        (lambda d: _image(d, np.full((64, 64), 255, np.uint8)), "blank"),
        (lambda d: _image(d, np.zeros((64, 64), np.uint8)), "ink all over"),
        (lambda d: _other_character(d), "registration failed"),
    ],
)
def test_script_user_errors(run_dir, tmp_path, make, message):
    scan = make(tmp_path)
    done = script(f"run_dir={run_dir}", f"observed={scan}", f"out_dir={tmp_path / 'diag'}")
    assert done.returncode == 2, done.stderr
    assert message in done.stderr and len(done.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "diag").exists()


def test_script_without_a_result(tmp_path):
    scan = _image(tmp_path, np.full((64, 64), 255, np.uint8))
    scan_ok = _other_character(tmp_path)
    done = script(f"run_dir={tmp_path}", f"observed={scan_ok}")
    assert done.returncode == 2 and "holds no result.pt" in done.stderr
    assert scan.is_file() and not (tmp_path / "diagnosis").exists()


def _image(folder, gray: np.ndarray):
    path = folder / "scan.png"
    cv2.imwrite(str(path), gray)
    return path


def _other_character(folder):
    """A scan of another character (口) at the same framing."""
    cfg = app()
    other = initial_result(load_character("口"), setup(cfg))
    scan = write_twin(other, TwinConfig(), cfg)
    path = folder / "other.png"
    cv2.imwrite(str(path), scan.observed.numpy())
    return path
