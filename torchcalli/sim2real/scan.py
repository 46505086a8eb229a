"""Scans read as ink, and the checks of every ink image the diagnosis is given.

A scan of what the robot (or the twin) wrote is read as ink (:func:`load_scan`)
and brought onto another raster by :func:`resample` (an area average) or
:func:`sample` (the ink at the new pixels' centres). :func:`check_ink`,
:func:`check_size` and :func:`check_positive` check the inputs of
:mod:`~torchcalli.sim2real.registration` and :mod:`~torchcalli.sim2real.gap` once,
at their public boundary.

Images are numpy float arrays of ink in [0, 1] (1 = full ink), P x P pixels
spanning the character box of ``size_mm``; pixel (u, v) = (x, y) / mm_per_px as
in :class:`torchcalli.canvas.Canvas` (pixel ``i`` covers ``[i, i + 1)``
mm_per_px), so OpenCV's integer pixel coordinate ``i`` is the point
``(i + 0.5) mm_per_px`` in mm. A pixel "has ink" where its ink is > 0.5
(:func:`inked`), as in :func:`torchcalli.optimize.iou`.
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
from torch import Tensor

from torchcalli.errors import TorchcalliError
from torchcalli.io import c_stderr_silenced

__all__ = [
    "MAX_ASPECT",
    "load_scan",
    "resample",
    "sample",
    "check_ink",
    "check_size",
    "check_positive",
    "inked",
]

#: A scan with fewer inked pixels (ink > 0.5) than this fraction is blank ...
_BLANK_FRACTION = 1e-4
#: ... and one with more is black all over.
_BLACK_FRACTION = 0.95
#: A scan whose lightest part (its paper) is darker than this, of white, is ink all over.
_DARKEST_PAPER = 0.25
#: Largest ratio of a scan's sides: it frames the square character box.
MAX_ASPECT = 1.02


def check_ink(x: object, name: str, ndim: int = 2) -> np.ndarray:
    """An ink array as float64, checked: ``ndim`` dims, finite, within [0, 1]."""
    if isinstance(x, Tensor):
        x = x.detach().cpu().numpy()
    if not isinstance(x, np.ndarray):
        raise TorchcalliError(f"{name} must be a numpy array of ink in [0, 1], got {type(x)}")
    if x.ndim != ndim or min(x.shape[-2:]) < 8:
        want = "(H, W)" if ndim == 2 else "(S, P, P)"
        raise TorchcalliError(f"{name} must have shape {want} with sides >= 8, got {x.shape}")
    if x.dtype == bool:
        x = x.astype(np.float64)
    if not np.issubdtype(x.dtype, np.number) or np.issubdtype(x.dtype, np.complexfloating):
        raise TorchcalliError(f"{name} must be real numbers, got dtype {x.dtype}")
    x = x.astype(np.float64)
    if not np.isfinite(x).all():
        raise TorchcalliError(f"{name} contains NaN or infinite values")
    if x.min() < -1e-6 or x.max() > 1 + 1e-6:
        raise TorchcalliError(
            f"{name} must be ink in [0, 1] (1 = ink), got values in [{x.min():.3g}, {x.max():.3g}]"
            " (a uint8 picture? use load_scan)"
        )
    return np.clip(x, 0.0, 1.0)


def check_size(size_mm: object) -> float:
    """The side of the character box as a float, checked: a finite number > 0 mm."""
    if isinstance(size_mm, bool) or not isinstance(size_mm, (int, float)):
        raise TorchcalliError(f"size_mm must be a number of mm, got {size_mm!r}")
    if not math.isfinite(size_mm) or size_mm <= 0:
        raise TorchcalliError(f"size_mm must be a finite number > 0 mm, got {size_mm}")
    return float(size_mm)


def check_positive(value: object, name: str, allow_zero: bool = False) -> float:
    """A setting as a float, checked: finite and > 0 (>= 0 with ``allow_zero``)."""
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if not ok or value < 0 or (value == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise TorchcalliError(f"{name} must be a finite number {bound}, got {value!r}")
    return float(value)


def inked(x: np.ndarray) -> np.ndarray:
    """Where a pixel has ink: ink > 0.5, as :func:`torchcalli.optimize.iou` counts it."""
    return x > 0.5


def load_scan(path: str | Path) -> np.ndarray:
    """Read a scan (PNG or JPEG, by content) as ink.

    The scan frames the square character box, so its sides may differ by at most
    :data:`MAX_ASPECT` (2 %): it is resampled square, and a wider one would be
    stretched by more than the registration can tell from a real shift. The paper
    level is the image's 99th gray percentile (the lightest part of a scan is
    paper), so a grey sheet reads as ink 0; darker is more ink.

    Args:
        path: an image file cv2 can decode, whatever its extension; colour is
            converted to gray.
    Returns:
        (H, W) float64 ink in [0, 1], 1 = full ink, H and W within 2 %.
    Raises:
        TorchcalliError: the file is missing or undecodable, far from square, has
            no ink, or is ink all over (even its lightest part darker than a quarter
            of white).
    """
    path = Path(path)
    try:
        data = np.frombuffer(path.read_bytes(), dtype=np.uint8)
    except OSError as exc:
        raise TorchcalliError(f"cannot read scan {path}: {exc.strerror or exc}") from None
    with c_stderr_silenced():
        image = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if image is None:
        raise TorchcalliError(f"scan {path} is not a readable PNG or JPEG image")
    h, w = image.shape[:2]
    if max(h, w) > MAX_ASPECT * min(h, w):
        raise TorchcalliError(
            f"scan {path} is {w} x {h} px: crop it to the square character box (sides within "
            f"{100 * (MAX_ASPECT - 1):.0f} %)"
        )
    white = np.iinfo(image.dtype).max if np.issubdtype(image.dtype, np.integer) else 1.0
    image = image.astype(np.float64) / white
    if image.ndim == 3 and image.shape[2] == 4:  # a transparent background reads as paper
        image = image[..., :3] * image[..., 3:4] + (1 - image[..., 3:4])
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[..., 0]
    if image.ndim == 3:
        image = cv2.cvtColor(image.astype(np.float32), cv2.COLOR_BGR2GRAY).astype(np.float64)
    gray = image
    paper = float(np.percentile(gray, 99))
    if paper < _DARKEST_PAPER:
        raise TorchcalliError(
            f"scan {path} is ink all over (its lightest part is {100 * paper:.0f} % of white): "
            "not a scan of writing"
        )
    ink = np.clip(1.0 - gray / paper, 0.0, 1.0)
    fraction = float(inked(ink).mean())
    if fraction < _BLANK_FRACTION:
        raise TorchcalliError(f"scan {path} is blank: no ink darker than half the paper's gray")
    if fraction > _BLACK_FRACTION:
        raise TorchcalliError(
            f"scan {path} is ink all over ({100 * fraction:.0f} % dark): not a scan of writing"
        )
    return ink


def resample(image: np.ndarray, pixels: int) -> np.ndarray:
    """(H, W) ink -> (pixels, pixels): area-averaged down, bilinear up, within [0, 1]."""
    if image.shape == (pixels, pixels):
        return image
    shrink = image.shape[0] > pixels or image.shape[1] > pixels
    mode = cv2.INTER_AREA if shrink else cv2.INTER_LINEAR
    return np.clip(cv2.resize(image, (pixels, pixels), interpolation=mode), 0.0, 1.0)


def sample(image: np.ndarray, pixels: int) -> np.ndarray:
    """(H, W) ink -> (pixels, pixels): the ink at the new pixels' centres (bilinear).

    The model's rasteriser samples its ink field at pixel centres; an area average
    would soften the observed edges by the new pixel's box, a gap the model has not
    and the effects would be fitted to close (a thinning bleed, on 128 px)."""
    if image.shape == (pixels, pixels):
        return image
    # OpenCV's bilinear resize reads the source at each new pixel's centre, also when
    # it shrinks (no area average there, unlike INTER_AREA)
    return np.clip(cv2.resize(image, (pixels, pixels), interpolation=cv2.INTER_LINEAR), 0.0, 1.0)
