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
from torchcalli.canvas import Canvas
from torchcalli.chars import load_character
from torchcalli.config import AppConfig, CanvasConfig, OptimizeConfig
from torchcalli.effects import CATALOG, get, save_effects
from torchcalli.errors import TorchcalliError
from torchcalli.lm import LMConfig
from torchcalli.optimize import initial_result, optimize_loaded, setup
from torchcalli.sim2real.diagnose import diagnose, given_gap, observed_ink
from torchcalli.sim2real.fit import DiagnoseConfig
from torchcalli.sim2real.model import Layout, Scene, render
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
    "height, which width_scale also explains; on this three-stroke character the two tie "
    "(height_offset won with 80 samples and no tether, width_scale with the tether), and "
    "the penalty for the height's three parameters picks width_scale (on 思 "
    "height_offset is found, -0.77 mm for -0.8 mm)",
)
def test_placement_is_height_offset_near_the_true_height(run):
    d = diagnosed(run, twin(placement={"height_mm": -1.0}))
    assert d.report["verdict"]["primary"] == "height_offset"
    height = d.report["chosen"]["params"]["height_offset"]["height_mm"]
    assert height == pytest.approx(-1.0, abs=0.35)
    assert d.report["chosen"]["heldout_shrink"] >= 0.5


def test_lagging_arm_is_tracking_lag(run):
    # the validation's softer servo: gains halved (Kd by sqrt(1/2), the same damping
    # ratio), little velocity feed-forward: time_scale sqrt(2), damping_scale 1
    world = twin(arm={"velocity_feedforward": 0.24, "max_tracking_error_mm": 40.0})
    world.arm.position_gain = [0.5 * g for g in world.arm.position_gain]
    world.arm.velocity_gain = [0.5**0.5 * g for g in world.arm.velocity_gain]
    d = diagnosed(run, world)
    assert d.report["verdict"]["primary"] == "tracking_lag"
    servo = d.report["chosen"]["params"]["tracking_lag"]
    # measured on 大: 1.33 and 0.38; a stiffer servo with more feed-forward trades
    # against a softer one with less
    assert servo["time_scale"] == pytest.approx(2**0.5, rel=0.15)
    assert servo["feedforward"] == pytest.approx(0.24, abs=0.2)
    assert d.report["chosen"]["heldout_shrink"] >= 0.5


def test_a_close_call_is_decided_on_a_finer_raster(run):
    # a sheet 1 mm low narrows the marks; at 128 px width_scale and height_offset
    # explain it alike (scores within close_call), so the two are refitted at 256 px
    cfg = DiagnoseConfig()
    result, app_cfg = run
    scan = write_twin(result, twin(placement={"height_mm": -1.0}), app_cfg, seed=0)
    observed = observed_ink(scan.observed)
    d = diagnose(result, app_cfg, observed, cfg)

    def score(name: str, shrink: float) -> float:  # the held-out gap is the same for both
        return (1.0 - shrink) * (1.0 + cfg.param_penalty * len(CATALOG[name].params))

    coarse = sorted(d.report["effects"], key=lambda e: score(e["name"], e["heldout_shrink"]))
    close = d.report["close_call"]
    assert close is not None
    assert [c["effects"] for c in close] == [[coarse[0]["name"]], [coarse[1]["name"]]]
    assert {coarse[0]["name"], coarse[1]["name"]} == {"width_scale", "height_offset"}
    finer = min(close, key=lambda c: score(c["effects"][0], c["heldout_shrink"]))
    assert d.report["verdict"]["primary"] == finer["effects"][0]
    # a finer fit differs from the coarse one: it was fitted anew
    assert all(
        c["heldout_shrink"]
        != next(e for e in coarse if e["name"] == c["effects"][0])["heldout_shrink"]
        for c in close
    )
    # close_call = 1: the coarse fit decides alone
    alone = diagnose(result, app_cfg, observed, DiagnoseConfig(close_call=1.0))
    assert alone.report["close_call"] is None
    assert alone.report["verdict"]["primary"] == coarse[0]["name"]


def test_an_added_effect_must_beat_the_chosen_ones_fitted_further(monkeypatch):
    """Each greedy round also fits the chosen effects alone on from their fit: when
    that refit closes most of what the first round left, an effect that only beats
    the shorter fit is not added (笔's arm, validation seed 10: a thinning bleed
    took the credit for tracking_lag's longer fit)."""
    from torchcalli.sim2real import fit as fit_module

    heldout_after = {  # held-out gap after each hypothesis (before: 100)
        ("tracking_lag",): [30.0, 12.0],  # the first fit, then the one that goes on
        ("paper_bleed",): [40.0],
        ("tracking_lag", "paper_bleed"): [10.0],
    }
    calls = []

    def fake_fit(scene, observed, hypotheses, folds, cfg, warm=None):
        calls.append(list(hypotheses))
        fits = []
        for h in hypotheses:
            after = heldout_after[h].pop(0)
            k = sum(len(CATALOG[n].params) for n in h)
            fits.append(fit_module.Fit(h, {}, 100.0, after, 0.9, k, {n: None for n in h}))
        return fits

    monkeypatch.setattr(fit_module, "fit_hypotheses", fake_fit)
    regions = torch.zeros(4, 8, 8, dtype=torch.bool)
    for s in range(4):
        regions[s, 2 * s : 2 * s + 2] = True
    cfg = DiagnoseConfig(candidates=["tracking_lag", "paper_bleed"])
    out = fit_module.select_effects(None, torch.zeros(8, 8), regions, 0.8, cfg)
    assert calls[1] == [("tracking_lag",), ("tracking_lag", "paper_bleed")]
    # against the first fit (30) the bleed would gain 67 %; against the refit (12), 17 %
    assert out["verdict"] == {"primary": "tracking_lag", "effects": ["tracking_lag"]}
    assert out["chosen"].heldout_after == 12.0
    assert len(out["rounds"]) == 2 and len(out["rounds"][1]) == 2


@pytest.mark.parametrize("min_gain, verdict", [(0.25, []), (0.1, ["mark_shift", "lift"])])
def test_small_effects_add_up_to_a_verdict(monkeypatch, min_gain, verdict):
    """Two effects each under min_shrink (15 %, 12 % held out) that together shrink the
    held-out gap by 25 %: a verdict when min_gain lets the second in, else unexplained."""
    from torchcalli.sim2real import fit as fit_module

    heldout_after = {("mark_shift",): 85.0, ("lift",): 88.0, ("mark_shift", "lift"): 75.0}

    def fake_fit(scene, observed, hypotheses, folds, cfg, warm=None):
        return [
            fit_module.Fit(h, {}, 100.0, heldout_after[h], 0.9, len(h), {n: None for n in h})
            for h in hypotheses
        ]

    monkeypatch.setattr(fit_module, "fit_hypotheses", fake_fit)
    regions = torch.zeros(4, 8, 8, dtype=torch.bool)
    for s in range(4):
        regions[s, 2 * s : 2 * s + 2] = True
    cfg = DiagnoseConfig(candidates=["mark_shift", "lift"], min_gain=min_gain)
    out = fit_module.select_effects(None, torch.zeros(8, 8), regions, 0.8, cfg)
    assert out["verdict"]["effects"] == verdict
    assert out["verdict"]["primary"] == (verdict[0] if verdict else "unexplained")
    assert (out["chosen"] is None) == (not verdict)
    # short of a verdict, the set reached is still reported: mark_shift's 15 %
    reached = out["reached"]
    assert reached.effects == (tuple(verdict) or ("mark_shift",))
    assert reached.shrink == pytest.approx(0.25 if verdict else 0.15)


def test_ink_running_dry_is_ink_depletion(run):
    d = diagnosed(run, twin(ink={"capacity_mm2": 250.0}))  # runs dry in each long stroke
    assert d.report["verdict"]["primary"] == "ink_depletion"
    fitted = d.report["chosen"]["params"]["ink_depletion"]
    assert fitted["rate_per_100mm2"] > 0.2
    # it runs dry after a share of the 250 mm^2 load: the twin's wetness falls below
    # half its load
    assert 25.0 < fitted["onset_mm2"] < 250.0


def test_a_late_touch_down_is_touch_down(run):
    """The twin's point lays no ink over the first 6 mm of each stroke (torchcalli.twin.contact)."""
    still = {"scatter_mm": 0.0, "trail_mm": 0.0, "release_mm": 0.0}
    d = diagnosed(run, twin(contact={"touch_mm": 6.0, "ramp_mm": 0.5, **still}))
    assert d.report["verdict"]["primary"] == "touch_down"
    # ink begins 6-6.5 mm into the contact: measured 6.8
    assert 5.0 < d.report["chosen"]["params"]["touch_down"]["distance_mm"] < 8.0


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


@pytest.mark.parametrize(
    "name, values",
    [
        ("width_scale", [0.8, 0.0]),
        ("brush_response", [4.0]),
        # 6 mm: the first 3 mm of 大's three strokes change the image less than the
        # scan's noise (IoU 0.995, verdict none); the marks after them cover most of it
        ("touch_down", [6.0, 0.0]),
        ("lift", [6.0]),
        ("mark_shift", [1.0]),
    ],
)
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
    assert fitted == pytest.approx(values, rel=0.25, abs=0.1)  # abs: a parameter at identity


def test_given_effects_shrink_the_gap_they_wrote_and_not_the_registration(run):
    """Effects fitted elsewhere, applied unchanged: the right ones close the gap they
    made, the wrong direction widens it, a registration is each scan's own."""
    result, cfg = run
    layout = Layout.of()
    theta = layout.column("identity").clone()
    theta[layout.slices[layout.index("width_scale")]] = torch.tensor(
        [0.8, -0.2], dtype=torch.float64
    )
    scene = Scene(
        result.trajectory.double(),
        result.schedule,
        as_brush(cfg.brush),
        Canvas(size_mm=cfg.canvas.size_mm, pixels=96),
        cfg.splat,
    )
    with torch.no_grad():
        observed = render(scene, layout, theta[None], layout.mask(["width_scale"])[None])[0]
    width, shift = get("width_scale"), get("registration")
    right = given_gap(scene, observed, [(width, torch.tensor([0.8, -0.2]))])
    assert right["gap_before"] > 1.0 and right["gap_after"] < 1e-9 and right["shrink"] > 0.999
    assert right["iou_after"] > right["iou_before"]
    wrong = given_gap(
        scene, observed, [(width, torch.tensor([1.2, 0.0])), (shift, torch.tensor([1, 0, 0, 1.0]))]
    )
    assert wrong["gap_before"] == pytest.approx(right["gap_before"], rel=1e-12)
    assert wrong["shrink"] < 0 and wrong["not_carried"] == ["registration"]
    assert [e["name"] for e in wrong["effects"]] == ["width_scale"]


def test_bristles_are_not_confidently_attributed(run):
    d = diagnosed(run, twin(bristles={}))
    chosen = d.report["chosen"]
    confident = chosen is not None and chosen["heldout_shrink"] >= 0.5
    assert d.report["verdict"]["primary"] == "unexplained" or not confident


def test_replanning_with_the_fitted_effect_writes_closer_to_the_reference(run, tmp_path):
    result, cfg = run
    world = twin(placement={"height_mm": -1.0})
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
    assert report["given_effects"] is None  # no effects=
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


def test_script_applies_given_effects(run_dir, tmp_path):
    given = tmp_path / "effects.yaml"
    given.write_text(
        "effects:\n  - {name: width_scale, params: {scale: 0.9}}\n"
        "  - {name: registration, params: {shift_x_mm: 1.0}}\n",
        encoding="utf-8",
    )
    out = tmp_path / "diag"
    done = script(
        f"run_dir={run_dir}",
        f"observed={run_dir / 'scan.png'}",
        f"out_dir={out}",
        f"effects={given}",
    )
    assert done.returncode == 0, done.stderr
    report = json.loads((out / "diagnosis.json").read_text())
    g = report["given_effects"]
    assert [e["name"] for e in g["effects"]] == ["width_scale"] and g["not_carried"] == [
        "registration"
    ]
    assert g["effects"][0]["params"]["scale"] == pytest.approx(0.9)
    assert g["gap_before"] > 0 and g["shrink"] == pytest.approx(
        1 - g["gap_after"] / g["gap_before"]
    )
    assert "given effects: registered gap" in done.stdout
    assert "Given effects" in (out / "report.md").read_text()


@pytest.mark.parametrize(
    "args, message",
    [
        (["effects={tmp}/missing.yaml"], "does not exist"),
        (["effects={tmp}/bad.yaml"], "no parameter 'size'"),
        (
            ["effects={tmp}/bad.yaml", "observed=[{run}/scan.png,{run}/scan.png]", "fit=false"],
            "fit=true",
        ),
    ],
)
def test_script_refuses_bad_given_effects(run_dir, tmp_path, args, message):
    (tmp_path / "bad.yaml").write_text("effects: [{name: width_scale, params: {size: 2}}]\n")
    args = [a.format(tmp=tmp_path, run=run_dir) for a in args]
    if not any(a.startswith("observed=") for a in args):
        args.append(f"observed={run_dir / 'scan.png'}")
    done = script(f"run_dir={run_dir}", f"out_dir={tmp_path / 'diag'}", *args)
    assert done.returncode == 2, done.stderr
    assert message in done.stderr and len(done.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "diag").exists()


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


@pytest.mark.parametrize(
    "setting, value",
    [("pixels", 16), ("folds", 1), ("min_shrink", 1.0), ("close_call", 0.5), ("prior", -1.0)],
)
def test_impossible_diagnosis_settings_raise(setting, value):
    with pytest.raises(TorchcalliError, match=setting):
        DiagnoseConfig(**{setting: value}).check()
