"""Registration: a scan's ink aligned onto the simulation by a similarity transform.

:func:`register` finds the similarity (shift, rotation, scale about the box
centre) that best maps the simulated character onto a scan's ink and returns
the scan warped back onto the canvas (:class:`Registration`), which
:func:`torchcalli.sim2real.gap.gap` then compares with the simulation. Images
follow :mod:`torchcalli.sim2real.scan`'s pixel convention.

Transform convention
--------------------
A registration is the similarity that maps a canvas point ``p`` (paper frame, mm)
to the scan point where its ink appears::

    q = c + scale * R(rotation) (p - c) + shift_mm,    c = (size_mm / 2, size_mm / 2)

with ``R(a) = [[cos a, sin a], [-sin a, cos a]]`` in the paper frame (y down):
a positive angle turns the page counter-clockwise as seen on the image, as
``cv2.getRotationMatrix2D`` does. A scanner that moves the page by ``shift_mm``,
``rotation_deg`` and ``scale`` about the box centre is recovered as the same
three numbers; :func:`similarity_matrix` builds its OpenCV matrix, so that
``cv2.warpAffine(canvas_ink, similarity_matrix(...), (P, P))`` is that scanner.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import torch

from torchcalli.errors import TorchcalliError
from torchcalli.optimize import iou as _iou_tensor
from torchcalli.sim2real.scan import check_ink, check_positive, check_size, inked, resample

__all__ = ["Registration", "similarity_matrix", "register"]


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    """IoU of ink > 0.5 (torchcalli.optimize.iou, the project's one definition)."""
    return float(_iou_tensor(torch.from_numpy(a), torch.from_numpy(b)))


@dataclass(frozen=True, eq=False)
class Registration:
    """A scan registered onto the simulation; see the module's transform convention.

    Attributes:
        shift_mm: (2,) mm, (x, y) paper frame: where the box centre went in the scan.
        rotation_deg: degrees, counter-clockwise as seen on the image.
        scale: scan size / canvas size.
        aligned: (P, P) ink in [0, 1], the observed ink warped onto the canvas.
        score: correlation coefficient of ``aligned`` and the simulated ink.
        iou_before: IoU of the observed ink (resampled to P) and the simulation.
        iou_after: IoU of ``aligned`` and the simulation.
        size_mm: side of the character box, mm.
    """

    shift_mm: np.ndarray
    rotation_deg: float
    scale: float
    aligned: np.ndarray
    score: float
    iou_before: float
    iou_after: float
    size_mm: float

    def matrix(self, pixels: int) -> np.ndarray:
        """(2, 3) OpenCV matrix canvas -> scan pixels on a ``pixels`` raster of the box."""
        return similarity_matrix(self.shift_mm, self.rotation_deg, self.scale, self.size_mm, pixels)

    def to_dict(self) -> dict:
        """The transform and scores as plain JSON (no image)."""
        return {
            "shift_mm": [float(v) for v in self.shift_mm],
            "rotation_deg": float(self.rotation_deg),
            "scale": float(self.scale),
            "score": float(self.score),
            "iou_before": float(self.iou_before),
            "iou_after": float(self.iou_after),
        }


def _mm_to_cv(a: np.ndarray, b: np.ndarray, size_mm: float, pixels: int) -> np.ndarray:
    """q = A p + b in mm -> (2, 3) OpenCV pixel matrix (pixel i's centre is (i + 0.5) mm/px)."""
    k = pixels / size_mm
    half = np.full(2, 0.5)
    return np.hstack((a, (a @ half + k * b - half)[:, None]))


def _cv_to_mm(m: np.ndarray, size_mm: float, pixels: int) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`_mm_to_cv`: (A (2, 2), b (2,) mm)."""
    k = pixels / size_mm
    a = m[:, :2].astype(np.float64)
    half = np.full(2, 0.5)
    return a, (m[:, 2] - a @ half + half) / k


def _similarity_mm(
    shift_mm: np.ndarray, rotation_deg: float, scale: float, size_mm: float
) -> tuple[np.ndarray, np.ndarray]:
    """The module's convention as q = A p + b, mm."""
    r = math.radians(rotation_deg)
    a = scale * np.array([[math.cos(r), math.sin(r)], [-math.sin(r), math.cos(r)]])
    c = np.full(2, size_mm / 2)
    return a, c - a @ c + np.asarray(shift_mm, dtype=np.float64)


def similarity_matrix(
    shift_mm: Sequence[float] | np.ndarray,
    rotation_deg: float,
    scale: float,
    size_mm: float,
    pixels: int,
) -> np.ndarray:
    """The (2, 3) OpenCV matrix that moves canvas ink to where the scan shows it.

    ``cv2.warpAffine(ink, M, (pixels, pixels))`` is the scanner of the module's
    convention; ``cv2.warpAffine(scan, M, ..., flags=cv2.WARP_INVERSE_MAP)``
    undoes it.

    Args:
        shift_mm: (2,) mm, (x, y) shift of the box centre.
        rotation_deg: degrees, counter-clockwise as seen on the image.
        scale: scan size / canvas size.
        size_mm: side of the character box, mm.
        pixels: raster side P of both images.
    Returns:
        (2, 3) float64 matrix in OpenCV pixel coordinates.
    """
    size_mm = check_size(size_mm)
    shift = np.asarray(shift_mm, dtype=np.float64)
    if shift.shape != (2,) or not np.isfinite(shift).all():
        raise TorchcalliError(f"shift_mm must be 2 finite numbers (x, y) mm, got {shift_mm!r}")
    if not math.isfinite(rotation_deg) or not math.isfinite(scale) or scale <= 0:
        raise TorchcalliError(
            f"rotation_deg must be finite and scale > 0, got {rotation_deg}, {scale}"
        )
    a, b = _similarity_mm(shift, rotation_deg, scale, size_mm)
    return _mm_to_cv(a, b, size_mm, int(pixels))


def _blur(image: np.ndarray, sigma_px: float) -> np.ndarray:
    return cv2.GaussianBlur(image, (0, 0), sigma_px).astype(np.float32)


def _correlation(a: np.ndarray, b: np.ndarray) -> float:
    a, b = a - a.mean(), b - b.mean()
    den = math.sqrt(float((a * a).sum()) * float((b * b).sum()))
    return float((a * b).sum()) / den if den > 0 else 0.0


def _warp_back(observed: np.ndarray, m: np.ndarray, pixels: int) -> np.ndarray:
    """Sample the observed ink at the scan point of every canvas pixel."""
    flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
    out = cv2.warpAffine(observed, m, (pixels, pixels), flags=flags, borderValue=0.0)
    return np.clip(out, 0.0, 1.0)


def _nearest_similarity(a: np.ndarray, b: np.ndarray, size_mm: float):
    """Closest similarity to the affine q = A p + b: (shift_mm, rotation_deg, scale)."""
    # the 2x2 part's conformal component (the least-squares similarity of A)
    # A = conformal + anticonformal part; the conformal one is the Frobenius-nearest
    # scaled rotation [[alpha, beta], [-beta, alpha]]
    alpha = (a[0, 0] + a[1, 1]) / 2
    beta = (a[0, 1] - a[1, 0]) / 2
    scale = math.hypot(alpha, beta)
    rotation = math.degrees(math.atan2(beta, alpha))
    c = np.full(2, size_mm / 2)
    shift = a @ c + b - c  # where the affine sends the box centre
    return shift, rotation, scale


def _fail(why: str, character: str | None) -> TorchcalliError:
    what = character if character else "the simulated character"
    return TorchcalliError(f"registration failed: {why}: is this a scan of {what}?")


#: (blur sigma in mm, raster fraction of P) of the coarse-to-fine ECC levels
_LEVELS = ((2.0, 0.25), (1.0, 0.5), (0.5, 1.0))


def register(
    observed: np.ndarray,
    simulated: np.ndarray,
    size_mm: float,
    *,
    max_shift_mm: float = 10.0,
    max_rotation_deg: float = 10.0,
    max_scale_change: float = 0.1,
    min_score: float = 0.5,
    min_iou: float = 0.3,
    character: str | None = None,
) -> Registration:
    """Align a scan's ink onto the simulated character by a similarity transform.

    The observed ink is resampled to P x P (both images span the character box),
    a coarse shift is taken from phase correlation or the ink centroids
    (whichever correlates better), then ``cv2.findTransformECC`` fits an affine
    transform coarse to fine on blurred ink (sigma 2, 1, 0.5 mm at P/4, P/2,
    P); the result is its nearest similarity (the conformal part of its 2 x 2
    matrix, the box centre's image kept). See the module docstring for the
    convention: it maps canvas points to scan points.

    Args:
        observed: (H, W) ink in [0, 1] of the scan, any resolution, framing the
            character box with a small misalignment.
        simulated: (P, P) simulated character ink in [0, 1].
        size_mm: side of the character box, mm.
        max_shift_mm: refuse a shift of the box centre longer than this, mm.
        max_rotation_deg: refuse a larger rotation, degrees.
        max_scale_change: refuse ``|scale - 1|`` larger than this.
        min_score: refuse a correlation of aligned and simulated ink below this.
        min_iou: refuse an IoU of aligned and simulated ink below this.
        character: the character's name, for the error message.
    Returns:
        A :class:`Registration`.
    Raises:
        TorchcalliError: bad inputs, or the alignment failed (ECC did not converge,
            the transform is out of bounds, or the aligned scan matches poorly:
            the message asks whether the scan shows ``character``).
    """
    sim = check_ink(simulated, "simulated")
    if sim.shape[0] != sim.shape[1]:
        raise TorchcalliError(f"simulated must be square (P, P), got {sim.shape}")
    obs = check_ink(observed, "observed")
    size_mm = check_size(size_mm)
    max_shift_mm = check_positive(max_shift_mm, "max_shift_mm")
    max_rotation_deg = check_positive(max_rotation_deg, "max_rotation_deg")
    max_scale_change = check_positive(max_scale_change, "max_scale_change")
    for name, value in (("min_score", min_score), ("min_iou", min_iou)):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or math.isnan(value):
            raise TorchcalliError(f"{name} must be a number, got {value!r}")
    p = sim.shape[0]
    obs = resample(obs, p)
    if not inked(sim).any():
        raise TorchcalliError("simulated has no ink > 0.5: nothing to register against")
    if not inked(obs).any():
        raise TorchcalliError("observed has no ink > 0.5 at the simulation's resolution")

    a, b = _estimate(obs, sim, size_mm, character)
    shift, rotation, scale = _nearest_similarity(a, b, size_mm)
    if float(np.hypot(*shift)) > max_shift_mm:
        why = f"the best alignment shifts by {np.hypot(*shift):.1f} mm"
        why += f" > max_shift_mm {max_shift_mm:g}"
        raise _fail(why, character)
    if abs(rotation) > max_rotation_deg:
        why = f"the best alignment rotates by {rotation:.1f} deg"
        why += f" > max_rotation_deg {max_rotation_deg:g}"
        raise _fail(why, character)
    if abs(scale - 1) > max_scale_change:
        why = f"the best alignment scales by {scale:.3f}"
        why += f", beyond max_scale_change {max_scale_change:g}"
        raise _fail(why, character)
    m = similarity_matrix(shift, rotation, scale, size_mm, p)
    aligned = _warp_back(obs, m, p)
    score = _correlation(aligned, sim)
    iou_after = _iou(aligned, sim)
    if score < min_score or iou_after < min_iou:
        why = (
            f"after alignment the correlation is {score:.2f} (min_score {min_score:g}) and the "
            f"IoU {iou_after:.2f} (min_iou {min_iou:g})"
        )
        raise _fail(why, character)
    return Registration(
        shift_mm=shift,
        rotation_deg=float(rotation),
        scale=float(scale),
        aligned=aligned,
        score=score,
        iou_before=_iou(obs, sim),
        iou_after=iou_after,
        size_mm=size_mm,
    )


def _estimate(
    obs: np.ndarray, sim: np.ndarray, size_mm: float, character: str | None
) -> tuple[np.ndarray, np.ndarray]:
    """Coarse shift, then coarse-to-fine affine ECC: q = A p + b in mm."""
    p = sim.shape[0]
    mm_per_px = size_mm / p
    # coarse shift: phase correlation or the centroid difference (mm), the better one
    sigma = 2.0 / mm_per_px
    so, ss = _blur(obs, sigma), _blur(sim, sigma)
    (dx, dy), _ = cv2.phaseCorrelate(ss.astype(np.float64), so.astype(np.float64))
    yy, xx = np.mgrid[0:p, 0:p]
    centroid = [np.array([(xx * im).sum(), (yy * im).sum()]) / im.sum() for im in (obs, sim)]
    candidates = [
        np.zeros(2),
        np.array([dx, dy]) * mm_per_px,
        (centroid[0] - centroid[1]) * mm_per_px,
    ]
    eye = np.eye(2)

    def _coarse_score(b: np.ndarray) -> float:
        return _correlation(_warp_back(so, _mm_to_cv(eye, b, size_mm, p), p), ss)

    b = max(candidates, key=_coarse_score)
    a = eye.copy()
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-7)
    for sigma_mm, fraction in _LEVELS:
        n = max(16, round(p * fraction))
        lo, ls = resample(obs, n), resample(sim, n)
        sig = sigma_mm * n / size_mm
        template, image = _blur(ls, sig), _blur(lo, sig)
        warp = _mm_to_cv(a, b, size_mm, n).astype(np.float32)
        # Evangelidis & Psarakis 2008 (ECC): warp maps template (canvas) pixels to
        # input (scan) pixels, the convention of this module
        try:
            _, warp = cv2.findTransformECC(
                template, image, warp, cv2.MOTION_AFFINE, criteria, None, 1
            )
        except cv2.error:
            raise _fail("the ECC alignment did not converge", character) from None
        a, b = _cv_to_mm(warp.astype(np.float64), size_mm, n)
    return a, b
