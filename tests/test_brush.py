"""Simple and dynamic brushes: worked cases, gradients, batching, configs."""

from __future__ import annotations

import math
from dataclasses import asdict, fields

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from tests.conftest import REPO
from torchcalli.brush import (
    DynamicBrush,
    DynamicBrushConfig,
    SimpleBrush,
    SimpleBrushConfig,
    build_brush,
    teardrop_footprint,
)
from torchcalli.errors import TorchcalliError
from torchcalli.footprint import DISC, TEARDROP

F64 = torch.float64


def _line(start, direction_deg, step, m, z):
    """(1, M, 3) straight stroke: M samples ``step`` mm apart at depth z."""
    a = math.radians(direction_deg)
    s = torch.arange(m, dtype=F64) * step
    x = start[0] + s * math.cos(a)
    y = start[1] + s * math.sin(a)
    return torch.stack((x, y, torch.full_like(s, z)), dim=-1)[None]


def _wiggly(b, m, seed):
    """(B, M, 3) curved strokes, steps of about 1 mm, z in [2, 6] mm."""
    g = torch.Generator().manual_seed(seed)
    heading = torch.cumsum(0.4 * torch.randn(b, m, generator=g, dtype=F64), dim=1)
    step = 0.6 + 0.8 * torch.rand(b, m, generator=g, dtype=F64)
    xy = torch.cumsum(
        torch.stack((torch.cos(heading), torch.sin(heading)), -1) * step[..., None], 1
    )
    z = 4.0 + 2.0 * torch.sin(torch.linspace(0, 3, m, dtype=F64) + torch.rand(b, 1, generator=g))
    return torch.cat((xy + 30.0, z[..., None]), dim=-1)


def _np_poly(coeffs, z):
    return float(np.polyval(np.asarray(coeffs, dtype=np.float64), z))


# -- calibrated functions -------------------------------------------------------------------


def test_brush_functions_golden_and_clamped():
    cfg = DynamicBrushConfig()
    brush = DynamicBrush(cfg)
    for z in [0.5, 2.25, 5.0, 12.0]:
        zt = torch.tensor(z, dtype=F64)
        assert brush.width(zt).item() == pytest.approx(_np_poly(cfg.width, z), rel=1e-12)
        assert brush.drag(zt).item() == pytest.approx(_np_poly(cfg.drag, z), rel=1e-12)
        assert brush.offset(zt).item() == pytest.approx(0.5 * _np_poly(cfg.offset, z), rel=1e-12)
    # the README's fit in metres at z = 10 mm: Width = 1.1903 * 0.01 - 3.2e-4 m
    assert brush.width(torch.tensor(10.0)).item() == pytest.approx(11.583, abs=2e-3)
    lifted = torch.tensor([-1.0, 0.0], dtype=F64)
    for f in (brush.width, brush.drag, brush.offset):
        assert torch.equal(f(lifted), torch.zeros(2, dtype=F64))  # lifted: nothing, Drag(0) > 0
    # relu: the polynomials are negative near z = 0 (Width) and beyond 21.5 mm (Offset)
    assert brush.width(torch.tensor(0.2, dtype=F64)).item() == 0.0
    assert brush.offset(torch.tensor(25.0, dtype=F64)).item() == 0.0
    # Offset is held at its value at offset_z_max beyond the fit's range
    flat = DynamicBrush(DynamicBrushConfig(offset=[0.1, 1.0], offset_z_max=30.0))
    assert flat.offset(torch.tensor(40.0, dtype=F64)).item() == pytest.approx(0.5 * 4.0)


# -- hand-worked steps ----------------------------------------------------------------------


def test_dynamic_step_hand_worked_snap_and_stay():
    cfg = DynamicBrushConfig(inertia_width=0.5, inertia_drag=0.5)
    brush = DynamicBrush(cfg)
    state = torch.tensor([[10.0, 20.0, 3.0, 1.0, 2.0, 0.5, 0.0]], dtype=F64)
    # root = P - o V = (9.5, 20); the handle moves 1.5 mm from it, beyond Offset(4) = 1.087
    nxt = brush.step(state, torch.tensor([[11.0, 20.0, 4.0]], dtype=F64))[0]
    w1 = 0.5 * 1.0 + 0.5 * _np_poly(cfg.width, 4.0)
    d1 = 0.5 * 2.0 + 0.5 * _np_poly(cfg.drag, 4.0)
    off = 0.5 * _np_poly(cfg.offset, 4.0)
    assert off == pytest.approx(1.0874473, abs=1e-6)
    expected = [11.0, 20.0, 4.0, w1, d1, off, 0.0]
    assert torch.allclose(nxt, torch.tensor(expected, dtype=F64), atol=1e-12, rtol=0)
    # a small move (0.76 mm from the root) keeps the root in place and turns the brush
    nxt = brush.step(state, torch.tensor([[10.2, 20.3, 4.0]], dtype=F64))[0]
    eps = cfg.direction_eps
    a = np.array([0.7 + eps, 0.3])  # anchored eps behind the root along the old direction
    v1 = a / np.linalg.norm(a)
    o1 = float(v1 @ np.array([0.7, 0.3]))
    assert nxt[5].item() == pytest.approx(o1, abs=1e-12)
    assert nxt[6].item() == pytest.approx(math.atan2(0.3, 0.7 + eps), abs=1e-12)
    root = np.array([10.2, 20.3]) - o1 * v1
    assert np.allclose(root, [9.5, 20.0], atol=eps)  # stays put (up to the anchor)
    fp = teardrop_footprint(nxt[None, None])
    assert np.allclose(fp.root[0, 0].numpy(), root, atol=1e-12)


def test_dynamic_step_code_root_ratio():
    # the authors' variant: friction holds the point o + 0.333 d behind the handle
    cfg = DynamicBrushConfig(inertia_width=0.0, inertia_drag=0.0, root_ratio=0.333)
    brush = DynamicBrush(cfg)
    state = torch.tensor([[10.0, 20.0, 3.0, 1.0, 2.0, 0.5, 0.0]], dtype=F64)
    nxt = brush.step(state, torch.tensor([[10.9, 20.0, 4.0]], dtype=F64))[0]
    held = 10.0 - (0.5 + 0.333 * 2.0)  # 8.834
    d1 = _np_poly(cfg.drag, 4.0)
    stay = 10.9 - held - 0.333 * d1  # the offset that keeps the held point in place
    off = 0.5 * _np_poly(cfg.offset, 4.0)
    assert stay < off
    assert nxt[5].item() == pytest.approx(stay, abs=1e-12)
    assert nxt[4].item() == pytest.approx(d1, abs=1e-12)
    # the held point P - (o + r d) V is unchanged
    assert 10.9 - (nxt[5].item() + 0.333 * d1) == pytest.approx(held, abs=1e-12)


# -- worked strokes -------------------------------------------------------------------------


def test_pressing_still_reaches_width():
    z = 5.0
    pts = torch.tensor([20.0, 30.0, z], dtype=F64).expand(1, 12, 3).clone()
    width = DynamicBrushConfig().width
    w_z = _np_poly(width, z)
    # K = 0: exactly Width(z) after the first step
    fp, states = DynamicBrush(DynamicBrushConfig(inertia_width=0.0)).footprints(pts)
    assert states[0, 0, 3].item() == 0.0
    assert torch.allclose(states[0, 1:, 3], torch.full((11,), w_z, dtype=F64), atol=1e-12)
    # K = 0.02: w_i = Width(z) (1 - K^i), equal to Width(z) after a few steps
    fp, states = DynamicBrush(DynamicBrushConfig(inertia_width=0.02)).footprints(pts)
    i = torch.arange(12, dtype=F64)
    assert torch.allclose(states[0, :, 3], w_z * (1 - 0.02**i), atol=1e-12, rtol=0)
    assert states[0, 5, 3].item() == pytest.approx(w_z, abs=1e-6)
    assert torch.allclose(fp.width[0, 5:], torch.full((7,), w_z, dtype=F64), atol=1e-6)
    # the handle never moves: no offset, the root stays under the handle
    assert torch.equal(states[0, :, 5], torch.zeros(12, dtype=F64))
    assert torch.allclose(fp.root[0], pts[0, :, :2], atol=0, rtol=0)


@pytest.mark.parametrize("angle", [0.0, 30.0, -135.0])
@pytest.mark.parametrize("root_ratio", [0.0, 0.333])
def test_straight_stroke_trails_by_offset(angle, root_ratio):
    z, step, m = 5.0, 0.4, 30
    pts = _line((50.0, 60.0), angle, step, m, z)
    brush = DynamicBrush(DynamicBrushConfig(root_ratio=root_ratio))
    fp, states = brush.footprints(pts)
    off = 0.5 * _np_poly(DynamicBrushConfig().offset, z)
    motion = torch.tensor([math.cos(math.radians(angle)), math.sin(math.radians(angle))], dtype=F64)
    # theta follows the motion; the tip points back against it
    assert torch.allclose(torch.cos(states[0, :, 6]), motion[0].expand(m), atol=1e-12)
    assert torch.allclose(torch.sin(states[0, :, 6]), motion[1].expand(m), atol=1e-12)
    assert torch.allclose(fp.direction[0], -motion.expand(m, 2), atol=1e-12)
    travelled = torch.arange(m, dtype=F64) * step
    if root_ratio == 0.0:
        # paper: the root stays at the start until the handle is Offset(z) away, then trails
        along = torch.clamp(travelled - off, min=0.0)
        expected = torch.tensor([50.0, 60.0], dtype=F64) + along[:, None] * motion
        assert torch.allclose(fp.root[0], expected, atol=1e-12)
    # once pulled along, the mark lags the handle by Offset(z)
    lag = ((pts[0, :, :2] - fp.root[0]) * motion).sum(-1)
    assert torch.allclose(lag[-10:], torch.full((10,), off, dtype=F64), atol=1e-12)
    tip = fp.root + fp.length[..., None] * fp.direction
    assert (((pts[0, -10:, :2] - tip[0, -10:]) * motion).sum(-1) > off + 3.0).all()


def test_lifting_paints_nothing():
    pts = _line((10.0, 10.0), 0.0, 1.0, 12, 4.0)
    z = torch.tensor([4.0, 4, 4, 4, 0.0, -1, -2, -1, 3, 3, 3, 3], dtype=F64)
    pts = torch.cat((pts[..., :2], z[None, :, None]), dim=-1)
    lifted = z <= 0
    for k in (0.0, 0.02):
        fp, states = DynamicBrush(DynamicBrushConfig(inertia_width=k, inertia_drag=k)).footprints(
            pts
        )
        assert torch.equal(fp.width[0, lifted], torch.zeros(4, dtype=F64))
        assert torch.equal(fp.length[0, lifted], torch.zeros(4, dtype=F64))
        assert (fp.width[0, 1:4] > 3.0).all() and (fp.width[0, 9:] > 2.0).all()
        assert (states[0, :, 3:6] >= 0).all()
    fp, _ = SimpleBrush().footprints(pts)
    assert torch.equal(fp.width[0, lifted], torch.zeros(4, dtype=F64))


def test_simple_brush_disc_area_grows_as_z_squared():
    z = torch.tensor([0.5, 1.0, 2.0, 4.0, 8.0], dtype=F64)
    pts = torch.stack((torch.arange(5.0, dtype=F64), torch.zeros(5, dtype=F64), z), -1)[None]
    fp, states = SimpleBrush().footprints(pts)
    assert fp.shape == DISC
    area = math.pi * (fp.width[0] / 2) ** 2
    assert torch.allclose(area / area[1], z**2, rtol=1e-12, atol=0)
    slope = DynamicBrushConfig().width[0] / 2  # radius = Width(z) slope / 2 per mm of z
    assert torch.allclose(fp.width[0], 2 * slope * z, rtol=1e-12, atol=0)
    assert torch.equal(fp.root, pts[..., :2])
    assert torch.equal(states[0, :, 3], fp.width[0])
    # the authors' variant: diameter = Width(z) including its intercept
    code = SimpleBrush(SimpleBrushConfig(radius_intercept=DynamicBrushConfig().width[1] / 2))
    fp, _ = code.footprints(pts)
    expected = [max(_np_poly(DynamicBrushConfig().width, v), 0.0) for v in z.tolist()]
    assert torch.allclose(fp.width[0], torch.tensor(expected, dtype=F64), atol=1e-12)


def test_init_state_carries_over():
    brush = DynamicBrush()
    first = _line((10.0, 10.0), 0.0, 0.5, 20, 5.0)
    second = _line((40.0, 40.0), 90.0, 0.5, 20, 5.0)
    _, states1 = brush.footprints(first)
    carried = states1[:, -1]
    assert (carried[:, 3:6] > 0.5).all()
    fp_dip, st_dip = brush.footprints(second)
    fp_car, st_car = brush.footprints(second, init_state=carried)
    # dipped: w = d = o = 0 and theta along the first motion (+y here)
    assert torch.equal(st_dip[0, 0, 3:6], torch.zeros(3, dtype=F64))
    assert st_dip[0, 0, 6].item() == pytest.approx(math.pi / 2, abs=1e-12)
    assert fp_dip.width[0, 0].item() == 0.0
    # carried: the previous brush shape, moved to the new start
    assert torch.equal(st_car[0, 0, :3], second[0, 0])
    assert torch.equal(st_car[0, 0, 3:], carried[0, 3:])
    assert fp_car.width[0, 0].item() == pytest.approx(carried[0, 3].item())
    assert not torch.allclose(fp_car.root[0, :3], fp_dip.root[0, :3])
    assert torch.equal(brush.initial_state(second), st_dip[:, 0])


# -- gradients, batching, transforms --------------------------------------------------------


def _flat(fp):
    return torch.cat(
        (fp.root.flatten(), fp.direction.flatten(), fp.width.flatten(), fp.length.flatten())
    )


def _branches(brush, pts, init=None):
    """(stay-put steps, snap steps) of eq. (8); fails on a step near the tie."""
    o = brush.rollout(pts, init)[:, 1:, 5]
    gap = brush.offset(pts[:, 1:, 2]) - o
    assert ((gap == 0) | (gap > 1e-3)).all()
    return int((gap > 0).sum()), int((gap == 0).sum())


def test_gradcheck_dynamic_footprints():
    brush = DynamicBrush(DynamicBrushConfig(inertia_width=0.3, inertia_drag=0.2))
    pts = _wiggly(2, 5, seed=1).requires_grad_(True)
    stays, snaps = _branches(brush, pts.detach())
    assert stays > 0 and snaps > 0
    assert torch.autograd.gradcheck(lambda p: _flat(brush.footprints(p)[0]), (pts,))
    init = torch.tensor([[0, 0, 0, 3.0, 2.0, 0.7, 0.4], [0, 0, 0, 1.0, 4.0, 1.1, -2.0]], dtype=F64)
    init.requires_grad_(True)
    _branches(brush, pts.detach(), init.detach())
    fn = lambda p, s: _flat(brush.footprints(p, s)[0])  # noqa: E731
    assert torch.autograd.gradcheck(fn, (pts, init))
    code = DynamicBrush(DynamicBrushConfig(root_ratio=0.333))
    _branches(code, pts.detach())
    assert torch.autograd.gradcheck(lambda p: _flat(code.footprints(p)[0]), (pts,))


def test_gradcheck_footprint_and_simple():
    states = torch.randn(2, 4, 7, dtype=F64)
    states[..., 2] = 3.0 + states[..., 2].abs()
    states.requires_grad_(True)
    assert torch.autograd.gradcheck(lambda s: _flat(teardrop_footprint(s)), (states,))
    pts = _wiggly(2, 5, seed=2).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda p: _flat(SimpleBrush().footprints(p)[0]), (pts,))


def test_steps_equal_rollout_and_gradcheck_step():
    # the rollout relaxes w, d in closed form; stepping one point at a time must agree
    for cfg in (DynamicBrushConfig(inertia_width=0.3, inertia_drag=0.6), DynamicBrushConfig()):
        brush = DynamicBrush(cfg)
        pts = _wiggly(3, 12, seed=10)
        states = brush.rollout(pts)
        state = states[:, 0]
        for i in range(1, 12):
            state = brush.step(state, pts[:, i])
            assert torch.allclose(state, states[:, i], atol=1e-12, rtol=0)
    state = states[:, 4].clone().requires_grad_(True)
    point = pts[:, 5].clone().requires_grad_(True)
    assert torch.autograd.gradcheck(brush.step, (state, point))


def test_still_handle_has_finite_gradients():
    brush = DynamicBrush()
    pts = torch.tensor([20.0, 30.0, 4.0], dtype=F64).expand(1, 8, 3).clone().requires_grad_(True)
    _flat(brush.footprints(pts)[0]).sum().backward()
    assert torch.isfinite(pts.grad).all()
    jac = torch.func.jacfwd(lambda p: _flat(brush.footprints(p)[0]))(pts.detach())
    assert torch.isfinite(jac).all()


def test_batch_equals_loop():
    for brush in (
        DynamicBrush(),
        DynamicBrush(DynamicBrushConfig(root_ratio=0.333)),
        SimpleBrush(),
    ):
        pts = _wiggly(4, 15, seed=3)
        init = brush.footprints(_wiggly(4, 10, seed=4))[1][:, -1]
        for s in (None, init):
            fp, states = brush.footprints(pts, s)
            for b in range(4):
                one = None if s is None else s[b : b + 1]
                fp1, states1 = brush.footprints(pts[b : b + 1], one)
                assert torch.allclose(states[b : b + 1], states1, atol=1e-12, rtol=0)
                assert torch.allclose(fp.root[b : b + 1], fp1.root, atol=1e-12, rtol=0)
                assert torch.allclose(fp.width[b : b + 1], fp1.width, atol=1e-12, rtol=0)


def test_jacfwd_agrees_with_backward_mode():
    brush = DynamicBrush(DynamicBrushConfig(inertia_width=0.1))
    pts = _wiggly(2, 5, seed=5)
    f = lambda p: _flat(brush.footprints(p)[0])  # noqa: E731
    forward = torch.func.jacfwd(f)(pts)
    backward = torch.autograd.functional.jacobian(f, pts)
    assert forward.shape == (f(pts).numel(), 2, 5, 3)
    assert torch.allclose(forward, backward, atol=1e-10, rtol=0)
    assert forward.abs().sum() > 0


@pytest.mark.parametrize("root_ratio", [0.0, 0.333])
def test_friction_forward_derivative_equals_reverse_mode(root_ratio):
    """The friction loop's hand-written forward derivative (torch.func and dual tensors
    both take it) against reverse mode, which differentiates the loop op by op."""
    brush = DynamicBrush(DynamicBrushConfig(inertia_width=0.3, root_ratio=root_ratio))
    pts = torch.cat((_wiggly(2, 9, seed=2), _wiggly(1, 9, seed=12)))
    pts[2, 3:6] = pts[2, 3]  # a still handle: the direction_eps branch
    init = torch.tensor([[0, 0, 0, 3.0, 2.0, 0.7, 0.4]], dtype=F64).expand(3, 7).clone()
    stays, snaps = _branches(brush, pts[:2], init[:2])
    assert stays > 0 and snaps > 0
    f = lambda p, s: _flat(brush.footprints(p, s)[0])  # noqa: E731
    backward = torch.autograd.functional.jacobian(f, (pts, init))
    forward = torch.func.jacfwd(f, argnums=(0, 1))(pts, init)
    for fw, bw in zip(forward, backward, strict=True):
        assert bw.abs().sum() > 0
        torch.testing.assert_close(fw, bw, atol=1e-10, rtol=0)
    tangent = torch.randn(pts.shape, generator=torch.Generator().manual_seed(0), dtype=F64)
    with torch.autograd.forward_ad.dual_level():
        dual = torch.autograd.forward_ad.make_dual(pts, tangent)
        dual_t = torch.autograd.forward_ad.unpack_dual(f(dual, init)).tangent
    expected = backward[0].reshape(-1, pts.numel()) @ tangent.reshape(-1)
    torch.testing.assert_close(dual_t, expected, atol=1e-10, rtol=0)


@pytest.mark.parametrize("carried", [False, True])
def test_footprint_tangents_equal_forward_mode(carried):
    """The dynamic brush's hand-written derivative of its marks and of their splats is
    torch.func.jvp's, freshly dipped (theta from the first motion) or carried."""
    from torchcalli.render import (
        SplatConfig,
        splat_jacobian,
        splat_params,
        splat_tangents,
        unchecked_splats,
    )

    brush = DynamicBrush(DynamicBrushConfig(inertia_width=0.3, inertia_drag=0.2))
    pts = torch.cat((_wiggly(2, 9, seed=2), _wiggly(1, 9, seed=12)))
    pts[2, 6:, 2] = -0.5  # lifted at the end: empty marks
    init = brush.footprints(_wiggly(3, 6, seed=4))[1][:, -1] if carried else None
    tangents = torch.randn((4,) + pts.shape, generator=torch.Generator().manual_seed(1), dtype=F64)
    cfg = SplatConfig()
    fp, dfp = brush.footprint_tangents(pts, tangents, init)
    dp = splat_tangents(fp, dfp, cfg)
    names = ("root", "direction", "width", "length")

    def fields(p):
        return tuple(getattr(brush.footprints(p, init)[0], n) for n in names)

    def splats(p):
        return splat_params(unchecked_splats(brush.footprints(p, init)[0], cfg))

    for t in range(4):
        ref, ref_d = torch.func.jvp(fields, (pts,), (tangents[t],))
        for k, name in enumerate(names):
            torch.testing.assert_close(getattr(fp, name), ref[k], atol=1e-12, rtol=0)
            torch.testing.assert_close(getattr(dfp, name)[t], ref_d[k], atol=1e-10, rtol=0)
        _, ref_dp = torch.func.jvp(splats, (pts,), (tangents[t],))
        assert ref_dp.abs().max() > 0.1
        torch.testing.assert_close(dp[t], ref_dp, atol=1e-10, rtol=0)
    # the layout by the chain rule through the marks' six numbers, as the Jacobian takes it
    torch.testing.assert_close(
        splat_jacobian(fp, dfp, cfg), dp.permute(1, 2, 3, 0), atol=1e-10, rtol=0
    )


def test_vmap_over_an_outer_batch():
    brush = DynamicBrush()
    pts = _wiggly(6, 10, seed=6).reshape(3, 2, 10, 3)
    out = torch.func.vmap(lambda p: brush.footprints(p)[1])(pts)
    for k in range(3):
        assert torch.allclose(out[k], brush.footprints(pts[k])[1], atol=1e-12, rtol=0)


def test_float32_runs():
    fp, states = DynamicBrush().footprints(_wiggly(2, 8, seed=7).float())
    assert fp.shape == TEARDROP and states.dtype == torch.float32
    assert torch.isfinite(states).all()


# -- bad input ------------------------------------------------------------------------------


def test_bad_points_and_states():
    brush = DynamicBrush()
    with pytest.raises(TorchcalliError, match=r"points must have shape \(B, M, 3\)"):
        brush.footprints(torch.zeros(10, 3))
    with pytest.raises(TorchcalliError, match=r"points must have shape \(B, M, 3\)"):
        SimpleBrush().footprints(torch.zeros(1, 10, 2))
    with pytest.raises(TorchcalliError, match="at least 2 samples"):
        brush.footprints(torch.zeros(1, 1, 3))
    pts = _wiggly(2, 6, seed=8)
    pts[1, 3, 0] = float("nan")
    with pytest.raises(TorchcalliError, match="NaN"):
        brush.footprints(pts)
    with pytest.raises(TorchcalliError, match="NaN"):
        SimpleBrush().footprints(pts)
    good = _wiggly(2, 6, seed=8)
    with pytest.raises(TorchcalliError, match=r"init_state must have shape \(B, 7\)"):
        brush.footprints(good, torch.zeros(2, 6))
    bad = torch.zeros(2, 7, dtype=F64)
    bad[0, 4] = -1.0
    with pytest.raises(TorchcalliError, match="must be >= 0"):
        brush.footprints(good, bad)


@pytest.mark.parametrize(
    "cfg, match",
    [
        (
            DynamicBrushConfig(offset_scale=-0.5),
            r"brush\.offset_scale = -0\.5 is out of range: use \[0, 10\]",
        ),
        (
            DynamicBrushConfig(offset_z_max=-1.0),
            r"brush\.offset_z_max = -1\.0 is out of range: use \(0, 50\] mm",
        ),
        (
            DynamicBrushConfig(inertia_width=1.0),
            r"brush\.inertia_width = 1\.0 is out of range: use \[0, 1\)",
        ),
        (
            DynamicBrushConfig(inertia_drag=-0.1),
            r"brush\.inertia_drag = -0\.1 is out of range: use \[0, 1\)",
        ),
        (
            DynamicBrushConfig(root_ratio=-0.3),
            r"brush\.root_ratio = -0\.3 is out of range: use \[0, 10\]",
        ),
        (DynamicBrushConfig(width=[]), r"brush\.width = \[\]: use a list of one or more numbers"),
        (
            DynamicBrushConfig(drag=[1.0, float("nan")]),
            r"brush\.drag = \[1\.0, nan\]: use every value a finite",
        ),
        (
            SimpleBrushConfig(radius_slope=-1.0),
            r"brush\.radius_slope = -1\.0 is out of range: use \[0, 10\]",
        ),
    ],
)
def test_bad_configs(cfg, match):
    with pytest.raises(TorchcalliError, match=match):
        build_brush(cfg)


def test_build_brush_from_mappings():
    assert isinstance(build_brush({"kind": "simple"}), SimpleBrush)
    brush = build_brush(OmegaConf.create({"kind": "dynamic", "root_ratio": 0.333}))
    assert isinstance(brush, DynamicBrush) and brush.root_ratio == 0.333
    with pytest.raises(TorchcalliError, match="unknown brush kind 'chu'"):
        build_brush({"kind": "chu"})
    with pytest.raises(TorchcalliError, match=r"unknown dynamic brush setting\(s\) \['widht'\]"):
        build_brush({"kind": "dynamic", "widht": [1.0]})
    with pytest.raises(TorchcalliError, match="brush config must be"):
        build_brush(3)


@pytest.mark.parametrize(
    "name, schema", [("dynamic", DynamicBrushConfig), ("simple", SimpleBrushConfig)]
)
def test_brush_config_group_composes_and_builds(name, schema):
    with initialize_config_dir(config_dir=str(REPO / "conf"), version_base=None):
        cfg = compose(overrides=[f"+brush={name}"])
    node = cfg.brush
    assert set(node.keys()) == {f.name for f in fields(schema)}
    assert OmegaConf.to_container(node) == asdict(schema())
    brush = build_brush(node)
    assert brush.kind == name
    fp, states = brush.footprints(_wiggly(1, 6, seed=9))
    assert states.shape == (1, 6, 7) and fp.width.shape == (1, 6)


@pytest.mark.gpu
def test_cuda_matches_cpu():
    from torchcalli.traj import OrderBatch

    batch = OrderBatch.build([3, 5, 8], 50, dtype=F64)
    nodes = 40.0 + 10.0 * torch.randn(3, 3, 9, dtype=F64)
    nodes[:, 2] = 3.0 + nodes[:, 2].abs() / 10.0
    brush = DynamicBrush()
    f = lambda b, x: _flat(brush.footprints(b.dense(x))[0])  # noqa: E731
    cpu = f(batch, nodes)
    gpu_batch = OrderBatch.build([3, 5, 8], 50, dtype=F64, device="cuda")
    gpu = f(gpu_batch, nodes.cuda())
    assert torch.allclose(gpu.cpu(), cpu, atol=1e-9, rtol=0)
    jac = torch.func.jacfwd(lambda x: f(gpu_batch, x))(nodes.cuda())
    assert torch.allclose(jac.cpu(), torch.func.jacfwd(lambda x: f(batch, x))(nodes), atol=1e-8)


def test_a_new_brush_is_one_registration(monkeypatch):
    """A third brush: its config, its class and add_brush; nothing else changes."""
    from dataclasses import dataclass

    from hydra.core.config_store import ConfigStore

    import torchcalli as tc
    from torchcalli.brush import BRUSHES, add_brush
    from torchcalli.config import to_app_config
    from torchcalli.jobs import store_configs

    @dataclass
    class FatConfig:
        kind: str = "fat"
        radius_mm: float = 3.0

        def check(self) -> None:
            if self.radius_mm <= 0:
                raise TorchcalliError("fat brush radius_mm must be > 0")

    class FatBrush(SimpleBrush):  # a disc of fixed radius wherever the brush presses
        kind = "fat"

        def __init__(self, config: FatConfig) -> None:
            config.check()
            super().__init__(SimpleBrushConfig(radius_slope=0.0, radius_intercept=config.radius_mm))

    monkeypatch.setitem(BRUSHES, "fat", BRUSHES.get("fat"))  # undone after the test
    add_brush("fat", FatConfig, FatBrush)
    assert isinstance(build_brush({"kind": "fat", "radius_mm": 2.0}), FatBrush)
    assert isinstance(to_app_config({"brush": {"kind": "fat"}}).brush, FatConfig)
    store_configs()
    assert ConfigStore.instance().repo["brush"]["fat_schema.yaml"].node.radius_mm == 3.0
    t = torch.linspace(0, 1, 20, dtype=torch.float64)
    stroke = torch.stack((30 + 40 * t, 60 + 0 * t, 2 + 0 * t), 1)
    fat = tc.simulate([stroke], FatConfig(radius_mm=4.0)).sum()
    thin = tc.simulate([stroke], FatConfig(radius_mm=1.0)).sum()
    assert fat > 2 * thin > 0
    # and the optimiser writes with it (its Jacobian through torch.func: no
    # footprint_tangents of its own)
    from torchcalli.config import AppConfig, CanvasConfig, OptimizeConfig
    from torchcalli.lm import LMConfig

    cfg = AppConfig(
        device="cpu",
        tensorboard=False,
        brush=FatConfig(radius_mm=2.0),
        canvas=CanvasConfig(pixels=64, eval_pixels=96),
        optimize=OptimizeConfig(orders=[3], samples=20, draw_samples=40),
        solver=LMConfig(max_iters=6),
    )
    iou = tc.optimize_character("一", cfg).metrics["iou"]
    assert iou["optimized"] > iou["initial"]
    with pytest.raises(TorchcalliError, match="use brush=dynamic or brush=fat or brush=simple"):
        to_app_config({"brush": {"kind": "round"}})
