"""The Gaussian-splat rasteriser: gradients, fast path against the dense reference, geometry."""

from __future__ import annotations

import itertools
import math
from dataclasses import replace

import pytest
import torch
from omegaconf import OmegaConf

from tests.reference import rasterize_dense
from torchcalli.canvas import Canvas
from torchcalli.errors import TorchcalliError
from torchcalli.footprint import DISC, TEARDROP, Footprint
from torchcalli.render import (
    SPLAT_PARAMS,
    SplatConfig,
    as_splat_config,
    footprint_splats,
    params_splats,
    rasterize,
    rasterize_jacobian,
    render_footprint,
    splat_params,
)
from torchcalli.render import windows as render_windows

F64 = torch.float64
SHAPES = [DISC, TEARDROP]


def marks(b: int, m: int, shape: str, *, span: float, seed: int = 0, dtype=F64) -> Footprint:
    """Random marks inside a box of side ``span`` mm, widths 1.5..3.5 mm, drags 1..4 mm."""
    g = torch.Generator().manual_seed(seed)
    root = span * (0.3 + 0.4 * torch.rand(b, m, 2, generator=g, dtype=dtype))
    angle = 2 * math.pi * torch.rand(b, m, generator=g, dtype=dtype)
    direction = torch.stack((angle.cos(), angle.sin()), dim=-1)
    width = 1.5 + 2.0 * torch.rand(b, m, generator=g, dtype=dtype)
    length = 1.0 + 3.0 * torch.rand(b, m, generator=g, dtype=dtype)
    if shape == DISC:
        length = torch.zeros_like(length)
    return Footprint(shape, root, direction, width, length)


def fields(fp: Footprint) -> list[torch.Tensor]:
    return [fp.root, fp.direction, fp.width, fp.length]


@pytest.mark.parametrize("shape", SHAPES)
def test_gradcheck_every_footprint_parameter(shape):
    # windows cover the whole tiny canvas (cutoff ~ 0): no truncation edge in the check
    cfg = SplatConfig(cutoff=1e-300)
    canvas = Canvas(size_mm=6.0, pixels=6)
    fp = marks(2, 2, shape, span=6.0, seed=1)
    leaves = [t.clone().requires_grad_(True) for t in fields(fp)]

    def ink(root, direction, width, length):
        return render_footprint(Footprint(shape, root, direction, width, length), canvas, cfg)

    assert torch.autograd.gradcheck(ink, leaves, eps=1e-6, atol=1e-6, rtol=1e-4)


@pytest.mark.parametrize("shape", SHAPES)
def test_fast_equals_dense_forward_and_backward(shape):
    canvas = Canvas(size_mm=24.0, pixels=24)
    fp = marks(3, 7, shape, span=24.0, seed=2)
    weights = torch.rand(3, 24, 24, generator=torch.Generator().manual_seed(3), dtype=F64)
    grads = []
    images = []
    for rasteriser in (rasterize, rasterize_dense):
        leaves = [t.clone().requires_grad_(True) for t in fields(fp)]
        img = rasteriser(footprint_splats(Footprint(shape, *leaves)), canvas)
        (img * weights).sum().backward()
        images.append(img.detach())
        grads.append([t.grad for t in leaves])
    assert images[0].max() > 0.9  # the marks do paint
    torch.testing.assert_close(images[0], images[1], rtol=0, atol=1e-12)
    for fast, dense in zip(*grads, strict=True):
        torch.testing.assert_close(fast, dense, rtol=1e-10, atol=1e-10)


def test_splat_parameter_jacobian_matches_autograd():
    canvas = Canvas(size_mm=16.0, pixels=16)
    fp = marks(2, 3, TEARDROP, span=16.0, seed=4)
    cfg = SplatConfig()
    params = splat_params(footprint_splats(fp, cfg))  # (B, G, 7)
    b, g, _ = params.shape
    eye = torch.eye(g * SPLAT_PARAMS, dtype=F64).reshape(g, SPLAT_PARAMS, g * SPLAT_PARAMS)
    tangents = eye.unsqueeze(0).expand(b, -1, -1, -1)  # d params / d params
    ink, jac = rasterize_jacobian(params_splats(params), tangents, cfg.teardrop_splats, canvas, cfg)

    def dense(p):
        return rasterize_dense(params_splats(p), canvas, cfg).reshape(b, -1)

    ref = torch.autograd.functional.jacobian(dense, params)  # (B, HW, B, G, 7)
    ref = torch.stack([ref[i, :, i].reshape(-1, g * SPLAT_PARAMS) for i in range(b)])
    torch.testing.assert_close(
        ink, rasterize(params_splats(params), canvas, cfg), atol=1e-12, rtol=0
    )
    torch.testing.assert_close(jac, ref, atol=1e-10, rtol=1e-9)


@pytest.mark.parametrize("shape", SHAPES)
def test_batch_equals_loop(shape):
    canvas = Canvas(size_mm=30.0, pixels=30)
    fp = marks(4, 5, shape, span=30.0, seed=5)
    batch = render_footprint(fp, canvas)
    for i in range(4):
        one = Footprint(shape, *(t[i : i + 1] for t in fields(fp)))
        torch.testing.assert_close(
            batch[i : i + 1], render_footprint(one, canvas), atol=1e-12, rtol=0
        )


def _padded_area(counts: list[int], ends: list[int]) -> int:
    """``counts[s]`` rows of side s in runs up to the sides ``ends``, each at its end's."""
    return sum(sum(counts[a + 1 : b + 1]) * b**2 for a, b in itertools.pairwise([0, *ends]))


def test_cheapest_runs_are_the_least_padded_area():
    from torchcalli.render.windows import _cheapest_runs

    g = torch.Generator().manual_seed(11)
    for _ in range(200):
        counts = [0] * 20
        for side in torch.randperm(19, generator=g)[: int(torch.randint(1, 9, (1,), generator=g))]:
            counts[int(side) + 1] = int(torch.randint(1, 40, (1,), generator=g))
        runs = int(torch.randint(1, 5, (1,), generator=g))
        sides = [s for s, c in enumerate(counts) if c]
        ends = _cheapest_runs(counts, runs)
        assert 1 <= len(ends) <= runs and ends == sorted(set(ends)) and ends[-1] == sides[-1]
        assert set(ends) <= set(sides)
        best = min(
            _padded_area(counts, [*c, sides[-1]])
            for k in range(runs)
            for c in itertools.combinations(sides[:-1], k)
        )
        assert _padded_area(counts, ends) == best


@pytest.mark.parametrize("shape", SHAPES)
def test_windows_in_sizes_equal_one_window_size(shape, monkeypatch):
    # marks 0.5 to 12 mm wide: many window sizes, cut into runs of like size
    canvas = Canvas(size_mm=64.0, pixels=64)
    fp = marks(4, 300, shape, span=64.0, seed=12)
    g = torch.Generator().manual_seed(13)
    fp = replace(fp, width=0.5 + 11.5 * torch.rand(4, 300, generator=g, dtype=F64) ** 3)
    cfg = SplatConfig()
    splats = footprint_splats(fp, cfg)
    k = splats.amplitude.shape[1] // 300
    tangents = torch.randn(splats.amplitude.shape + (SPLAT_PARAMS, 5), generator=g, dtype=F64)

    def images():  # ink, (ink, J) and compact (J, pixels)
        ink_j, jac = rasterize_jacobian(splats, tangents, k, canvas, cfg)
        _, jac_c, pixels = rasterize_jacobian(splats, tangents, k, canvas, cfg, compact=True)
        return rasterize(splats, canvas, cfg), ink_j, jac, jac_c, pixels

    assert render_windows.group_count(4 * 300) > 1
    ink, ink_j, jac, jac_c, pixels_c = images()
    monkeypatch.setattr(render_windows, "SIZE_GROUPS", 1)
    one_ink, _, one_jac, _, one_pixels = images()
    for grouped in (ink, ink_j):
        torch.testing.assert_close(grouped, one_ink, atol=1e-12, rtol=0)
    torch.testing.assert_close(jac, one_jac, atol=1e-10, rtol=0)
    # the compact rows: the grouped windows are smaller, so they cover fewer pixels
    assert pixels_c.shape[1] < one_pixels.shape[1]
    spread = torch.zeros_like(one_jac)
    for b in range(4):
        on = pixels_c[b] < 64 * 64
        spread[b, pixels_c[b][on]] = jac_c[b][on]
    torch.testing.assert_close(spread, one_jac, atol=1e-10, rtol=0)


@pytest.mark.parametrize("cutoff", [1e-4, 1e-2])
def test_window_truncation_error_is_bounded(cutoff):
    cfg = SplatConfig(cutoff=cutoff)
    canvas = Canvas(size_mm=32.0, pixels=64)
    fp = marks(2, 12, TEARDROP, span=32.0, seed=6)
    splats = footprint_splats(fp, cfg)
    fast = rasterize(splats, canvas, cfg)
    full = rasterize_dense(splats, canvas, cfg, truncate=False)
    gap = full - fast
    # every dropped tail is below the cutoff: 0 <= ink gap <= density gap <= G cutoff
    assert gap.min() >= -1e-12
    assert gap.max() <= splats.amplitude.shape[1] * cutoff
    assert gap.max() > 0  # the windows do truncate


@pytest.mark.parametrize("diameter", [4.0, 8.0, 16.0])
def test_disc_paints_its_area(diameter):
    canvas = Canvas(size_mm=32.0, pixels=256)
    centre = torch.tensor([[[15.9, 16.3]]], dtype=F64)
    fp = Footprint(
        DISC,
        centre,
        torch.tensor([[[1.0, 0.0]]], dtype=F64),
        torch.tensor([[diameter]], dtype=F64),
        torch.zeros(1, 1, dtype=F64),
    )
    area = (render_footprint(fp, canvas) > 0.5).sum().item() * canvas.mm_per_px**2
    assert area == pytest.approx(math.pi * diameter**2 / 4, rel=0.03)


def straight_run(width: float, drag: float, step: float) -> Footprint:
    """Teardrops every ``step`` mm along y = 20 mm from x = 4 to 36 mm, tips trailing (-x)."""
    x = torch.arange(4.0, 36.0, step, dtype=F64)
    m = len(x)
    root = torch.stack((x, torch.full_like(x, 20.0)), dim=-1)[None]
    direction = torch.tensor([-1.0, 0.0], dtype=F64).expand(1, m, 2)
    return Footprint(
        TEARDROP,
        root,
        direction,
        torch.full((1, m), width, dtype=F64),
        torch.full((1, m), drag, dtype=F64),
    )


@pytest.mark.parametrize("width, drag", [(3.0, 2.5), (5.6, 4.35), (8.0, 6.0)])
@pytest.mark.parametrize("step, low, high", [(1.0, 0.95, 1.05), (0.3, 0.97, 1.10)])
def test_dense_run_of_teardrops_paints_a_band_of_width_w(width, drag, step, low, high):
    canvas = Canvas(size_mm=40.0, pixels=400)
    ink = render_footprint(straight_run(width, drag, step), canvas)[0]
    band = (ink[:, 200] > 0.5).sum().item() * canvas.mm_per_px  # across the run at x = 20 mm
    assert low * width <= band <= high * width
    # solid inside: no gaps between the marks along the centre line
    assert ink[200, 100:300].min() > 0.99


def test_single_teardrop_matches_its_outline():
    canvas = Canvas(size_mm=20.0, pixels=400)
    w, d = 5.6, 4.35
    root = torch.tensor([8.0, 10.0], dtype=F64)
    angle = 0.4
    direction = torch.tensor([math.cos(angle), math.sin(angle)], dtype=F64)
    fp = Footprint(
        TEARDROP,
        root[None, None],
        direction[None, None],
        torch.tensor([[w]], dtype=F64),
        torch.tensor([[d]], dtype=F64),
    )
    painted = render_footprint(fp, canvas)[0] > 0.5
    # the outline, independently: flat end at the root, parabola h(s) = (w/2) sqrt(1 - s/d)
    rel = canvas.pixel_centers(dtype=F64) - root
    s = rel @ direction
    across = rel @ torch.stack((-direction[1], direction[0]))
    inside = (s >= 0) & (s <= d) & (across.abs() <= (w / 2) * torch.sqrt((1 - s / d).clamp(min=0)))
    iou = (painted & inside).sum() / (painted | inside).sum()
    assert iou > 0.78
    assert painted.sum() / inside.sum() == pytest.approx(1.0, abs=0.12)


@pytest.mark.parametrize("shape", SHAPES)
def test_zero_width_paints_nothing_with_zero_gradient(shape):
    canvas = Canvas(size_mm=16.0, pixels=16)
    fp = marks(1, 3, shape, span=16.0, seed=7)
    width = fp.width.clone()
    width[0, 0] = 0.0
    width[0, 1] = -1.0  # lifted: a width <= 0 paints nothing
    leaves = [fp.root, fp.direction, width, fp.length]
    leaves = [t.clone().requires_grad_(True) for t in leaves]
    nothing = [t[:, :2] for t in leaves]
    assert render_footprint(Footprint(shape, *nothing), canvas).abs().max() == 0
    img = render_footprint(Footprint(shape, *leaves), canvas)
    # a disc ignores direction and length: their gradient is materialised as zeros
    grads = torch.autograd.grad(img.sum(), leaves, allow_unused=True, materialize_grads=True)
    for g in grads:
        assert torch.isfinite(g).all()
        assert g[:, :2].abs().max() == 0  # the two empty marks
    assert grads[0][:, 2].abs().max() > 0  # the painted mark does move the ink


def test_config_from_mapping_and_errors():
    assert as_splat_config(None) == SplatConfig()
    assert as_splat_config(OmegaConf.create({"sharpness": 3.0})).sharpness == 3.0
    with pytest.raises(TorchcalliError, match="bad splat config: Key .sharpnes. not in"):
        as_splat_config({"sharpnes": 3.0})
    with pytest.raises(TorchcalliError, match="teardrop_splats"):
        as_splat_config(SplatConfig(teardrop_splats=1))
    with pytest.raises(TorchcalliError, match="blur_mm"):
        as_splat_config(SplatConfig(blur_mm=0.0))


def test_bad_footprints_are_user_errors():
    canvas = Canvas(size_mm=8.0, pixels=8)
    fp = marks(1, 2, TEARDROP, span=8.0)
    with pytest.raises(TorchcalliError, match="shape must be"):
        render_footprint(Footprint("blob", *fields(fp)), canvas)
    with pytest.raises(TorchcalliError, match=r"width must be \(B, M\)"):
        render_footprint(Footprint(TEARDROP, fp.root, fp.direction, fp.width[0], fp.length), canvas)
    nan_root = fp.root.clone()
    nan_root[0, 0, 0] = math.nan
    with pytest.raises(TorchcalliError, match="NaN"):
        render_footprint(Footprint(TEARDROP, nan_root, fp.direction, fp.width, fp.length), canvas)
    with pytest.raises(TorchcalliError, match="canvas"):
        render_footprint(fp, "128")


@pytest.mark.gpu
@pytest.mark.parametrize("shape", SHAPES)
def test_fast_equals_dense_on_cuda(shape):
    canvas = Canvas(size_mm=40.0, pixels=64)
    fp = marks(3, 20, shape, span=40.0, seed=8)
    cuda = Footprint(shape, *(t.cuda() for t in fields(fp)))
    fast = rasterize(footprint_splats(cuda), canvas)
    torch.testing.assert_close(
        fast, rasterize_dense(footprint_splats(cuda), canvas), atol=1e-10, rtol=0
    )
    torch.testing.assert_close(fast.cpu(), render_footprint(fp, canvas), atol=1e-10, rtol=0)
