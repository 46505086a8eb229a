"""torchcalli.effects: the candidate effects, the batched model and effects.yaml."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import torch
from torch.autograd import gradcheck

from tests.conftest import synthetic_strokes
from tests.reference import ForwardMode
from torchcalli.brush import DynamicBrushConfig, build_brush
from torchcalli.canvas import Canvas
from torchcalli.effects import (
    CATALOG,
    EffectBrush,
    Written,
    fitted_effects,
    get,
    load_effects,
    save_effects,
)
from torchcalli.effects import ink_depletion as ink_depletion_module
from torchcalli.effects import mark_shift as mark_shift_module
from torchcalli.effects import touch_down as touch_down_module
from torchcalli.effects import tracking_lag as tracking_lag_module
from torchcalli.errors import TorchcalliError
from torchcalli.footprint import Footprint
from torchcalli.render import render_footprint
from torchcalli.schedule import Schedule, ScheduleConfig
from torchcalli.sim2real.model import Layout, Scene, render
from torchcalli.sim2real.registration import similarity_matrix
from torchcalli.simulate import render_jacobian, render_points, simulate
from torchcalli.traj import OrderBatch
from torchcalli.twin.scan import warp_page

F64 = torch.float64
SPEED = 20.0  # mm/s, the schedule's default writing speed
BOX = 120.0  # mm
FIELDS = ("root", "direction", "width", "length")

#: A test point of every effect, away from kinks (tau > 0, sigma > 0, no clamp active).
TEST_POINT = {
    "tracking_lag": {"time_scale": 1.5, "damping_scale": 1.2, "feedforward": 0.3},
    "path_lag": {"time_s": 0.08, "second_s": 0.04, "delay_s": 0.033, "height": 0.7, "carried": 0.6},
    "height_offset": {
        "height_mm": 0.4,
        "tilt_x": 1.0,
        "tilt_y": -0.5,
        "bow_x_mm": 0.6,
        "bow_y_mm": -0.4,
    },
    "ink_depletion": {
        "onset_mm2": 50.0,
        "rate_per_100mm2": 1.0,
        "power": 1.3,
        "by_area": 0.6,
        "lighten": 0.4,
    },
    "paper_bleed": {"sigma_mm": 0.6, "gain": 0.2},
    "width_scale": {"scale": 1.15, "offset_mm": 0.3},
    "registration": {"shift_x_mm": 1.5, "shift_y_mm": -1.0, "rotation_deg": 2.0, "scale": 1.03},
    "brush_response": {"length_mm": 3.0},
    "touch_down": {"distance_mm": 3.0, "ramp_mm": 4.0},
    "lift": {"shortfall_mm": 5.0},
    "mark_shift": {"along_mm": 1.5},
}

BRUSH_RESPONSE_LIFTED = (
    "brush_response._lag runs through samples where the brush is lifted (z <= 0): marks the "
    "brush model zeroed get width k w_prev > 0 and paint off the paper"
)
PARAMS_NOT_A_MAPPING = (
    "fitted_effects does dict(item['params']) unchecked (catalog/__init__.py): params that "
    "are a number, a string or a list raise TypeError / ValueError, and a huge integer "
    "raises OverflowError in math.isfinite, not TorchcalliError"
)


def values(name: str, **named: float) -> torch.Tensor:
    """(k,) float64: the effect's identity with the named parameters set."""
    effect = get(name)
    out = effect.identity.clone()
    names = [p.name for p in effect.params]
    for key, v in named.items():
        out[names.index(key)] = v
    return out


def rows(name: str, *per_row: dict) -> torch.Tensor:
    """(N, k) float64: one row of parameter values per dict."""
    return torch.stack([values(name, **r) for r in per_row])


def written(n: int, carried=None, lift: float = 10.0) -> Written:
    carried = torch.zeros(n, dtype=F64) if carried is None else torch.as_tensor(carried, dtype=F64)
    return Written(SPEED, carried, BOX, lift)


def straight(m: int, *, x0: float = 20.0, length: float = 80.0, z: float = 2.0) -> torch.Tensor:
    """(1, M, 3) mm: a straight stroke along +x at y = 25, pressed to depth z."""
    t = torch.linspace(0, 1, m, dtype=F64)
    return torch.stack((x0 + length * t, 25 + 0 * t, z + 0 * t), dim=1)[None]


def three_strokes(m: int = 40) -> torch.Tensor:
    """(3, M, 3) mm: the synthetic line, arc and hook (resampled to M samples)."""
    line, arc, hook = synthetic_strokes(m)
    pick = torch.linspace(0, hook.shape[0] - 1, m, dtype=F64).round().long()
    return torch.stack((line, arc, hook[pick]))


@pytest.fixture(scope="module")
def brush():
    return build_brush(DynamicBrushConfig())


@pytest.fixture(scope="module")
def scene(brush):
    return Scene(three_strokes(20), Schedule.build(3), brush, Canvas(size_mm=BOX, pixels=64))


def composite(images: torch.Tensor) -> torch.Tensor:
    return 1.0 - torch.prod(1.0 - images, dim=0)


# --------------------------------------------------------------------------- the catalog


def test_catalog_parameters_are_consistent():
    assert set(CATALOG) == set(TEST_POINT), "a new effect needs a test point here"
    for effect in CATALOG.values():
        assert effect.stage in ("points", "footprint", "image")
        assert effect.params, effect.name
        for p in effect.params:
            assert p.lower <= p.identity <= p.upper, (effect.name, p.name)
            assert p.lower <= p.start <= p.upper, (effect.name, p.name)
            assert p.scale > 0, (effect.name, p.name)
        for key, v in TEST_POINT[effect.name].items():
            p = next(p for p in effect.params if p.name == key)
            assert p.lower < v < p.upper and v != p.identity, (effect.name, key)


# --------------------------------------------------------------------------- identity


def _identity_cases(stage: str):
    return [n for n, e in CATALOG.items() if e.stage == stage]


@pytest.mark.parametrize("name", _identity_cases("points"))
def test_points_effect_identity(name):
    pts = three_strokes(40)
    effect = get(name)
    out = effect.points(pts, effect.identity[None].expand(3, -1), written(3, [0.0, 15.0, 40.0]))
    assert out.shape == pts.shape
    torch.testing.assert_close(out, pts, atol=1e-12, rtol=0)


@pytest.mark.parametrize("name", _identity_cases("footprint"))
def test_footprint_effect_identity(name, brush):
    pts = three_strokes(40)
    fp, _ = brush.footprints(pts)
    effect = get(name)
    out = effect.footprint(fp, pts, effect.identity[None].expand(3, -1), written(3, [0, 15, 40]))
    assert out.shape == fp.shape
    assert fp.width.abs().max() > 1.0  # the marks are real
    for key in FIELDS:
        torch.testing.assert_close(getattr(out, key), getattr(fp, key), atol=1e-12, rtol=0)


@pytest.mark.parametrize("name", _identity_cases("image"))
def test_image_effect_identity(name, brush):
    canvas = Canvas(size_mm=BOX, pixels=64)
    ink = composite(simulate(three_strokes(40), brush, canvas))[None]
    g = torch.Generator().manual_seed(1)
    soft = 0.95 * torch.rand(1, 64, 64, generator=g, dtype=F64)  # unsaturated, rough
    effect = get(name)
    for image in (soft, ink):
        out = effect.image(image, effect.identity[None], canvas.mm_per_px)
        assert out.shape == image.shape
        unsaturated = image <= 1.0 - 1e-6
        torch.testing.assert_close(out[unsaturated], image[unsaturated], atol=1e-12, rtol=0)
        # paper_bleed takes the density -log(1 - ink) with ink clamped at 1 - 1e-6
        # (ink = 1 has infinite density): saturated pixels come back 1e-6 lighter
        assert (out - image).abs().max() <= 1e-6 + 1e-12
    assert not bool((ink <= 1.0 - 1e-6).all())  # the rendered character has saturated pixels


@pytest.mark.parametrize("name", list(CATALOG))
def test_compensate_reference_identity(name):
    effect = get(name)
    g = torch.Generator().manual_seed(2)
    reference = (torch.rand(2, 32, 32, generator=g, dtype=F64) > 0.6).to(F64)
    out = effect.compensate_reference(reference, effect.identity, BOX / 64)
    torch.testing.assert_close(out, reference, atol=0, rtol=0)


# --------------------------------------------------------------------------- tracking_lag


def test_tracking_lag_at_zero_is_the_command():
    cmd = three_strokes()
    out = get("tracking_lag").points(cmd, rows("tracking_lag", {}, {}, {}), written(3))
    torch.testing.assert_close(out, cmd, atol=0, rtol=0)


def test_tracking_lag_trails_a_straight_stroke_by_the_servos_steady_state():
    # mid-stroke at constant velocity the joints trail by (1 - a) (Kd / Kp) q_d' with
    # Kd / Kp = (Kd0 / Kp0) rho s; the tip by J of that
    s, rho, a = 1.5, 1.2, 0.3
    # 160 mm at 20 mm/s: 8 s; the servo's slowest mode here decays at 2 /s (the
    # lightly damped large joints), within 1e-5 mm after 6 s
    cmd = straight(1601, length=160.0)
    out = get("tracking_lag").points(
        cmd,
        rows("tracking_lag", {"time_scale": s, "damping_scale": rho, "feedforward": a}),
        written(1),
    )[0]
    servo = tracking_lag_module.servo_of(None)
    velocity = torch.tensor([SPEED, 0.0, 0.0], dtype=F64)
    lag = servo.tip @ ((1 - a) * servo.kd / servo.kp * rho * s * (servo.joints @ velocity))
    middle = slice(1300, 1601)
    torch.testing.assert_close(out[middle], cmd[0, middle] - lag, atol=1e-5, rtol=0)
    assert float(lag[0]) > 1.0  # along the stroke: 2.1 mm at these settings
    # with full feed-forward it is on the command in the middle, and behind it only
    # after the start, where the plan's velocity jumps
    fed = get("tracking_lag").points(
        cmd, rows("tracking_lag", {"time_scale": s, "feedforward": 1.0}), written(1)
    )[0]
    torch.testing.assert_close(fed[middle], cmd[0, middle], atol=1e-5, rtol=0)
    behind = cmd[0, :40, 0] - fed[:40, 0]  # the first 4 mm, 0.2 s
    assert float(behind.max()) > 0.05
    assert float(behind.min()) >= -1e-9


def test_tracking_lag_starts_in_the_servos_steady_descent():
    # the arm arrives moving down at the approach speed: the lagging servo presses the
    # brush later than commanded (shallower) at the start
    cmd = straight(401, length=40.0)
    for lift, expect in ((10.0, "shallower"), (1e-9, "on")):
        out = get("tracking_lag").points(
            cmd,
            rows("tracking_lag", {"time_scale": 1.5, "feedforward": 0.0}),
            written(1, lift=lift),
        )[0]
        depth = float(out[0, 2] - cmd[0, 0, 2])
        if expect == "shallower":
            assert depth < -0.05
        else:
            assert abs(depth) < 1e-6


def test_tracking_lag_does_not_depend_on_the_sampling():
    theta = rows("tracking_lag", {"time_scale": 1.3, "feedforward": 0.2})
    middle = {}
    for m in (801, 41):  # 0.1 mm and 2 mm a sample (the diagnosis: about 2 mm)
        out = get("tracking_lag").points(straight(m), theta, written(1))
        middle[m] = out[0, m // 2]
    torch.testing.assert_close(middle[801], middle[41], atol=1e-6, rtol=0)


def test_tracking_lag_rows_are_independent():
    cmd = three_strokes()
    theta = rows("tracking_lag", {"time_scale": 1.2}, {}, {"time_scale": 0.7, "damping_scale": 2.0})
    batch = get("tracking_lag").points(cmd, theta, written(3))
    for i in range(3):
        one = get("tracking_lag").points(cmd[i : i + 1], theta[i : i + 1], written(1))
        torch.testing.assert_close(batch[i], one[0], atol=1e-12, rtol=0)
    torch.testing.assert_close(batch[1], cmd[1], atol=0, rtol=0)  # the identity row


# --------------------------------------------------------------------------- height_offset


def test_height_offset_raises_and_tilts():
    pts = three_strokes(40)
    effect = get("height_offset")
    theta = rows(
        "height_offset", {"height_mm": 1.0}, {"tilt_x": 2.0}, {"tilt_y": -3.0, "height_mm": 0.5}
    )
    out = effect.points(pts, theta, written(3))
    torch.testing.assert_close(out[..., :2], pts[..., :2], atol=0, rtol=0)
    dz = out[..., 2] - pts[..., 2]
    centre = BOX / 2
    torch.testing.assert_close(dz[0], torch.ones(40, dtype=F64), atol=1e-12, rtol=0)
    # 2 mm per 100 mm along x from the box centre: -0.8 mm at x = 20, +0.8 at x = 100
    torch.testing.assert_close(dz[1], 2.0 * (pts[1, :, 0] - centre) / 100, atol=1e-12, rtol=0)
    torch.testing.assert_close(dz[2], 0.5 - 3.0 * (pts[2, :, 1] - centre) / 100, atol=1e-12, rtol=0)
    line = effect.points(straight(5), rows("height_offset", {"tilt_x": 2.0}), written(1))
    assert line[0, :, 2].tolist() == pytest.approx([1.2, 1.6, 2.0, 2.4, 2.8], abs=1e-12)


# --------------------------------------------------------------------------- footprint effects


def test_ink_depletion_narrows_marks_past_the_onset(brush):
    pts = straight(41)  # 80 mm at 2 mm a sample, pressed throughout
    fp, _ = brush.footprints(pts)
    effect = get("ink_depletion")
    onset, rate = 60.0, 1.5
    params = {"onset_mm2": onset, "rate_per_100mm2": rate}
    out = effect.footprint(fp, pts, rows("ink_depletion", params), written(1))
    factor = out.width[0] / fp.width[0].clamp_min(1e-12)
    # golden: exp(-r softplus(A - A0) / 100 mm^2), A the area inked up to each mark
    swept = fp.width[0, 1:] * 2.0
    area = torch.cat((torch.zeros(1, dtype=F64), swept.cumsum(0)))
    knee = ink_depletion_module.KNEE_MM2
    past = knee * torch.nn.functional.softplus((area - onset) / knee)
    torch.testing.assert_close(out.width[0], fp.width[0] * torch.exp(-rate * past / 100))
    pressed = fp.width[0] > 0
    early = pressed & (area < onset - 4 * knee)
    late = pressed & (area > onset + 4 * knee)
    assert bool(early.any()) and bool(late.any())
    assert float((1 - factor[early]).abs().max()) < 0.01  # a full brush keeps its width
    assert bool((factor[late].diff() < 0).all())  # then each mark narrower than the last
    for key in ("root", "direction", "length"):
        torch.testing.assert_close(getattr(out, key), getattr(fp, key), atol=0, rtol=0)
    # the loss goes with the area: marks twice as wide run dry at half the length
    wide = Footprint(fp.shape, fp.root, fp.direction, 2 * fp.width, fp.length)
    out_w = effect.footprint(wide, pts, rows("ink_depletion", params), written(1))
    i = int(late.nonzero()[-1])
    half = int(torch.searchsorted(2 * area, area[i]))  # where the wide brush has inked as much
    factor_w = out_w.width[0] / wide.width[0].clamp_min(1e-12)
    assert half < i / 1.5  # well before
    assert float(factor_w[half]) <= float(factor[i]) < float(factor_w[half - 1])
    # a brush that inked 100 mm^2 before this stroke starts drier
    carried = effect.footprint(fp, pts, rows("ink_depletion", params), written(1, [100.0]))
    assert bool((carried.width[0, pressed] < out.width[0, pressed]).all())
    # samples off the paper ink nothing: the lifted part adds no area
    lifted = pts.clone()
    lifted[0, 10:20, 2] = -1.0
    fp_l, _ = brush.footprints(lifted)
    out_l = effect.footprint(fp_l, lifted, rows("ink_depletion", params), written(1))
    swept_l = fp_l.width[0, 1:].clamp_min(0) * 2.0
    past_l = knee * torch.nn.functional.softplus((swept_l.sum() - onset) / knee)
    assert float(out_l.width[0, -1] / fp_l.width[0, -1]) == pytest.approx(
        math.exp(-rate * float(past_l) / 100), rel=1e-9
    )


def test_width_scale_multiplies_widths(brush):
    pts = three_strokes(30)
    fp, _ = brush.footprints(pts)
    out = get("width_scale").footprint(
        fp, pts, rows("width_scale", {"scale": 1.2}, {"scale": 0.5}, {"scale": 2.0}), written(3)
    )
    torch.testing.assert_close(
        out.width, fp.width * torch.tensor([[1.2], [0.5], [2.0]], dtype=F64), atol=1e-12, rtol=0
    )
    for key in ("root", "direction", "length"):
        torch.testing.assert_close(getattr(out, key), getattr(fp, key), atol=0, rtol=0)


def test_width_scale_offset_widens_every_touching_mark(brush):
    pts = three_strokes(30)
    pts[0, 20:, 2] = -1.0  # the line lifted off for its last samples
    fp, _ = brush.footprints(pts)
    touching = fp.width > 0
    assert bool((~touching).any()) and bool(touching.any())
    params = ({"offset_mm": 0.8}, {"scale": 0.77, "offset_mm": 0.83}, {"offset_mm": -0.5})
    out = get("width_scale").footprint(fp, pts, rows("width_scale", *params), written(3))
    wider = out.width - fp.width
    torch.testing.assert_close(wider[0][touching[0]], torch.full_like(wider[0][touching[0]], 0.8))
    expect = 0.77 * fp.width[1] + 0.83
    torch.testing.assert_close(out.width[1][touching[1]], expect[touching[1]])
    assert bool((out.width[2] >= 0).all())  # narrowed, never below nothing
    torch.testing.assert_close(out.width[2], (fp.width[2] - 0.5).clamp_min(0))
    # a lifted mark stays lifted: the offset acts only where the brush touches
    torch.testing.assert_close(out.width[~touching], fp.width[~touching], atol=0, rtol=0)
    for key in ("root", "direction", "length"):
        torch.testing.assert_close(getattr(out, key), getattr(fp, key), atol=0, rtol=0)


def _arc(pts: torch.Tensor) -> torch.Tensor:
    """(M,) mm xy arc length along a (1, M, 3) stroke."""
    step = (pts[0, 1:, :2] - pts[0, :-1, :2]).norm(dim=-1)
    return torch.cat((torch.zeros(1, dtype=F64), step.cumsum(0)))


def test_touch_down_removes_ink_at_the_start_and_not_the_end(brush):
    pts = straight(81)  # 80 mm, 1 mm a sample, pressed throughout
    pts[0, :5, 2] = -1.0  # the brush meets the paper at x = 25 mm
    fp, _ = brush.footprints(pts)
    since = _arc(pts) - 5.0
    effect = get("touch_down")
    out = effect.footprint(fp, pts, rows("touch_down", {"distance_mm": 4.0}), written(1))
    w, late = fp.width[0], out.width[0]
    assert bool((late[since <= 4.0 - touch_down_module.KNEE_MM] <= 0).all())  # no ink yet
    torch.testing.assert_close(late[since >= 4.0], w[since >= 4.0], atol=0, rtol=0)
    torch.testing.assert_close(late[since < 0], w[since < 0], atol=0, rtol=0)  # still lifted
    # the press ramp: from RAMP_FROM of the width where the ink begins to full over ramp_mm
    slow = {"distance_mm": 4.0, "ramp_mm": 10.0}
    out = effect.footprint(fp, pts, rows("touch_down", slow), written(1))
    ramp = (since > 4.0) & (since < 4.0 - touch_down_module.KNEE_MM + 10.0)
    share = out.width[0, ramp] / w[ramp]
    assert bool((share < 1).all()) and bool((share.diff() > 0).all())
    # golden: RAMP_FROM + (1 - RAMP_FROM) smoothstep(u / ramp_mm), u from where ink begins
    u = ((since[ramp] - 4.0 + touch_down_module.KNEE_MM) / 10.0).clamp(0, 1)
    lo = touch_down_module.RAMP_FROM
    torch.testing.assert_close(share, lo + (1 - lo) * u * u * (3 - 2 * u))
    torch.testing.assert_close(out.width[0, 40:], w[40:], atol=0, rtol=0)  # the end unchanged
    for key in ("root", "direction", "length"):
        torch.testing.assert_close(getattr(out, key), getattr(fp, key), atol=0, rtol=0)


def test_lift_removes_ink_at_the_end_and_not_the_start(brush):
    pts = straight(81)
    pts[0, -6:, 2] = -1.0  # the last mark on the paper at x = 94 mm
    fp, _ = brush.footprints(pts)
    left = 74.0 - _arc(pts)
    out = get("lift").footprint(fp, pts, rows("lift", {"shortfall_mm": 15.0}), written(1))
    w, short = fp.width[0], out.width[0]
    assert bool((short[(left <= 15.0 - touch_down_module.KNEE_MM) & (left >= 0)] <= 0).all())
    torch.testing.assert_close(short[left >= 15.0], w[left >= 15.0], atol=0, rtol=0)
    torch.testing.assert_close(short[left < 0], w[left < 0], atol=0, rtol=0)  # still lifted
    fading = (left > 13.0) & (left < 15.0)
    assert bool((short[fading] > 0).all()) and bool((short[fading] < w[fading]).all())
    for key in ("root", "direction", "length"):
        torch.testing.assert_close(getattr(out, key), getattr(fp, key), atol=0, rtol=0)


def test_mark_shift_moves_marks_along_the_motion(brush):
    along_x = straight(41)  # 80 mm along +x
    down = along_x[:, :, [1, 0, 2]].flip(1)  # the same line along -y
    still = straight(41, length=0.0)  # the handle stands still: no direction
    effect = get("mark_shift")
    for pts, direction in ((along_x, (1.0, 0.0)), (down, (0.0, -1.0)), (still, (0.0, 0.0))):
        fp, _ = brush.footprints(pts)
        for along in (1.5, -0.8):
            out = effect.footprint(fp, pts, rows("mark_shift", {"along_mm": along}), written(1))
            # 2 mm a sample: the direction's length is 2 / (2 + MOVING_MM)
            scale = 2.0 / (2.0 + mark_shift_module.MOVING_MM) if direction != (0.0, 0.0) else 0.0
            expect = torch.tensor(direction, dtype=F64) * along * scale
            torch.testing.assert_close(out.root - fp.root, expect.expand_as(fp.root))
            for key in ("width", "direction", "length"):
                torch.testing.assert_close(getattr(out, key), getattr(fp, key), atol=0, rtol=0)


def _step_in_press(m: int = 30, split: float = 0.5, before: float = 1.0, after: float = 3.0):
    t = torch.linspace(0, 1, m, dtype=F64)
    z = torch.where(t < split, before + 0 * t, after + 0 * t)
    return torch.stack((20 + 60 * t, 30 + 0 * t, z), dim=1)[None]


def test_brush_response_follows_a_step_more_slowly(brush):
    pts = _step_in_press()
    fp, _ = brush.footprints(pts)
    k = 0.6  # per sample: samples 60 / 29 mm apart, L = ds / -ln(k)
    length = (60.0 / 29.0) / -math.log(k)
    out = get("brush_response").footprint(
        fp, pts, rows("brush_response", {"length_mm": length}), written(1)
    )
    w, lagged = fp.width[0], out.width[0]
    step = int((pts[0, :, 2] > 2.0).nonzero()[0])
    assert float(w[step - 1]) < 1.0 < 3.0 < float(w[step])  # the model's step, ~0.9 -> 3.2 mm
    # golden: w'_i = k w'_{i-1} + (1 - k) w_i
    expect = [float(w[0])]
    for i in range(1, len(w)):
        expect.append(k * expect[-1] + (1 - k) * float(w[i]))
    torch.testing.assert_close(lagged, torch.tensor(expect, dtype=F64), atol=1e-12, rtol=0)
    # after the step the lagged width is below the model's and takes longer to get near it
    assert bool((lagged[step:] < w[step:]).all())
    target = float(w[-1])

    def first_near(x):
        return int((x[step:] > 0.9 * target).nonzero()[0])

    assert first_near(w) == 0
    assert first_near(lagged) >= 3
    assert float(lagged[-1]) == pytest.approx(target, rel=1e-3)  # it gets there
    # drag follows the same lag
    assert bool((out.length[0, step:] < fp.length[0, step:]).all())


def test_brush_response_paints_nothing_where_lifted(brush):
    pts = _step_in_press(split=0.7, before=3.0, after=-1.0)  # pressed, then lifted
    fp, _ = brush.footprints(pts)
    lifted = pts[0, :, 2] <= 0
    assert bool((fp.width[0, lifted] == 0).all())  # the brush model: lifted marks paint nothing
    out = get("brush_response").footprint(
        fp, pts, rows("brush_response", {"length_mm": 4.0}), written(1)
    )
    assert float(out.width[0, lifted].abs().max()) == 0.0


# --------------------------------------------------------------------------- image effects


def test_paper_bleed_compensation_is_undone_by_the_bleed_on_its_raster():
    """The reference the optimiser aims for is moved in by the growth the bleed has on
    the raster it works on, so that the bleed grows it back to the reference, also
    where that is under a pixel; a growth measured on a finer raster (where a blur
    of sub-pixel sigma moves far more ink) would overshoot by up to half a pixel."""
    effect = get("paper_bleed")
    mpp = BOX / 128
    # a 4 mm wide bar, 60 mm long, at 10 degrees: its edges cross every sub-pixel phase
    fine = np.zeros((1024, 1024), np.float64)
    c, s_ = math.cos(math.radians(10)), math.sin(math.radians(10))
    corners = [(-30, -2), (30, -2), (30, 2), (-30, 2)]
    poly = [((60 + c * u - s_ * v) / mpp * 8, (60 + s_ * u + c * v) / mpp * 8) for u, v in corners]
    cv2.fillPoly(fine, [np.round(np.array(poly) * 16).astype(np.int32)], 1.0, shift=4)
    ref = torch.from_numpy(cv2.resize(fine, (128, 128), interpolation=cv2.INTER_AREA))[None]
    edge_px = 2 * (60.0 + 4.0) / mpp  # the bar's perimeter, pixels

    def grown(image):  # mean outward move of the 0.5 contour, mm
        return float((image > 0.5).sum() - (ref > 0.5).sum()) / edge_px * mpp

    for sigma, gain in ((0.39, -0.467), (0.3, 0.0), (0.6, 0.0), (0.5, 0.5), (1.0, -0.3)):
        theta = values("paper_bleed", sigma_mm=sigma, gain=gain)
        grown_mm = effect.growth_mm(theta[None], mpp)
        # the growth is what the bleed does to this bar, to a tenth of a pixel
        measured = grown(effect.image(ref, theta[None], mpp))
        assert grown_mm == pytest.approx(measured, abs=0.1 * mpp), (sigma, gain)
        out = effect.compensate_reference(ref, theta, mpp)
        back = grown(effect.image(out, theta[None], mpp))
        # a growth near the bar's half-width leaves a thinner bar that grows less back
        # (sigma 1 mm: 1.07 mm in, 0.17 mm short): the move is first order
        assert abs(back) < (0.15 if grown_mm < 0.7 else 0.25) * mpp, (sigma, gain)
        assert float(out.min()) >= 0 and float(out.max()) <= 1
    # at the fitted 东 bleed (validation seed 10) the growth is small on 128 px
    small = effect.growth_mm(values("paper_bleed", sigma_mm=0.39, gain=-0.467)[None], mpp)
    assert abs(small) < 0.1


def test_paper_bleed_widens_a_band(brush):
    canvas = Canvas(size_mm=60.0, pixels=96)
    t = torch.linspace(0, 1, 40, dtype=F64)
    line = torch.stack((10 + 40 * t, 30 + 0 * t, 2 + 0 * t), dim=1)
    band = simulate([line], brush, canvas)  # (1, H, W) a horizontal band ~2.5 mm wide
    effect = get("paper_bleed")

    def across(image):  # ink > 0.5 pixels across the band at its middle
        return int((image[0, :, 48] > 0.5).sum())

    width = across(band)
    assert width >= 3
    blurred = effect.image(band, rows("paper_bleed", {"sigma_mm": 1.0}), canvas.mm_per_px)
    stronger = effect.image(band, rows("paper_bleed", {"gain": 1.0}), canvas.mm_per_px)
    thinner = effect.image(band, rows("paper_bleed", {"gain": -0.4}), canvas.mm_per_px)
    assert across(blurred) >= width + 2  # the 0.5 contour moves out on both sides
    assert int((blurred > 0.5).sum()) > int((band > 0.5).sum())
    assert int((stronger > 0.5).sum()) > int((band > 0.5).sum())
    assert int((thinner > 0.5).sum()) < int((band > 0.5).sum())
    # the blur spreads density and conserves it (away from the border, unsaturated)
    density = -torch.log1p(-band.clamp(0, 1 - 1e-6))
    spread = -torch.log1p(-blurred)
    assert float(spread.sum()) == pytest.approx(float(density.sum()), rel=1e-9)
    # gain alone scales the density (where 1 - ink is resolved: density up to ~14)
    fine = stronger < 1 - 1e-6
    assert int(fine.sum()) > int((band > 0.01).sum()) // 2
    torch.testing.assert_close(
        -torch.log1p(-stronger[fine]), 2.0 * density[fine], atol=1e-9, rtol=1e-9
    )


@pytest.mark.parametrize(
    "shift, rotation, scale",
    [
        ((3.0, -2.0), 0.0, 1.0),
        ((0.0, 0.0), 7.0, 1.0),
        ((0.0, 0.0), 0.0, 1.1),
        ((-4.5, 2.5), -5.0, 0.9),
    ],
)
def test_registration_matches_the_scanner(shift, rotation, scale):
    pixels, size = 64, BOX
    c = (torch.arange(pixels, dtype=F64) + 0.5) * size / pixels
    yy, xx = torch.meshgrid(c, c, indexing="ij")
    blob = torch.exp(-((xx - 45) ** 2 + (yy - 70) ** 2) / (2 * 8.0**2)) + 0.7 * torch.exp(
        -((xx - 75) ** 2 + (yy - 40) ** 2) / (2 * 5.0**2)
    )
    theta = rows(
        "registration",
        {"shift_x_mm": shift[0], "shift_y_mm": shift[1], "rotation_deg": rotation, "scale": scale},
    )
    out = get("registration").image(blob[None], theta, size / pixels)[0].numpy()
    matrix = similarity_matrix(shift, rotation, scale, size, pixels)
    ref = cv2.warpAffine(blob.numpy(), matrix, (pixels, pixels), flags=cv2.INTER_LINEAR)
    scanner = warp_page(blob.numpy(), size, shift, rotation, scale, fill=0.0)
    np.testing.assert_allclose(scanner, ref, atol=1e-12)  # the twin's scanner: same convention
    # cv2 interpolates bilinearly with weights quantised to 1/32 pixel: an error up to
    # |grad| / 64 ~ 0.004 on these blobs (|grad| <= 0.23 a pixel); a sign or centre
    # error would be ~0.2 (the warp moves the blobs by that much, checked below)
    assert np.abs(out - ref).max() < 0.01
    assert np.abs(out - blob.numpy()).max() > 0.2


# --------------------------------------------------------------------------- gradients


def _stage_function(name: str):
    """A float64 function theta (2, k) -> the effect's output on tiny inputs."""
    effect = get(name)
    g = torch.Generator().manual_seed(0)
    t = torch.linspace(0, 1, 8, dtype=F64)
    pts = torch.stack((20 + 10 * t, 25 + 5 * t**2, 2 + 0.5 * t), dim=1)[None].repeat(2, 1, 1)
    pts[1, :, 0] += 3.0
    info = written(2, [0.0, 12.0])
    if effect.stage == "points":
        return lambda th: effect.points(pts, th, info)
    if effect.stage == "footprint":
        direction = torch.nn.functional.normalize(
            torch.rand(2, 8, 2, generator=g, dtype=F64), dim=-1
        )
        fp = Footprint(
            "teardrop",
            torch.rand(2, 8, 2, generator=g, dtype=F64),
            direction,
            1 + torch.rand(2, 8, generator=g, dtype=F64),
            2 + torch.rand(2, 8, generator=g, dtype=F64),
        )
        return lambda th: tuple(getattr(effect.footprint(fp, pts, th, info), k) for k in FIELDS)
    image = 0.9 * torch.rand(2, 10, 10, generator=g, dtype=F64)
    return lambda th: effect.image(image, th, 1.2)


@pytest.mark.parametrize("name", list(CATALOG))
def test_effect_gradcheck(name):
    point = TEST_POINT[name]
    # two rows, the second a little off the first, so rows do not share values
    second = {k: v * 0.8 if v != 0 else 0.1 for k, v in point.items()}
    theta = rows(name, point, second).requires_grad_()
    assert gradcheck(_stage_function(name), (theta,), eps=1e-6, atol=1e-6, rtol=1e-5)


def test_render_gradcheck_through_every_effect(brush):
    s = synthetic_strokes(12)
    traj = torch.stack((s[0], s[1])) * 0.25
    traj[..., 2] = 2.0 + 0.3 * torch.rand(2, 12, generator=torch.Generator().manual_seed(3))
    tiny = Scene(traj, Schedule.build(2), brush, Canvas(size_mm=30.0, pixels=16))
    layout = Layout.of()
    theta = layout.column("identity").clone()
    for name, point in TEST_POINT.items():
        theta[layout.slices[layout.index(name)]] = values(name, **point)
    x = theta[None].clone().requires_grad_()
    assert gradcheck(
        lambda x: render(tiny, layout, x), (x,), eps=1e-6, atol=1e-6, rtol=1e-4, fast_mode=True
    )
    # every parameter moves the image
    with torch.no_grad():
        base = render(tiny, layout, x)
        for j in range(layout.size):
            moved = x.clone()
            moved[0, j] += 1e-3 * float(layout.column("scale")[j])
            assert float((render(tiny, layout, moved) - base).abs().max()) > 1e-9, j


# --------------------------------------------------------------------------- the batched model


def _theta_row(layout: Layout, names) -> tuple[torch.Tensor, torch.Tensor]:
    theta = layout.column("identity").clone()
    for name in names:
        theta[layout.slices[layout.index(name)]] = values(name, **TEST_POINT[name])
    return theta, layout.mask(names)


def test_render_batch_equals_loop(scene):
    layout = Layout.of()
    hypotheses = [
        ("tracking_lag",),
        ("height_offset", "width_scale"),
        ("ink_depletion", "brush_response"),
        ("paper_bleed", "registration"),
        (),
        tuple(TEST_POINT),
    ]
    strokes = torch.tensor(
        [[1, 1, 1], [1, 0, 1], [0, 1, 0], [1, 1, 0], [1, 1, 1], [0, 1, 1]], dtype=torch.bool
    )
    made = [_theta_row(layout, h) for h in hypotheses]
    theta = torch.stack([t for t, _ in made])
    active = torch.stack([a for _, a in made])
    batch = render(scene, layout, theta, active, strokes)
    assert batch.shape == (6, 64, 64)
    loop = torch.cat(
        [
            render(scene, layout, theta[i : i + 1], active[i : i + 1], strokes[i : i + 1])
            for i in range(6)
        ]
    )
    torch.testing.assert_close(batch, loop, atol=1e-12, rtol=0)
    # the rows differ from the model's image: each hypothesis does something
    none = torch.zeros(1, layout.size, dtype=torch.bool)
    plain = render(scene, layout, layout.column("identity")[None], none)[0]
    for i in (0, 1, 2, 3, 5):
        assert float((batch[i] - plain).abs().max()) > 0.05, i


def test_render_image_only_rows_reuse_the_model_strokes(scene, brush):
    layout = Layout.of()
    theta, active = _theta_row(layout, ("paper_bleed", "registration"))
    strokes = torch.tensor([[1, 0, 1], [0, 1, 1]], dtype=torch.bool)
    out = render(scene, layout, theta[None].expand(2, -1), active[None].expand(2, -1), strokes)
    mpp = scene.canvas.mm_per_px
    for i in range(2):
        # full recomputation: simulate the strokes afresh, composite, bleed, then the scan
        ink = composite(simulate(scene.trajectory[strokes[i]], brush, scene.canvas))[None]
        ink = get("paper_bleed").image(ink, layout.values(theta, "paper_bleed")[None], mpp)
        ink = get("registration").image(ink, layout.values(theta, "registration")[None], mpp)
        torch.testing.assert_close(out[i], ink[0], atol=1e-12, rtol=0)
    # no effect at all: the model's own character (saturated pixels 1e-6 lighter, see
    # test_image_effect_identity)
    none = torch.zeros(1, layout.size, dtype=torch.bool)
    plain = render(scene, layout, layout.column("identity")[None], none)[0]
    model = composite(simulate(scene.trajectory, brush, scene.canvas))
    assert float((plain - model).abs().max()) <= 1e-6 + 1e-12


@pytest.mark.parametrize("active", ["height_offset", "all"])
def test_render_refit_at_identity_equals_the_cached_model(scene, active):
    # a row whose points effect is active but still at its identity recomputes the
    # marks; every other effect sits at its identity too, so it must equal the cached
    # model. It does not: the identity tracking_lag is applied to every refitted row.
    # "all" is active=None, as fit_hypotheses renders its baseline ``before``.
    layout = Layout.of()
    identity = layout.column("identity")[None]
    mask = None if active == "all" else layout.mask([active])[None]
    refit = render(scene, layout, identity, mask)
    cached = render(scene, layout, identity, torch.zeros(1, layout.size, dtype=torch.bool))
    torch.testing.assert_close(refit, cached, atol=1e-12, rtol=0)


def test_render_refit_without_tracking_lag_equals_the_cached_model(scene):
    # the same check with a layout that leaves tracking_lag out: every other points and
    # footprint effect is the identity at its identity
    layout = Layout.of([n for n in CATALOG if n != "tracking_lag"])
    identity = layout.column("identity")[None]
    cached = render(scene, layout, identity, torch.zeros(1, layout.size, dtype=torch.bool))
    for name in ("height_offset", "width_scale", "ink_depletion", "brush_response"):
        refit = render(scene, layout, identity, layout.mask([name])[None])
        torch.testing.assert_close(refit, cached, atol=1e-12, rtol=0)


# --------------------------------------------------------------------------- EffectBrush


def test_effect_brush_in_simulate(brush):
    canvas = Canvas(size_mm=BOX, pixels=64)
    strokes = synthetic_strokes(30)
    widened = EffectBrush(
        brush, [(get("width_scale"), values("width_scale", scale=1.2))], SPEED, BOX
    )
    assert widened.kind == brush.kind
    plain = simulate(strokes, brush, canvas)
    wide = simulate(strokes, widened, canvas)
    assert bool((wide.sum((1, 2)) > 1.05 * plain.sum((1, 2))).all())  # more ink, every stroke
    # golden: the plain brush's marks 1.2 times as wide, rendered
    points = torch.stack([s[torch.linspace(0, len(s) - 1, 30).round().long()] for s in strokes])
    fp, _ = brush.footprints(points)
    scaled = Footprint(fp.shape, fp.root, fp.direction, 1.2 * fp.width, fp.length)
    torch.testing.assert_close(
        simulate(points, widened, canvas), render_footprint(scaled, canvas), atol=1e-12, rtol=0
    )
    # image effects act on the reference, not in the brush
    bled = EffectBrush(
        brush,
        [
            (get("paper_bleed"), values("paper_bleed", sigma_mm=1.0)),
            (get("width_scale"), values("width_scale", scale=1.2)),
        ],
        SPEED,
        BOX,
    )
    assert [e.name for e, _ in bled.effects] == ["width_scale"]
    torch.testing.assert_close(simulate(strokes, bled, canvas), wide, atol=0, rtol=0)


def _two_problems():
    """A 30 mm canvas of 24 px and two curved problems of orders 3 and 4, 16 samples."""
    canvas = Canvas(size_mm=30.0, pixels=24)
    batch = OrderBatch.build([3, 4], 16, dtype=F64)
    nodes = torch.zeros(2, 3, 5, dtype=F64)
    for b, n in enumerate([3, 4]):
        tau = (1 - torch.cos(math.pi * torch.arange(n + 1, dtype=F64) / n)) / 2
        nodes[b, 0, : n + 1] = 5 + 18 * tau
        nodes[b, 1, : n + 1] = 8 + 10 * tau**2 + 3 * b
        nodes[b, 2, : n + 1] = 2.0 + 0.6 * torch.sin(3 * tau)
    return canvas, batch, nodes


@pytest.mark.parametrize(
    "effects",
    [
        {"width_scale": {"scale": 1.2}},
        {
            "width_scale": {"scale": 1.1, "offset_mm": 0.6},
            "touch_down": {"distance_mm": 2.0, "ramp_mm": 3.0},
            "lift": {"shortfall_mm": 1.5},
            "mark_shift": {"along_mm": 0.7},
        },
    ],
)
def test_effect_brush_jacobian_equals_finite_differences(brush, effects):
    canvas, batch, nodes = _two_problems()
    widened = EffectBrush(
        brush, [(get(name), values(name, **point)) for name, point in effects.items()], SPEED, 30.0
    )
    images, jac = render_jacobian(nodes, batch, widened, canvas)
    torch.testing.assert_close(
        images, render_points(batch.dense(nodes), widened, canvas), atol=1e-12, rtol=0
    )
    plain, jac_plain = render_jacobian(nodes, batch, brush, canvas)
    assert float((jac - jac_plain).abs().max()) > 0.1  # the effect reaches the Jacobian
    # central differences: truncation h^2 |f'''| / 6 and rounding eps |f| / h are both
    # ~1e-10 at h = 1e-6 mm (measured error <= 2e-8, J entries up to ~4); 1e-6 leaves
    # room for a splat window edge crossed by the step
    h = 1e-6
    n1 = nodes.shape[2]
    for b, c, k in [(0, 0, 1), (0, 1, 2), (0, 2, 0), (1, 0, 3), (1, 1, 1), (1, 2, 4)]:
        plus, minus = nodes.clone(), nodes.clone()
        plus[b, c, k] += h
        minus[b, c, k] -= h
        fd = (
            render_points(batch.dense(plus), widened, canvas)[b]
            - render_points(batch.dense(minus), widened, canvas)[b]
        ).reshape(-1) / (2 * h)
        column = jac[b, :, c * n1 + k]
        assert float(column.abs().max()) > 0.2, (b, c, k)
        torch.testing.assert_close(column, fd, atol=1e-6, rtol=0)


def test_effect_brush_carries_the_ink_used_into_a_stroke_not_dipped(brush):
    """Dipped once, the second stroke starts with the load the first one used: its marks
    are those ink_depletion lays with that carried use, narrower than freshly dipped."""
    canvas = Canvas(size_mm=BOX, pixels=64)
    line, arc, _ = (
        s[torch.linspace(0, len(s) - 1, 30).round().long()] for s in synthetic_strokes(30)
    )
    points = torch.stack((line, arc))
    depleting = values("ink_depletion", onset_mm2=50.0, rate_per_100mm2=1.0, by_area=1.0)
    eb = EffectBrush(brush, [(get("ink_depletion"), depleting)], SPEED, BOX)
    once = Schedule.build(2, ScheduleConfig(dip_every=0))
    carried = simulate(points, eb, canvas, schedule=once)
    dipped = simulate(points, eb, canvas)
    torch.testing.assert_close(carried[0], dipped[0], atol=0, rtol=0)
    assert float(carried[1].sum()) < 0.9 * float(dipped[1].sum())
    # by hand: the first stroke's use at its last sample carried into the second
    fp1, states1 = eb.footprints(points[:1])
    raw1, _ = brush.footprints(points[:1])
    used = get("ink_depletion").spent(raw1, points[:1], depleting[None], written(1))
    assert float(states1[0, -1, -1]) == pytest.approx(float(used[0, -1]), rel=1e-12)
    assert float(used[0, -1]) > 50.0  # past the onset
    raw2, _ = brush.footprints(points[1:], states1[:, -1, :-1])
    by_hand = get("ink_depletion").footprint(
        raw2, points[1:], depleting[None], written(1, [float(used[0, -1])])
    )
    torch.testing.assert_close(carried[1:], render_footprint(by_hand, canvas), atol=1e-12, rtol=0)


def test_planning_with_ink_depletion_under_a_carrying_schedule(tmp_path):
    """optimize with effects and schedule.dip_every=0: the strokes are solved in order,
    each starting with the brush state and the load the stroke before left."""
    from torchcalli.chars import load_character
    from torchcalli.config import AppConfig, CanvasConfig, OptimizeConfig
    from torchcalli.lm import LMConfig
    from torchcalli.optimize import optimize_loaded, setup

    path = tmp_path / "effects.yaml"
    depleting = values("ink_depletion", onset_mm2=50.0, rate_per_100mm2=1.0, by_area=1.0)
    path.write_text(save_effects([(get("ink_depletion"), depleting)]), encoding="utf-8")
    app = AppConfig(
        device="cpu",
        tensorboard=False,
        canvas=CanvasConfig(eval_pixels=128),
        optimize=OptimizeConfig(orders=[4]),
        solver=LMConfig(max_iters=3),
    )
    app.sim2real.effects = str(path)
    app.schedule.dip_every = 0
    su = setup(app)
    result = optimize_loaded([load_character("二")], su)[0]
    assert not result.schedule.dipped[1]
    ink = simulate(result.trajectory, su.brush, su.canvas, schedule=result.schedule)
    fresh = simulate(result.trajectory, su.brush, su.canvas)
    assert float(ink[1].sum()) < float(fresh[1].sum())  # the second stroke writes drier


@pytest.mark.parametrize("inner_tangents", [True, False])
def test_effect_brush_fast_jacobian_equals_forward_mode(brush, inner_tangents, monkeypatch):
    """Planning with points and footprint effects keeps the brush's own tangents (counted),
    and gives the Jacobian forward mode through the whole composition gives."""
    canvas, batch, nodes = _two_problems()
    effects = {
        "height_offset": {"height_mm": 0.3, "tilt_x": 1.0},
        "path_lag": {"time_s": 0.05, "delay_s": 0.02},
        "width_scale": {"scale": 1.1, "offset_mm": 0.4},
        "touch_down": {"distance_mm": 2.0, "ramp_mm": 3.0},
        "mark_shift": {"along_mm": 0.7},
    }
    inner = brush if inner_tangents else ForwardMode(brush)
    planned = EffectBrush(
        inner, [(get(k), values(k, **v)) for k, v in effects.items()], SPEED, 30.0
    )
    calls = []
    if inner_tangents:
        own = type(brush).footprint_tangents
        monkeypatch.setattr(
            type(brush),
            "footprint_tangents",
            lambda self, *a, **k: calls.append(1) or own(self, *a, **k),
        )
    images, jac = render_jacobian(nodes, batch, planned, canvas)
    ref_images, ref_jac = render_jacobian(nodes, batch, ForwardMode(planned), canvas)
    assert len(calls) == (1 if inner_tangents else 0)
    torch.testing.assert_close(images, ref_images, atol=1e-12, rtol=0)
    torch.testing.assert_close(jac, ref_jac, atol=1e-10, rtol=0)
    assert float(jac.abs().max()) > 0.2


# --------------------------------------------------------------------------- effects.yaml


def test_save_load_round_trip(tmp_path):
    effects = [
        (get("tracking_lag"), values("tracking_lag", time_scale=0.0123456789)),
        (get("width_scale"), values("width_scale", scale=1.2)),
        (get("paper_bleed"), values("paper_bleed", sigma_mm=1e-7, gain=0.3)),
        (get("registration"), values("registration", rotation_deg=-2.5, scale=0.97)),
    ]
    path = tmp_path / "effects.yaml"
    path.write_text(save_effects(effects), encoding="utf-8")
    back = load_effects(path)
    assert [e.name for e, _ in back] == [e.name for e, _ in effects]
    for (e1, v1), (e2, v2) in zip(back, effects, strict=True):
        assert e1 is e2
        assert v1.dtype == F64
        torch.testing.assert_close(v1, v2, atol=0, rtol=0)  # floats written exactly
    # parameters left out take their identity; an empty list is no effect
    assert fitted_effects([{"name": "width_scale"}])[0][1].tolist() == [1.0, 0.0]
    # an effects.yaml written before width_scale had an offset still loads
    old = fitted_effects([{"name": "width_scale", "params": {"scale": 1.2}}])
    assert old[0][1].tolist() == [1.2, 0.0]
    path.write_text("effects: []\n", encoding="utf-8")
    assert load_effects(path) == []


@pytest.mark.parametrize(
    "spec, message",
    [
        ([{"name": "ink_bleed", "params": {}}], r"unknown effect 'ink_bleed'"),
        (
            [{"name": "width_scale", "params": {"scal": 1.2}}],
            r"width_scale has no parameter 'scal'",
        ),
        (
            [{"name": "width_scale", "params": {"scale": 9.0}}],
            r"width_scale\.scale = 9\.0 is outside",
        ),
        ([{"name": "paper_bleed", "params": {"sigma_mm": -0.1}}], r"sigma_mm = -0\.1 is outside"),
        (
            [{"name": "width_scale", "params": {"scale": "wide"}}],
            r"scale must be a number, got 'wide'",
        ),
        ([{"name": "width_scale", "params": {"scale": True}}], r"scale must be a number, got True"),
        ([{"name": "width_scale", "params": {"scale": float("nan")}}], r"scale must be a number"),
        ([{"params": {}}], r"an effect needs a name"),
        ({"name": "width_scale"}, r"effects must be a list"),
    ],
)
def test_fitted_effects_refuses(spec, message):
    with pytest.raises(TorchcalliError, match=message) as err:
        fitted_effects(spec)
    assert "\n" not in str(err.value)


@pytest.mark.parametrize("params", [1.2, "scale", [1.2], {"scale": 10**400}])
def test_fitted_effects_refuses_malformed_params(params):
    with pytest.raises(TorchcalliError):
        fitted_effects([{"name": "width_scale", "params": params}])


@pytest.mark.parametrize(
    "text, message",
    [
        ("effects:\n- name: ink_bleed\n", r"unknown effect 'ink_bleed'"),
        ("effects:\n- name: tracking_lag\n  params: {tau: 0.1}\n", r"no parameter 'tau'"),
        (
            "effects:\n- name: tracking_lag\n  params: {time_scale: 9}\n",
            r"time_scale = 9 is outside",
        ),
        (
            "effects:\n- name: tracking_lag\n  params: {time_scale: fast}\n",
            r"must be a number, got 'fast'",
        ),
        ("effects: [name: {\n", r"is not valid YAML"),
        ("foo: 1\n", r"must hold 'effects:"),
        ("", r"must hold 'effects:"),
    ],
)
def test_load_effects_refuses(tmp_path, text, message):
    path = tmp_path / "effects.yaml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(TorchcalliError, match=message) as err:
        load_effects(path)
    assert "\n" not in str(err.value)


def test_load_effects_refuses_missing_and_binary_files(tmp_path):
    with pytest.raises(TorchcalliError, match=r"effects\.yaml does not exist") as err:
        load_effects(tmp_path / "effects.yaml")
    assert "\n" not in str(err.value)
    path = tmp_path / "binary.yaml"
    path.write_bytes(b"\xff\xfe\x00effects")
    with pytest.raises(TorchcalliError, match=r"is not valid YAML") as err:
        load_effects(path)
    assert "\n" not in str(err.value)
