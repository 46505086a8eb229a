"""The twin's bristle brush: a few hundred sticking and sliding hairs (torchcalli.twin.bristles).

Every test asserts what the physics of the hairs predicts, on a small raster
(60 mm on 512 fine pixels, 0.117 mm a pixel), with the default brush.
"""

from __future__ import annotations

import math
from dataclasses import replace

import cv2
import numpy as np
import pytest
from scipy import ndimage

from torchcalli.errors import TorchcalliError
from torchcalli.twin.bristles import BristlesConfig, HairState, paint, validate
from torchcalli.twin.ink import InkConfig, Reservoir
from torchcalli.twin.raster import Raster, StrokePath

RASTER = Raster(size_mm=60.0, pixels=256)
MM = RASTER.mm_per_px
CFG = BristlesConfig(enabled=True)


def width_model(z: float) -> float:
    """The model's Width(z), mm (brush/config.py, the authors' fit)."""
    return 1.19034619 * z - 0.320286161


def stroke(corners, z: float, speed: float = 20.0, lift_mm: float = 0.0, dipped=True):
    """A descent from z = -5 mm at corners[0], the polyline at press z, then a lift.

    The lift is vertical, or over ``lift_mm`` of travel straight on (z falling
    linearly to -0.5 mm) and then vertical. Samples every 0.5 mm; times at
    ``speed`` mm/s along the 3-D arc length.
    """
    corners = np.asarray(corners, dtype=np.float64)
    pts = [(*corners[0], zz) for zz in np.arange(-5.0, z, 0.5)]
    for a, b in zip(corners[:-1], corners[1:], strict=True):
        k = max(1, math.ceil(np.linalg.norm(b - a) / 0.5))
        pts += [(*(a + s * (b - a)), z) for s in np.arange(k) / k]
    end = corners[-1]
    if lift_mm > 0:
        d = (end - corners[-2]) / np.linalg.norm(end - corners[-2])
        k = math.ceil(lift_mm / 0.5)
        pts += [(*(end + s * lift_mm * d), z - (z + 0.5) * s) for s in np.arange(k + 1) / k]
        end, z = end + lift_mm * d, -0.5
    pts += [(*end, zz) for zz in np.arange(z, -5.0 - 1e-9, -0.5)]
    pts = np.array(pts)
    t = np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1)))) / speed
    return StrokePath(stroke=0, t=t, points=pts, dipped=dipped)


def ink_of(path, seed=0, cfg=CFG, reservoir=None, state=None):
    return paint(path, RASTER, reservoir, np.random.default_rng(seed), cfg, state)


def column(ink: np.ndarray, x_mm: float) -> np.ndarray:
    return ink[:, int(x_mm / MM)]


def near(centre, radius_mm: float) -> np.ndarray:
    yy, xx = np.mgrid[: RASTER.side, : RASTER.side]
    return np.hypot((xx + 0.5) * MM - centre[0], (yy + 0.5) * MM - centre[1]) < radius_mm


def core(path: StrokePath, z: float, half_width_mm: float) -> np.ndarray:
    """The pixels within ``half_width_mm`` of the handle's track while pressed at z."""
    xy = path.points[path.points[:, 2] >= z - 1e-9, :2]
    mask = np.zeros(RASTER.shape, np.uint8)
    pts = np.round((RASTER.to_px(xy) - 0.5) * 16).astype(np.int32)
    cv2.polylines(mask, [pts], False, 1, thickness=int(round(2 * half_width_mm / MM)), shift=4)
    return mask > 0


# -- width, drag: the model's brush on average --------------------------------------------------


def test_straight_mark_width_grows_with_press_and_matches_model():
    widths = []
    for z in (2.0, 4.0, 6.0):
        ink, dwell, _ = ink_of(stroke([(15, 30), (45, 30)], z))
        # the inked length across the middle, at 4 places 3 mm apart
        w = np.mean([(column(ink, x) > 0.5).sum() * MM for x in (25, 28, 31, 34)])
        widths.append(w)
        assert abs(w / width_model(z) - 1.0) < 0.25, (z, w, width_model(z))
        # the brush covered every inked pixel for a while; the paper far away it never touched
        assert (dwell[ink > 0.5] > 0).all()
        assert dwell[:, : int(10 / MM)].max() == 0.0
    assert widths[0] < widths[1] < widths[2]  # pressing harder splays the hairs


def test_tips_trail_the_handle():
    z = 4.0
    path = stroke([(15, 30), (45, 30)], z)
    k = np.nonzero(path.points[:, 2] == z)[0].max() + 1
    pressed = StrokePath(0, path.t[:k], path.points[:k], True)  # ends still pressed
    _, _, state = ink_of(pressed)
    e = state.length - (CFG.hair_length_mm - z)
    long = e > 1.0
    # behind the pivot, opposite to the motion (+x), roughly straight behind
    back = -state.offset[long, 0]
    assert (back > 0).all()
    assert np.abs(state.offset[long, 1]).mean() < 0.2 * back.mean()
    # trailing by the bent hair's reach lay_ratio e, plus the kinetic friction circle, plus
    # the viscous lag of a tip sliding at the handle's 20 mm/s
    mu_k = CFG.kinetic_ratio * state.friction[long]
    expect = (
        CFG.lay_ratio * e[long]
        + mu_k * CFG.stiffness_ratio * (e[long] + CFG.adhesion_mm)
        + CFG.slip_time_s * 20.0
    )
    assert np.median(back / expect) == pytest.approx(1.0, abs=0.1)
    # the longest hairs trail the most: the mark's tail
    assert np.corrcoef(e[long], back)[0, 1] > 0.8


def test_friction_holds_a_tip_until_the_bend_overcomes_it():
    z = 4.0

    def tips_after(move_mm: float):
        """Press at (20, 30), rest 0.3 s, move ``move_mm`` along +x; tips on the paper, mm."""
        pts = [(20.0, 30.0, zz) for zz in np.arange(-5.0, z + 1e-9, 0.5)] + [(20.0, 30.0, z)]
        pts += [(20.0 + s, 30.0, z) for s in np.linspace(0, move_mm, 11)[1:]]
        pts = np.array(pts)
        t = np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1) / 20)))
        t[len(t) - 11 :] += 0.3
        _, _, state = ink_of(StrokePath(0, t, pts, True))
        pivot = pts[-1, :2] + state.root * (1.0 + CFG.splay_per_mm * z)
        return pivot + state.offset, state.length - (CFG.hair_length_mm - z)

    rest, e = tips_after(0.0)
    nudged, _ = tips_after(0.2)
    dragged, _ = tips_after(6.0)
    on = e > 0.5
    # a nudge of 0.2 mm stays inside almost every hair's friction circle: the tips stick
    stuck = np.linalg.norm(nudged - rest, axis=1)[on] < 1e-9
    assert stuck.mean() > 0.9
    # dragged 6 mm, the bends pass the friction limit: the tips slide, but lag the handle
    slid = (dragged - rest)[on, 0]
    assert (slid > 0.05).mean() > 0.9
    assert (slid < 6.0).all()


# -- turns and lifts --------------------------------------------------------------------------


def corner_gaps(speed: float, seed: int = 1) -> float:
    """Unpainted fraction of the core of a 120-degree turn pressed 4 mm, near the corner."""
    z, a, b = 4.0, np.array([12.0, 22.0]), np.array([34.0, 22.0])
    c = b + 16.0 * np.array([math.cos(math.radians(120)), math.sin(math.radians(120))])
    path = stroke([a, b, c], z, speed=speed)
    ink, _, _ = ink_of(path, seed)
    inside = core(path, z, 0.4 * width_model(z)) & near(b, 6.0)
    return float((ink[inside] < 0.5).mean())


def test_fast_sharp_turn_splits_the_mark():
    z = 4.0
    fast = [corner_gaps(150.0, seed) for seed in (1, 2)]
    slow = [corner_gaps(20.0, seed) for seed in (1, 2)]
    # a straight stroke at the same speed is solid inside: no gaps
    path = stroke([(12, 30), (48, 30)], z, speed=150.0)
    ink, _, _ = ink_of(path, 1)
    inside = core(path, z, 0.4 * width_model(z)) & near((30, 30), 6.0)
    assert (ink[inside] < 0.5).mean() < 0.01
    # the fast turn: hairs let go at different times, cut the corner and flick across
    # the paper, leaving a measurable part of the mark unpainted
    assert min(fast) > 0.08, fast
    assert np.mean(fast) > 2.0 * np.mean(slow), (fast, slow)


def test_lift_frays_into_thin_streaks():
    def profile(ink, x0, x1):
        """Mean over columns of (inked fraction, components) within each column's extent."""
        fill, comps = [], []
        for c in range(int(x0 / MM), int(x1 / MM)):
            col = ink[:, c]
            idx = np.nonzero(col > 0.05)[0]
            if idx.size:
                seg = col[idx[0] : idx[-1] + 1] > 0.5
                fill.append(seg.mean())
                comps.append(ndimage.label(seg)[1])
        return np.mean(fill), np.mean(comps)

    ends = []
    for seed in (0, 1, 2):
        path = stroke([(10, 30), (35, 30)], 4.0, speed=60.0, lift_mm=8.0)
        ink, _, _ = ink_of(path, seed)
        last = (np.nonzero((ink > 0.05).any(axis=0))[0].max() + 1) * MM
        body_fill, body_comps = profile(ink, 18, 33)
        end_fill, _ = profile(ink, last - 3.0, last)
        assert body_fill > 0.95 and body_comps < 1.1  # the body is one solid band
        # the last 3 mm: only the longest hairs still touch, each a thin streak
        assert end_fill < 0.85 * body_fill, (seed, end_fill, body_fill)
        ends.append(end_fill)
    assert np.mean(ends) < 0.7


# -- ink ------------------------------------------------------------------------------------


def test_each_hair_has_its_own_reservoir():
    ink_cfg = InkConfig(enabled=True, capacity_mm2=6.0, dry_below=0.5)
    reservoir = Reservoir(ink_cfg, n=CFG.hairs)
    z = 3.0
    ink, _, state = ink_of(stroke([(8, 30), (52, 30)], z), reservoir=reservoir)
    early = ink[:, int(14 / MM) : int(22 / MM)]
    late = ink[:, int(40 / MM) : int(48 / MM)]
    # the later part of the stroke was written by drier hairs
    assert late.sum() < 0.7 * early.sum()
    # only the hairs that touched the paper spent their ink
    touched = state.length > CFG.hair_length_mm - z
    assert (reservoir.load[~touched] == 1.0).all()
    assert reservoir.load[touched].mean() < 0.5
    # the same stroke with the ink effect off keeps its darkness to the end
    full, _, _ = ink_of(stroke([(8, 30), (52, 30)], z), reservoir=Reservoir(InkConfig(), CFG.hairs))
    assert (
        full[:, int(40 / MM) : int(48 / MM)].sum()
        > 0.95 * full[:, int(14 / MM) : int(22 / MM)].sum()
    )


def test_dwell_counts_a_pause():
    z = 3.0
    path = stroke([(20, 30), (30, 30)], z)
    k = int(np.argmax(np.isclose(path.points[:, 0], 25.0)))
    # the brush stands still for 0.5 s at x = 25 mm
    points = np.insert(path.points, k + 1, path.points[k], axis=0)
    t = np.insert(path.t, k + 1, path.t[k])
    t[k + 1 :] += 0.5
    ink, dwell, _ = ink_of(StrokePath(0, t, points, True))
    assert dwell[int(30 / MM), int(24.5 / MM)] > 0.5
    assert dwell[int(30 / MM), int(28 / MM)] < 0.4


# -- state, seeds ---------------------------------------------------------------------------


def test_same_seed_same_ink_other_seed_other_ink():
    path = stroke([(15, 30), (30, 24)], 3.0, speed=60.0)
    a_ink, a_dwell, a_state = ink_of(path, seed=7)
    b_ink, b_dwell, _ = ink_of(path, seed=7)
    c_ink, _, _ = ink_of(path, seed=8)
    assert np.array_equal(a_ink, b_ink) and np.array_equal(a_dwell, b_dwell)
    assert not np.array_equal(a_ink, c_ink)
    # a dip gathers the hairs: the carried brush then paints as a new one of the same seed
    again, _, _ = ink_of(path, seed=123, state=a_state)
    assert np.array_equal(again, a_ink)
    # not dipped, the hairs start bent as they were left
    bent = replace(path, dipped=False)
    kept, _, _ = ink_of(bent, seed=123, state=replace(a_state, offset=a_state.offset + 0.8))
    assert not np.array_equal(kept, a_ink)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("hairs", 0),
        ("hairs", 2.5),
        ("hair_length_mm", -30.0),
        ("length_scatter_mm", -0.1),
        ("taper_mm", 30.0),
        ("friction", float("nan")),
        ("slip_time_s", 0.0),
        ("contact_radius_mm", float("inf")),
        ("lay_ratio", 1.5),
    ],
)
def test_bad_settings_name_the_field(field, value):
    with pytest.raises(TorchcalliError, match=rf"twin\.bristles\.{field}") as err:
        validate(replace(CFG, **{field: value}))
    assert "\n" not in str(err.value)
    with pytest.raises(TorchcalliError, match=rf"twin\.bristles\.{field}"):
        ink_of(stroke([(15, 30), (20, 30)], 2.0), cfg=replace(CFG, **{field: value}))


def test_bad_inputs_are_refused():
    path = stroke([(15, 30), (20, 30)], 2.0)
    with pytest.raises(TorchcalliError, match="one load per hair"):
        ink_of(path, reservoir=Reservoir(InkConfig(), n=1))
    with pytest.raises(TorchcalliError, match="NaN or infinite"):
        bad = path.points.copy()
        bad[3, 2] = np.nan
        ink_of(StrokePath(0, path.t, bad, True))
    small = HairState(
        np.zeros((2, 2)), np.ones(2), np.ones(2), np.ones(2), np.ones(2), np.zeros((2, 2))
    )
    with pytest.raises(TorchcalliError, match="hairs"):
        ink_of(path, state=small)
