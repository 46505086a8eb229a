"""The paper effect of the twin: wet ink wicks into the paper, through its fibres.

Xuan paper is unsized: the water of the ink is drawn into the fibre network by
capillarity and carries part of the pigment with it, so a written line bleeds
past the brush's mark, further where the brush stood longer. Two parts:

1. Spread. Capillary penetration follows Washburn's law, l^2 = (gamma r cos(theta)
   / 2 mu) t (Washburn 1921, Phys. Rev. 17: 273), the same l^2 ~ t as a diffusion
   front (variance 2 D t). So each wet pixel's mobile ink is spread by a Gaussian of
   variance ``sigma^2 = min_spread_mm^2 + wicking_mm_per_sqrt_s^2 * t`` (variances
   add: the sheet's floor blur, then the wicking), ``t`` the brush's dwell there,
   capped at ``max_spread_mm`` (the water runs out and the ink dries).
   ``carried`` of the laid ink moves; the rest stays where the hairs left it (the
   pigment that the fibres under the brush filter out at once: the dark core and
   the pale halo of a stroke on Xuan paper).
2. Grain. The sheet takes ink unevenly: absorption follows the local amount of
   fibre. The fibre texture is a random felt of elongated fibres (``fibre_length_mm``
   long, ``fibre_width_mm`` wide, random orientations: handmade sheets are felted,
   with no machine direction); it scales the ink's optical density (Beer-Lambert:
   darkness = 1 - exp(-OD), OD proportional to the pigment held), so mid-tones, the
   halo, show the grain and saturated black hides it.

The spatially varying spread is exact in mass: each pixel's ink is split between
two neighbouring levels of a small stack of Gaussian blurs, linearly in variance
(the mixture then has exactly the pixel's variance), and every blur conserves
its input (scatter, not gather: the ink at the edge of a stroke spreads out of it
at the stroke's own spread, though the paper beyond had no dwell).

All images are float64 (H, W) on the twin's fine raster (:class:`Raster`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from torchcalli.checks import check_enabled, check_ranges
from torchcalli.errors import TorchcalliError
from torchcalli.twin.raster import Raster

__all__ = ["SheetConfig", "apply", "grain_texture", "spread_mm", "validate"]

#: Ratio of neighbouring sigmas in the blur stack. Mixing two Gaussians whose sigmas
#: differ by 1.5x, linearly in variance, is within a few per cent of the Gaussian of
#: that variance (excess kurtosis < 0.1), well below what a scan can tell apart.
_LEVEL_RATIO = 1.5
#: Fibre orientations the felt is drawn with (every 22.5 degrees, with a random
#: offset): finer bins would not be told apart at fibre widths near a pixel.
_FIBRE_ANGLES = 8


@dataclass
class SheetConfig:
    """The paper: capillary spread of the wet ink and the fibre grain.

    The defaults are a believable small bleed on Xuan paper: a stroke written at
    20 mm/s with a ~4 mm footprint keeps the brush over each point ~0.2 s, so the
    mobile ink spreads by sigma = sqrt(0.05^2 + 0.6^2 * 0.2) = 0.27 mm; a 1 s pause
    at a stroke's start spreads 0.6 mm.

    Attributes:
        enabled: apply the effect; off, :func:`apply` returns the ink unchanged.
        wicking_mm_per_sqrt_s: Washburn coefficient k, mm / sqrt(s): the spread's
            variance grows by k^2 per second of dwell. [0, 10]
        min_spread_mm: spread (Gaussian sigma, mm) of ink laid with no dwell: the
            sheet's floor of lateral wicking. [0, max_spread_mm]
        max_spread_mm: spread at which the wicking stops (the water is used up and
            the ink dries), mm. (0, 10]
        carried: fraction of the laid ink that the water carries along; the rest
            stays where the brush put it. [0, 1]
        dwell_smoothing_mm: sigma, mm, of the smoothing of the dwell image inside the
            wet area: the water evens out over the wet paper. [0, 5]
        grain_strength: relative standard deviation of the sheet's absorption (of the
            ink's optical density). 0 = a uniform sheet. [0, 1]
        fibre_length_mm: length of the paper's fibres, mm (bark fibres of Xuan
            paper: a few mm). (0, 20]
        fibre_width_mm: width of a fibre's imprint, mm (drawn no finer than half a
            pixel of the raster). (0, fibre_length_mm]
        fibre_density_per_mm2: fibres centred in each mm^2 of the sheet. (0, 100]
    """

    enabled: bool = False
    wicking_mm_per_sqrt_s: float = 0.6
    min_spread_mm: float = 0.05
    max_spread_mm: float = 1.5
    carried: float = 0.5
    dwell_smoothing_mm: float = 0.3
    grain_strength: float = 0.2
    fibre_length_mm: float = 2.0
    fibre_width_mm: float = 0.05
    fibre_density_per_mm2: float = 20.0

    def check(self) -> None:
        """Raise a one-line :class:`TorchcalliError` for a setting out of its range."""
        validate(self)


def validate(cfg: SheetConfig) -> None:
    """Raise a one-line :class:`TorchcalliError` naming ``twin.paper.<field>`` if a
    setting is out of its range (see :class:`SheetConfig`)."""
    check_enabled("twin.paper", cfg)
    check_ranges(
        "twin.paper",
        cfg,
        {
            "wicking_mm_per_sqrt_s": (0.0, 10.0, True, True, "mm/sqrt(s)"),
            "max_spread_mm": (0.0, 10.0, False, True, "mm"),
            "min_spread_mm": (0.0, lambda c: c.max_spread_mm, True, True, "mm"),
            "carried": (0.0, 1.0, True, True),
            "dwell_smoothing_mm": (0.0, 5.0, True, True, "mm"),
            "grain_strength": (0.0, 1.0, True, True),
            "fibre_length_mm": (0.0, 20.0, False, True, "mm"),
            "fibre_width_mm": (0.0, lambda c: c.fibre_length_mm, False, True, "mm"),
            "fibre_density_per_mm2": (0.0, 100.0, False, True, "per mm^2"),
        },
    )


def spread_mm(dwell: np.ndarray, cfg: SheetConfig) -> np.ndarray:
    """Spread (Gaussian sigma) of the mobile ink after a dwell, Washburn's law.

    Args:
        dwell: (...) s, how long the brush covered the point.
        cfg: the paper.

    Returns:
        (...) mm: ``min(sqrt(min_spread^2 + k^2 * dwell), max_spread)``.
    """
    var = cfg.min_spread_mm**2 + cfg.wicking_mm_per_sqrt_s**2 * np.maximum(dwell, 0.0)
    return np.minimum(np.sqrt(var), cfg.max_spread_mm)


def _blur(image: np.ndarray, sigma_px: float) -> np.ndarray:
    """Gaussian blur of radius 4 sigma; ink past the image edge is lost (it left the box)."""
    if sigma_px < 1e-3:
        return image.copy()
    k = 2 * math.ceil(4.0 * sigma_px) + 1
    return cv2.GaussianBlur(
        image, (k, k), sigma_px, sigmaY=sigma_px, borderType=cv2.BORDER_CONSTANT
    )


def _smoothed_dwell(dwell: np.ndarray, sigma_px: float) -> np.ndarray:
    """Normalised convolution of the dwell over the wet area (dwell > 0): the water
    evens out inside the wet paper, and the dry paper around it does not dilute it."""
    if sigma_px < 1e-3:
        return dwell
    wet = (dwell > 0).astype(np.float64)
    num = _blur(dwell, sigma_px)
    den = _blur(wet, sigma_px)
    return np.where(den > 1e-6, num / np.maximum(den, 1e-6), 0.0)


def _spread(ink: np.ndarray, sigma_px: np.ndarray) -> np.ndarray:
    """Scatter each pixel's ink by its own Gaussian of sigma ``sigma_px`` (H, W) px.

    The sigmas present are covered by levels in the ratio ``_LEVEL_RATIO``; a pixel's
    ink goes to its two neighbouring levels with weights linear in variance, so its
    spread has exactly its variance and the total is conserved.
    """
    wet = ink > 0
    lo, hi = float(sigma_px[wet].min()), float(sigma_px[wet].max())
    if hi <= max(lo, 1e-3) * (1 + 1e-9):  # one spread for the whole stroke
        return _blur(ink, hi)
    lo = max(lo, 1e-3)
    n = math.ceil(math.log(hi / lo) / math.log(_LEVEL_RATIO)) + 1
    levels = np.geomspace(lo, hi, n)
    var_levels = levels**2
    var = np.clip(sigma_px**2, var_levels[0], var_levels[-1])
    out = np.zeros_like(ink)
    for k, s in enumerate(levels):
        w = np.interp(var, var_levels, np.eye(n)[k])  # hat function: partition of unity
        part = w * ink
        if part.any():
            out += _blur(part, float(s))
    return out


def grain_texture(raster: Raster, cfg: SheetConfig, rng: np.random.Generator) -> np.ndarray:
    """The sheet's fibre felt: zero mean, unit standard deviation, (H, W) on ``raster``.

    Fibres are centred at a Poisson process of ``fibre_density_per_mm2`` (drawn on a
    border one fibre wide around the box too, so the box's edges are as fibrous as
    its middle), each an elongated Gaussian, ``fibre_length_mm / 4`` sigma along it
    (+-2 sigma span the fibre) and ``fibre_width_mm / 2`` across, at one of
    ``_FIBRE_ANGLES`` orientations offset by a random angle. Call it once per sheet
    and pass the result to :func:`apply` as ``texture``, so that every stroke of a
    character falls on the same paper.

    Args:
        raster: the twin's fine raster.
        cfg: the paper (its fibre settings).
        rng: draws the fibres.

    Returns:
        (H, W) float64, dimensionless.
    """
    validate(cfg)
    mpp = raster.mm_per_px
    s_along = cfg.fibre_length_mm / 4.0 / mpp
    s_across = max(cfg.fibre_width_mm / 2.0 / mpp, 0.5)
    r = math.ceil(3.0 * s_along)
    side = raster.side + 2 * r
    count = int(rng.poisson(cfg.fibre_density_per_mm2 * (side * mpp) ** 2))
    centres = rng.integers(0, side, size=(count, 2))
    bins = rng.integers(0, _FIBRE_ANGLES, size=count)
    offset = rng.uniform(0.0, math.pi / _FIBRE_ANGLES)
    yy, xx = np.mgrid[-r : r + 1, -r : r + 1].astype(np.float64)
    felt = np.zeros((raster.side, raster.side))
    for b in range(_FIBRE_ANGLES):
        theta = offset + b * math.pi / _FIBRE_ANGLES
        along = xx * math.cos(theta) + yy * math.sin(theta)
        across = -xx * math.sin(theta) + yy * math.cos(theta)
        kernel = np.exp(-0.5 * ((along / s_along) ** 2 + (across / s_across) ** 2))
        impulses = np.zeros((side, side))
        c = centres[bins == b]
        np.add.at(impulses, (c[:, 1], c[:, 0]), 1.0)
        # filter2D correlates; the kernel is symmetric under 180 degrees, so that is convolution
        full = cv2.filter2D(impulses, -1, kernel, borderType=cv2.BORDER_CONSTANT)
        felt += full[r:-r, r:-r]
    std = felt.std()
    return (felt - felt.mean()) / std if std > 0 else np.zeros_like(felt)


def apply(
    ink: np.ndarray,
    dwell: np.ndarray,
    raster: Raster,
    cfg: SheetConfig,
    rng: np.random.Generator,
    texture: np.ndarray | None = None,
) -> np.ndarray:
    """One stroke's ink after it has soaked into the paper.

    Args:
        ink: (H, W) darkness in [0, 1] on ``raster`` (the brush's mark, 1 = full ink).
        dwell: (H, W) s, how long the brush's contact covered each pixel, >= 0.
        raster: the fine raster, (H, W) = ``raster.shape``.
        cfg: the paper; disabled, ``ink`` is returned unchanged.
        rng: draws the fibre grain where ``texture`` is not given (nothing else).
        texture: (H, W) the sheet's :func:`grain_texture`, drawn once per sheet so all
            strokes share it; None draws a new one from ``rng``.

    Returns:
        (H, W) float64 darkness in [0, 1]. Without grain its sum equals the ink's
        (to rounding and the last clip), less what spreads out of the box.
    """
    validate(cfg)
    if not cfg.enabled:
        return ink
    ink = np.asarray(ink, dtype=np.float64)
    dwell = np.asarray(dwell, dtype=np.float64)
    for name, a in (("ink", ink), ("dwell", dwell)):
        if a.shape != raster.shape:
            raise TorchcalliError(
                f"twin.paper: {name} has shape {a.shape}, the raster is {raster.shape}"
            )
        if not np.isfinite(a).all():
            raise TorchcalliError(f"twin.paper: {name} has NaN or infinite values")
    if texture is not None and np.shape(texture) != raster.shape:
        raise TorchcalliError(
            f"twin.paper: texture has shape {np.shape(texture)}, the raster is {raster.shape}"
        )
    ink = np.clip(ink, 0.0, 1.0)
    out = ink
    mpp = raster.mm_per_px
    if cfg.carried > 0 and ink.any():
        # Work on the stroke's box plus the widest spread's reach: strokes are small
        # on the page, and a blur of radius 4 sigma then loses nothing to the crop.
        sig_max = cfg.max_spread_mm / mpp
        margin = math.ceil(4.0 * sig_max) + math.ceil(4.0 * cfg.dwell_smoothing_mm / mpp) + 1
        rows = np.flatnonzero(ink.any(axis=1))
        cols = np.flatnonzero(ink.any(axis=0))
        r0, r1 = max(rows[0] - margin, 0), min(rows[-1] + 1 + margin, ink.shape[0])
        c0, c1 = max(cols[0] - margin, 0), min(cols[-1] + 1 + margin, ink.shape[1])
        crop = ink[r0:r1, c0:c1]
        d = _smoothed_dwell(dwell[r0:r1, c0:c1], cfg.dwell_smoothing_mm / mpp)
        moved = _spread(crop, spread_mm(d, cfg) / mpp)
        out = np.zeros_like(ink)
        out[r0:r1, c0:c1] = (1.0 - cfg.carried) * crop + cfg.carried * moved
    if cfg.grain_strength > 0:
        g = grain_texture(raster, cfg, rng) if texture is None else texture
        # Beer-Lambert: darkness = 1 - exp(-OD); the fibres scale the OD they hold.
        factor = np.maximum(1.0 + cfg.grain_strength * g, 0.0)
        od = -np.log1p(-np.minimum(out, 1.0 - 1e-12))
        out = -np.expm1(-od * factor)
    return np.clip(out, 0.0, 1.0)
