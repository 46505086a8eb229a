"""The twin's paper effect: capillary spread of the ink (Washburn) and the fibre grain."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from omegaconf import OmegaConf

from torchcalli.errors import TorchcalliError
from torchcalli.twin import paper
from torchcalli.twin.paper import SheetConfig, apply, grain_texture, spread_mm
from torchcalli.twin.raster import Raster

# 30 mm on 256 fine px: 0.117 mm/px, the default twin's fine pitch (120 mm, 512 x 2)
RASTER = Raster(size_mm=30.0, pixels=128, supersample=2)
COL = 128  # a column through the middle of the bar, far from its ends


def bar(rows=(110, 146), cols=(40, 216), level=0.8) -> np.ndarray:
    """A horizontal bar of ink, ~4.2 mm wide and ~20 mm long, sharp edges."""
    ink = RASTER.zeros()
    ink[rows[0] : rows[1], cols[0] : cols[1]] = level
    return ink


def dwell_of(ink: np.ndarray, t: float) -> np.ndarray:
    return np.where(ink > 0, t, 0.0)


def no_grain(**kw) -> SheetConfig:
    return SheetConfig(enabled=True, grain_strength=0.0, **kw)


def profile_var_mm2(p: np.ndarray) -> float:
    """Variance (mm^2) of a 1D ink profile across the bar, the ink as weight."""
    y = (np.arange(p.size) + 0.5) * RASTER.mm_per_px
    m = (p * y).sum() / p.sum()
    return float(((y - m) ** 2 * p).sum() / p.sum())


def edge_gradient(p: np.ndarray) -> float:
    """Steepest step of the profile, darkness per mm."""
    return float(np.abs(np.diff(p)).max() / RASTER.mm_per_px)


def test_disabled_is_identity():
    ink = bar()
    rng = np.random.default_rng(0)
    out = apply(ink, dwell_of(ink, 0.2), RASTER, SheetConfig(), rng)
    assert out is ink
    np.testing.assert_array_equal(out, bar())
    assert rng.random() == np.random.default_rng(0).random()  # nothing drawn


def test_spread_widens_the_stroke_and_softens_its_edges():
    ink = bar()
    out = apply(ink, dwell_of(ink, 0.2), RASTER, no_grain(), np.random.default_rng(0))
    assert profile_var_mm2(out[:, COL]) > profile_var_mm2(ink[:, COL])
    # half the ink stays where it was laid, so the step keeps half its height
    assert edge_gradient(out[:, COL]) < 0.7 * edge_gradient(ink[:, COL])
    wicked = apply(ink, dwell_of(ink, 0.2), RASTER, no_grain(carried=1.0), None)
    assert edge_gradient(wicked[:, COL]) < 0.4 * edge_gradient(ink[:, COL])
    outside = ink == 0
    assert out[outside].sum() > 0.01 * ink.sum()  # ~2.5 %: the carried half bleeds out
    assert out.min() >= 0 and out.max() <= 1


def test_longer_dwell_spreads_further():
    ink = bar()
    cfg = no_grain()
    short = apply(ink, dwell_of(ink, 0.1), RASTER, cfg, np.random.default_rng(0))
    long = apply(ink, dwell_of(ink, 1.0), RASTER, cfg, np.random.default_rng(0))
    v0 = profile_var_mm2(ink[:, COL])
    assert profile_var_mm2(long[:, COL]) - v0 > 3 * (profile_var_mm2(short[:, COL]) - v0)
    assert edge_gradient(long[:, COL]) < edge_gradient(short[:, COL])

    # one stroke, the brush slower on its right half: the same ink, two dwell levels
    dwell = dwell_of(ink, 0.1)
    dwell[:, COL:] = np.where(ink[:, COL:] > 0, 1.0, 0.0)
    both = apply(ink, dwell, RASTER, cfg, np.random.default_rng(0))
    left, right = both[:, 60], both[:, 200]
    assert profile_var_mm2(right) > profile_var_mm2(left) + 0.1
    np.testing.assert_allclose(left, short[:, 60], atol=1e-12)
    np.testing.assert_allclose(right, long[:, 200], atol=1e-12)


@pytest.mark.parametrize("t, carried", [(0.2, 0.5), (1.0, 1.0), (0.05, 0.3)])
def test_added_variance_is_washburn(t, carried):
    """Convolution adds variances: the profile's variance grows by carried * sigma^2,
    sigma^2 = min_spread^2 + k^2 t (Washburn: length^2 ~ t)."""
    ink = bar()
    cfg = no_grain(carried=carried)
    out = apply(ink, dwell_of(ink, t), RASTER, cfg, np.random.default_rng(0))
    sigma = float(spread_mm(np.array(t), cfg))
    assert sigma == pytest.approx(np.sqrt(0.05**2 + 0.6**2 * t))
    added = profile_var_mm2(out[:, COL]) - profile_var_mm2(ink[:, COL])
    assert added == pytest.approx(carried * sigma**2, rel=0.02)


def test_default_bleed_is_a_few_tenths_of_a_mm_at_20_mm_s():
    # a ~4 mm footprint at 20 mm/s keeps the brush 0.2 s over each point
    sigma = float(spread_mm(np.array(4.0 / 20.0), SheetConfig()))
    assert 0.1 < sigma < 0.5
    assert float(spread_mm(np.array(1e6), SheetConfig())) == SheetConfig().max_spread_mm


def test_ink_is_conserved():
    ink = bar()
    ink[60:80, 60:200] = 0.3
    dwell = dwell_of(ink, 0.3)
    dwell[60:80] *= 4.0
    out = apply(ink, dwell, RASTER, no_grain(), np.random.default_rng(0))
    assert out.sum() == pytest.approx(ink.sum(), rel=1e-9)
    grained = apply(ink, dwell, RASTER, SheetConfig(enabled=True), np.random.default_rng(0))
    assert grained.sum() == pytest.approx(ink.sum(), rel=0.05)


def test_mixed_spreads_are_per_pixel():
    """Two strokes of different dwell in one image spread as each does alone:
    the blur stack scatters each pixel's ink by its own spread."""
    a, b = bar(rows=(40, 70)), bar(rows=(170, 200), level=0.5)
    cfg = no_grain()
    rng = np.random.default_rng(0)
    both = apply(a + b, dwell_of(a, 0.1) + dwell_of(b, 1.5), RASTER, cfg, rng)
    alone = apply(a, dwell_of(a, 0.1), RASTER, cfg, rng) + apply(
        b, dwell_of(b, 1.5), RASTER, cfg, rng
    )
    np.testing.assert_allclose(both, alone, atol=1e-12)


def test_grain_changes_the_texture_reproducibly():
    ink = bar(level=0.5)
    dwell = dwell_of(ink, 0.2)
    cfg = SheetConfig(enabled=True)
    plain = apply(ink, dwell, RASTER, no_grain(), np.random.default_rng(0))
    a = apply(ink, dwell, RASTER, cfg, np.random.default_rng(7))
    b = apply(ink, dwell, RASTER, cfg, np.random.default_rng(7))
    c = apply(ink, dwell, RASTER, cfg, np.random.default_rng(8))
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 0.05
    core = (slice(116, 140), slice(50, 206))
    assert plain[core].std() < 1e-3
    assert a[core].std() > 0.02  # mottled
    assert a.min() >= 0 and a.max() <= 1

    # a texture drawn once for the sheet gives every stroke the same paper
    tex = grain_texture(RASTER, cfg, np.random.default_rng(7))
    np.testing.assert_array_equal(apply(ink, dwell, RASTER, cfg, None, texture=tex), a)


def test_grain_texture_is_fibrous():
    cfg = SheetConfig(enabled=True)
    tex = grain_texture(RASTER, cfg, np.random.default_rng(0))
    assert tex.shape == RASTER.shape
    assert abs(tex.mean()) < 1e-9 and tex.std() == pytest.approx(1.0)

    def corr(t, lag_px):
        return float(np.mean(t[:, :-lag_px] * t[:, lag_px:]))

    lag = round(0.5 / RASTER.mm_per_px)  # 0.5 mm
    short = grain_texture(RASTER, SheetConfig(fibre_length_mm=0.3), np.random.default_rng(0))
    long = grain_texture(RASTER, SheetConfig(fibre_length_mm=3.0), np.random.default_rng(0))
    assert corr(long, lag) > corr(short, lag) + 0.1  # longer fibres, longer streaks


def test_saturated_ink_stays_in_range():
    ink = bar(level=1.0)
    out = apply(
        ink, dwell_of(ink, 5.0), RASTER, SheetConfig(enabled=True), np.random.default_rng(0)
    )
    assert out.min() >= 0 and out.max() <= 1


def test_structured_config():
    cfg = OmegaConf.to_object(OmegaConf.structured(SheetConfig))
    assert cfg == SheetConfig()
    assert all(f.type in ("bool", "float", "int") for f in dataclasses.fields(SheetConfig))


@pytest.mark.parametrize(
    "field, value",
    [
        ("wicking_mm_per_sqrt_s", -0.1),
        ("min_spread_mm", 2.0),  # above max_spread_mm
        ("max_spread_mm", 0.0),
        ("carried", 1.5),
        ("dwell_smoothing_mm", float("nan")),
        ("grain_strength", -1.0),
        ("fibre_length_mm", 0.0),
        ("fibre_width_mm", 5.0),  # wider than long
        ("fibre_density_per_mm2", 1e4),
        ("enabled", "yes"),
    ],
)
def test_bad_settings(field, value):
    ink = bar()
    cfg = dataclasses.replace(SheetConfig(enabled=True), **{field: value})
    with pytest.raises(TorchcalliError, match=rf"^twin\.paper\.{field} = .* use ") as exc:
        apply(ink, dwell_of(ink, 0.2), RASTER, cfg, None)
    assert "\n" not in str(exc.value)


def test_bad_images():
    ink = bar()
    with pytest.raises(TorchcalliError, match="twin.paper: dwell has shape"):
        apply(ink, np.zeros((10, 10)), RASTER, SheetConfig(enabled=True), None)
    with pytest.raises(TorchcalliError, match="twin.paper: texture has shape"):
        apply(ink, ink, RASTER, SheetConfig(enabled=True), None, texture=np.zeros(3))
    paper.validate(SheetConfig())
