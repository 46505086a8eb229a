"""The scan effect of the twin: the flatbed scanner or camera that turns the page into gray.

In the order light takes: the page lies on the glass a little off (shift, rotation,
scale: the misregistration of the page against the character box), the optics
blur it (a Gaussian point spread function), the sensor maps reflectance to gray
levels (paper white and ink black levels, a tone curve) and adds its noise, and
the file may be JPEG-compressed.

Geometry (:func:`warp_page`), in the paper frame (mm, origin at the box's top-left
corner, +x right, +y down), box centre c = (size_mm / 2, size_mm / 2): the page
point p appears in the scan at

    q = c + scale * R(rotation) (p - c) + shift,
    R(a) = [[cos a, sin a], [-sin a, cos a]],

so a positive ``rotation_deg`` turns the page counter-clockwise *as seen on the
image* (y points down: a point right of the centre moves up the image), ``scale``
> 1 enlarges it about the centre and ``shift_mm`` = (dx, dy) moves it right and
down. Pixel i covers [i, i + 1) mm_per_px, so its centre is at (i + 0.5) mm_per_px.

Tone: with v = 1 - ink the page's relative reflectance (1 paper, 0 full ink),
``gray = ink_black + (paper_white - ink_black) * v ** gamma``: gamma > 1 darkens
the mid-tones, gamma < 1 lightens them. With the neutral settings (no blur, no
noise, gamma 1, levels 255 / 0, no misregistration, no JPEG) the scan is
:func:`torchcalli.imaging.ink_to_gray`'s rule ``round((1 - ink) * 255)`` exactly.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from torchcalli.checks import check_enabled, check_ranges
from torchcalli.errors import TorchcalliError
from torchcalli.imaging import ink_to_gray

__all__ = ["ScanConfig", "apply", "page_matrix", "validate", "warp_page"]


@dataclass
class ScanConfig:
    """The scanner: misregistration, optics, sensor, file.

    The defaults are a believable flatbed scan of a hand-placed sheet: a page ~1 mm
    and ~1 degree off, a slight optical blur, two gray levels of sensor noise,
    paper that scans a little below full white and ink a little above black.

    Attributes:
        enabled: apply the effect; off, :func:`apply` is ``ink_to_gray``'s rule.
        blur_mm: sigma of the optics' Gaussian point spread function, mm. [0, 5]
        noise: sigma of the sensor noise, gray levels (0..255 scale). [0, 64]
        gamma: tone-curve exponent on the reflectance; > 1 darkens mid-tones. [0.2, 5]
        shift_mm: (x, y) displacement of the page content, mm, paper frame (+x right,
            +y down). Each within +-size_mm / 2.
        rotation_deg: rotation of the page content about the box centre, degrees,
            positive counter-clockwise as seen on the image. [-180, 180]
        scale: scale of the page content about the box centre. [0.5, 2]
        paper_white: gray level of bare paper. (ink_black, 255]
        ink_black: gray level of full ink. [0, paper_white)
        jpeg_quality: JPEG quality of the saved file, 1..100; 0 = lossless. [0, 100]
    """

    enabled: bool = False
    blur_mm: float = 0.12
    noise: float = 2.0
    gamma: float = 1.0
    shift_mm: list[float] = field(default_factory=lambda: [0.6, -0.8])
    rotation_deg: float = 0.8
    scale: float = 1.004
    paper_white: float = 242.0
    ink_black: float = 18.0
    jpeg_quality: int = 0

    def check(self, size_mm: float | None = None) -> None:
        """Raise a one-line :class:`TorchcalliError` for a setting out of its range."""
        validate(self, size_mm)


def validate(cfg: ScanConfig, size_mm: float | None = None) -> None:
    """Raise a one-line :class:`TorchcalliError` naming ``twin.scan.<field>`` if a
    setting is out of its range (see :class:`ScanConfig`); ``size_mm``, where given,
    bounds the shift (else the largest box, 1000 mm)."""
    half = (1000.0 if size_mm is None else size_mm) / 2
    check_enabled("twin.scan", cfg)
    check_ranges(
        "twin.scan",
        cfg,
        {
            "blur_mm": (0.0, 5.0, True, True, "mm"),
            "noise": (0.0, 64.0, True, True, "gray levels"),
            "gamma": (0.2, 5.0, True, True),
            "shift_mm": (-half, half, True, True, "mm"),
            "rotation_deg": (-180.0, 180.0, True, True, "degrees"),
            "scale": (0.5, 2.0, True, True),
            "paper_white": (0.0, 255.0, True, True),
            "ink_black": (0.0, lambda c: c.paper_white, True, False, "(below paper_white)"),
            "jpeg_quality": (0, 100, True, True, "(0: no JPEG)"),
        },
        integers=("jpeg_quality",),
        lists={"shift_mm": 2},
    )


def page_matrix(
    pixels: int, size_mm: float, shift_mm: Sequence[float], rotation_deg: float, scale: float
) -> np.ndarray:
    """The misregistration as a (2, 3) affine matrix on pixel indices.

    Maps the page pixel (column, row) to where it appears in the scan, for an image
    of ``pixels`` a side covering ``size_mm``: the map of the module docstring,
    q = c + scale R (p - c) + shift, written for pixel centres at (i + 0.5) mm_per_px.
    """
    mpp = size_mm / pixels
    a = math.radians(rotation_deg)
    # y down: this R turns counter-clockwise as seen on the image
    A = scale * np.array([[math.cos(a), math.sin(a)], [-math.sin(a), math.cos(a)]])
    c = np.full(2, size_mm / 2.0)
    b = c + np.asarray(shift_mm, dtype=np.float64) - A @ c  # mm: q = A p + b
    # u = x / mpp - 0.5  =>  u_q = A u_p + (A @ 0.5 + b / mpp - 0.5)
    t = A @ np.full(2, 0.5) + b / mpp - 0.5
    return np.hstack([A, t[:, None]])


def warp_page(
    image: np.ndarray,
    size_mm: float,
    shift_mm: Sequence[float],
    rotation_deg: float,
    scale: float,
    fill: float,
    inverse: bool = False,
) -> np.ndarray:
    """Move the page content as a misregistered scan shows it, or undo that.

    Args:
        image: (H, W) or (H, W, C), H = W, any cv2 dtype (float64 ink, uint8 gray),
            covering the box of ``size_mm``.
        size_mm: side of the box the image covers, mm.
        shift_mm: (x, y) mm, paper frame (+x right, +y down).
        rotation_deg: degrees about the box centre, positive counter-clockwise as
            seen on the image.
        scale: about the box centre.
        fill: value of the pixels that the page does not cover (paper white: 0 for
            ink, 255 for gray).
        inverse: undo the transform (scan -> page) instead of applying it.

    Returns:
        The warped image, same shape and dtype (bilinear interpolation).
    """
    image = np.asarray(image)
    if image.ndim not in (2, 3) or image.shape[0] != image.shape[1]:
        raise TorchcalliError(f"warp_page: image must be (P, P) or (P, P, C), got {image.shape}")
    if not size_mm > 0 or abs(scale) < 1e-9:
        raise TorchcalliError(f"warp_page: need size_mm > 0 and scale != 0, got {size_mm}, {scale}")
    p = image.shape[0]
    m = page_matrix(p, size_mm, shift_mm, rotation_deg, scale)
    # cv2 inverts the forward matrix itself; WARP_INVERSE_MAP takes it as dst -> src,
    # which is the inverse transform
    flags = cv2.INTER_LINEAR | (cv2.WARP_INVERSE_MAP if inverse else 0)
    nch = 1 if image.ndim == 2 else image.shape[2]
    return cv2.warpAffine(
        image,
        m,
        (p, p),
        flags=flags,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=(float(fill),) * min(nch, 4),
    )


def _identity_truth() -> dict:
    return {
        "shift_mm": [0.0, 0.0],
        "rotation_deg": 0.0,
        "scale": 1.0,
        "blur_mm": 0.0,
        "noise": 0.0,
        "gamma": 1.0,
        "paper_white": 255.0,
        "ink_black": 0.0,
        "jpeg_quality": 0,
    }


def apply(
    ink: np.ndarray, size_mm: float, cfg: ScanConfig, rng: np.random.Generator
) -> tuple[np.ndarray, dict]:
    """Scan the written page.

    Args:
        ink: (P, P) darkness in [0, 1] (values outside are clipped), at the scan's
            resolution, covering the character box.
        size_mm: side of the box, mm.
        cfg: the scanner; disabled, the scan is ``round((1 - ink) * 255)``.
        rng: draws the sensor noise (nothing else).

    Returns:
        gray: (P, P) uint8, paper white high, ink dark.
        truth: what was applied: ``shift_mm`` [x, y] mm, ``rotation_deg``, ``scale``
            (the page map of the module docstring; undo it with
            ``warp_page(..., inverse=True)``), and ``blur_mm``, ``noise``, ``gamma``,
            ``paper_white``, ``ink_black``, ``jpeg_quality``. Disabled: the identity.
    """
    if not size_mm > 0:
        raise TorchcalliError(f"twin.scan: size_mm must be > 0, got {size_mm}")
    validate(cfg, size_mm)
    ink = np.asarray(ink, dtype=np.float64)
    if ink.ndim != 2 or ink.shape[0] != ink.shape[1]:
        raise TorchcalliError(f"twin.scan: ink must be a square (P, P) image, got {ink.shape}")
    if not np.isfinite(ink).all():
        raise TorchcalliError("twin.scan: ink has NaN or infinite values")
    ink = np.clip(ink, 0.0, 1.0)
    if not cfg.enabled:
        return ink_to_gray(ink), _identity_truth()

    shift = [float(v) for v in cfg.shift_mm]
    truth = {
        "shift_mm": shift,
        "rotation_deg": float(cfg.rotation_deg),
        "scale": float(cfg.scale),
        "blur_mm": float(cfg.blur_mm),
        "noise": float(cfg.noise),
        "gamma": float(cfg.gamma),
        "paper_white": float(cfg.paper_white),
        "ink_black": float(cfg.ink_black),
        "jpeg_quality": int(cfg.jpeg_quality),
    }
    img = ink
    if shift != [0.0, 0.0] or cfg.rotation_deg != 0 or cfg.scale != 1:
        # the page moves, not the sensor: what it uncovers is bare paper (ink 0)
        img = warp_page(img, size_mm, shift, cfg.rotation_deg, cfg.scale, fill=0.0)
    if cfg.blur_mm > 0:
        # the optics' point spread function acts on the light from the page, so on
        # its reflectance: a linear blur of 1 - ink is a linear blur of ink. Beyond
        # the box the page goes on as paper (ink 0).
        sigma = cfg.blur_mm * ink.shape[0] / size_mm
        k = 2 * math.ceil(4.0 * sigma) + 1
        img = cv2.GaussianBlur(img, (k, k), sigma, sigmaY=sigma, borderType=cv2.BORDER_CONSTANT)
    v = np.clip(1.0 - img, 0.0, 1.0)  # relative reflectance
    if cfg.gamma != 1:
        v = v**cfg.gamma
    gray = cfg.ink_black + (cfg.paper_white - cfg.ink_black) * v
    if cfg.noise > 0:
        # shot and read noise of the sensor, taken as additive Gaussian in gray levels
        gray = gray + rng.normal(0.0, cfg.noise, size=gray.shape)
    out = np.clip(np.round(gray), 0, 255).astype(np.uint8)
    if cfg.jpeg_quality > 0:
        ok, buf = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, int(cfg.jpeg_quality)])
        if not ok:  # pragma: no cover - cv2 always encodes a uint8 image
            raise TorchcalliError("twin.scan: JPEG encoding failed")
        out = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)
    return out, truth
