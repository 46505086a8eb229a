"""The twin's contact: the touch-down, the release, the point's set (torchcalli.twin.contact)."""

from __future__ import annotations

import numpy as np
import pytest

from tests.conftest import twin
from tests.test_twin import app, initial, ink, simulated
from torchcalli.errors import TorchcalliError
from torchcalli.sim2real.decompose import decompose, register_scans
from torchcalli.sim2real.diagnose import simulated_ink
from torchcalli.sim2real.gap import gap
from torchcalli.twin import TwinConfig, write_twin
from torchcalli.twin.contact import ContactConfig, apply
from torchcalli.twin.raster import StrokePath

STILL = {"scatter_mm": 0.0, "trail_mm": 0.0, "release_mm": 0.0}


def line(press, length_mm: float = 40.0) -> StrokePath:
    """A stroke along +x at 0.2 mm a sample, pressed ``press`` (mm, or (K,) mm)."""
    x = np.arange(0.0, length_mm + 1e-9, 0.2)
    z = np.broadcast_to(np.asarray(press, dtype=float), x.shape)
    return StrokePath(0, x / 20.0, np.column_stack((20.0 + x, 50.0 + 0 * x, z)), True)


def contact(**settings) -> ContactConfig:
    return ContactConfig(enabled=True, **settings)


def test_off_the_paths_are_as_commanded():
    path = line(2.0)
    assert apply([path], ContactConfig(), np.random.default_rng(0))[0] is path


def test_no_ink_over_the_touch_down_then_the_press_builds_up():
    (out,) = apply(
        [line(2.0)], contact(touch_mm=3.0, ramp_mm=1.5, **STILL), np.random.default_rng(0)
    )
    s = out.points[:, 0] - 20.0
    assert (out.points[s < 3.0 - 1e-9, 2] <= 0).all()  # in the air: no ink
    assert np.allclose(out.points[s > 4.5 + 1e-9, 2], 2.0)  # the full press after the ramp
    ramp = (s > 3.0) & (s < 4.5)
    assert (np.diff(out.points[ramp, 2]) > 0).all()


def test_after_the_deepest_press_the_point_rides_higher_and_a_light_flick_is_lost():
    press = np.concatenate((np.full(101, 3.0), np.linspace(3.0, 0.2, 100)))  # then a flick
    cfg = contact(touch_mm=0.0, ramp_mm=1.0, release_mm=0.5, scatter_mm=0.0, trail_mm=0.0)
    (out,) = apply([line(press)], cfg, np.random.default_rng(0))
    assert np.allclose(out.points[6:101, 2], press[6:101])  # after the ramp, to the deepest
    assert np.allclose(out.points[-50:, 2], press[-50:] - 0.5)  # then 0.5 mm higher
    lost = out.points[101:, 2] <= 0  # the flick's tail pressed under 0.5 mm: 0.3 of its 2.8
    assert lost.sum() * 0.2 == pytest.approx(0.3 / 2.8 * 19.8, abs=0.3)


def test_the_point_trails_the_motion_and_is_set_off_axis_once_a_stroke():
    cfg = contact(touch_mm=0.0, release_mm=0.0, scatter_mm=0.0, trail_mm=1.2)
    path = line(2.0)
    (out,) = apply([path], cfg, np.random.default_rng(0))
    assert np.allclose(out.points[:, 0], path.points[:, 0] - 1.2)  # behind, along +x
    assert np.allclose(out.points[:, 1], path.points[:, 1])
    scatter = contact(touch_mm=0.0, release_mm=0.0, scatter_mm=0.8, trail_mm=0.0)
    outs = apply([line(2.0)] * 400, scatter, np.random.default_rng(1))
    offsets = np.array([o.points[:, :2] - path.points[:, :2] for o in outs])
    assert np.allclose(offsets, offsets[:, :1])  # one offset the whole stroke
    assert offsets[:, 0].std() == pytest.approx(0.8, rel=0.1)
    again = apply([line(2.0)] * 400, scatter, np.random.default_rng(2))
    assert not np.allclose(again[0].points, outs[0].points)  # another execution, elsewhere


def test_the_twin_starts_its_strokes_later():
    """一 written with a 6 mm touch-down: its ink begins about 6 mm further right."""
    cfg = app()
    result = initial("一", cfg)
    mm = cfg.canvas.size_mm / cfg.canvas.eval_pixels

    def start_mm(world) -> float:
        cols = np.flatnonzero((ink(write_twin(result, world, cfg)) > 0.5).numpy().any(axis=0))
        return cols[0] * mm

    world = twin(contact={"touch_mm": 6.0, "ramp_mm": 0.5, **STILL})
    late = start_mm(world)
    assert late - start_mm(TwinConfig()) == pytest.approx(6.0, abs=1.5)
    # the diagnosis' gap measures it along the stroke: later start, the same end
    strokes, _ = simulated_ink(result, cfg)
    traj = result.trajectory.detach().double().numpy()
    observed = ink(write_twin(result, world, cfg)).numpy()
    (row,) = gap(observed, strokes.numpy(), traj, float(cfg.canvas.size_mm))["strokes"]
    assert row["start_late_mm"] == pytest.approx(6.0, abs=1.5)
    assert abs(row["end_short_mm"]) < 1.0


def test_the_points_set_is_the_random_part_of_the_gap():
    """Three executions of 大: the offsets drawn anew at each one are the decomposition's
    random part; without them the executions agree and the gap is systematic."""
    cfg = app()
    result = initial("大", cfg)
    sim = simulated(result, cfg).numpy()

    def parts(**settings):
        world = twin(contact={"touch_mm": 3.0, **settings})
        scans = [ink(write_twin(result, world, cfg, seed=s)).numpy() for s in range(3)]
        raw, registered, _ = register_scans(scans, sim, cfg.canvas.size_mm)
        return decompose(sim, raw, registered, [0, 1, 2])

    set_off = parts(scatter_mm=0.8, press_scatter_mm=0.5)
    fixed = parts(scatter_mm=0.0, press_scatter_mm=0.0)
    assert fixed.random == pytest.approx(0.0, abs=1e-9) and fixed.systematic > 0.05
    assert set_off.random > 0.05, set_off  # measured 0.19 of a gap of 0.56


def test_a_bad_contact_setting_is_one_line():
    with pytest.raises(TorchcalliError, match=r"twin\.contact\.ramp_mm"):
        twin(contact={"ramp_mm": 0.0}).check()


@pytest.mark.slow
@pytest.mark.parametrize("char", ["思", "我"])
def test_the_wang2020_twin_takes_apart_like_the_authors_scans(char):
    """Three executions of the optimised character in ``twin=wang2020`` at 512 px: the
    gap splits as the authors' scans' (docs/decomposition.md: random part 0.147 of both
    characters' scans, ceiling IoU 0.71 and 0.69)."""
    from hydra import compose, initialize_config_dir
    from hydra.core.config_store import ConfigStore

    from tests.conftest import REPO
    from torchcalli.chars import load_character
    from torchcalli.optimize import optimize_loaded, setup
    from torchcalli.twin import as_twin_config

    ConfigStore.instance().store(name="wang2020_only", node={"defaults": [{"twin": "wang2020"}]})
    with initialize_config_dir(config_dir=str(REPO / "conf"), version_base=None):
        world = as_twin_config(compose(config_name="wang2020_only").twin)
    cfg = app(pixels=512)
    result = optimize_loaded([load_character(char)], setup(cfg))[0]
    sim = simulated(result, cfg).numpy()
    scans = [ink(write_twin(result, world, cfg, seed=s)).numpy() for s in range(3)]
    raw, registered, _ = register_scans(scans, sim, cfg.canvas.size_mm, character=char)
    parts = decompose(sim, raw, registered, [0, 1, 2])
    assert 0.10 < parts.random < 0.20, parts  # the docs' run: 0.149 (思), 0.122 (我)
    assert 0.15 < parts.registration < 0.35, parts  # the page 2.2 mm off, 3 % small
    assert 0.65 < parts.ceiling_iou < 0.80, parts  # the docs' run: 0.753, 0.772


def test_the_press_response_scales_the_press_about_its_pivot():
    ramp = np.linspace(1.0, 5.0, 201)  # the press from 1 to 5 mm along the stroke
    still = {**STILL, "touch_mm": 0.0, "ramp_mm": 1e-6}
    rng = np.random.default_rng(0)
    (same,) = apply([line(ramp)], contact(**still), rng)
    np.testing.assert_array_equal(same.points[1:, 2], ramp[1:])  # gain 1: as commanded
    (out,) = apply([line(ramp)], contact(press_gain=0.5, press_pivot_mm=3.0, **still), rng)
    np.testing.assert_allclose(out.points[1:, 2], 3.0 + 0.5 * (ramp[1:] - 3.0))
    with pytest.raises(TorchcalliError, match=r"twin\.contact\.press_gain"):
        twin(contact={"press_gain": 0.0}).check()
