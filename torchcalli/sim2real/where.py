"""Where the written character differs from the simulated one.

A scan of what the robot (or the twin) wrote is read as ink (:func:`load_scan`),
registered onto the simulation by a similarity transform (:func:`register`), and
compared with it per character, per stroke, per part of each stroke and along
each stroke's width (:func:`gap`). :func:`overlay_map`, :func:`stroke_error_chart`
and :func:`width_chart` draw the result.

Images are numpy float arrays of ink in [0, 1] (1 = full ink), P x P pixels
spanning the character box of ``size_mm``; pixel (u, v) = (x, y) / mm_per_px as
in :class:`torchcalli.canvas.Canvas` (pixel ``i`` covers ``[i, i + 1)``
mm_per_px), so OpenCV's integer pixel coordinate ``i`` is the point
``(i + 0.5) mm_per_px`` in mm. A pixel "has ink" where its ink is > 0.5, as in
:func:`torchcalli.optimize.iou`.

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
from pathlib import Path

import cv2
import numpy as np
import torch
from scipy.spatial import cKDTree
from torch import Tensor

from torchcalli.errors import TorchcalliError
from torchcalli.imaging import composite, overlay
from torchcalli.io import c_stderr_silenced
from torchcalli.optimize import iou as _iou_tensor

__all__ = [
    "PARTS",
    "Registration",
    "MAX_ASPECT",
    "load_scan",
    "similarity_matrix",
    "resample",
    "sample",
    "register",
    "gap",
    "overlay_map",
    "stroke_error_chart",
    "width_chart",
]

#: Stroke parts of :func:`gap`, in the order of their labels.
PARTS = ("start", "body", "end", "turn")
_START, _BODY, _END, _TURN = range(4)

#: A scan with fewer inked pixels (ink > 0.5) than this fraction is blank ...
_BLANK_FRACTION = 1e-4
#: ... and one with more is black all over.
_BLACK_FRACTION = 0.95
#: A scan whose lightest part (its paper) is darker than this, of white, is ink all over.
_DARKEST_PAPER = 0.25
#: Largest ratio of a scan's sides: it frames the square character box.
MAX_ASPECT = 1.02
#: Arc-length step of the resampled stroke paths, mm.
_PATH_STEP_MM = 0.25


# --------------------------------------------------------------------------- checks


def _ink_image(x: object, name: str, ndim: int = 2) -> np.ndarray:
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


def _check_size(size_mm: object) -> float:
    if isinstance(size_mm, bool) or not isinstance(size_mm, (int, float)):
        raise TorchcalliError(f"size_mm must be a number of mm, got {size_mm!r}")
    if not math.isfinite(size_mm) or size_mm <= 0:
        raise TorchcalliError(f"size_mm must be a finite number > 0 mm, got {size_mm}")
    return float(size_mm)


def _check_positive(value: object, name: str, allow_zero: bool = False) -> float:
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if not ok or value < 0 or (value == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise TorchcalliError(f"{name} must be a finite number {bound}, got {value!r}")
    return float(value)


def _trajectories(trajectory: object, strokes: int) -> list[np.ndarray]:
    """(S, M, 3) array/tensor or S arrays (M_s, 3) -> list of float64 (M_s, 3), checked."""
    if isinstance(trajectory, (Tensor, np.ndarray)):
        t = trajectory.detach().cpu().numpy() if isinstance(trajectory, Tensor) else trajectory
        if t.ndim != 3 or t.shape[-1] != 3:
            raise TorchcalliError(f"trajectory must have shape (S, M, 3) mm, got {t.shape}")
        items = list(t)
    elif isinstance(trajectory, Sequence) and not isinstance(trajectory, str):
        items = [
            x.detach().cpu().numpy() if isinstance(x, Tensor) else np.asarray(x) for x in trajectory
        ]
    else:
        raise TorchcalliError(
            f"trajectory must be an (S, M, 3) array of mm, got {type(trajectory)}"
        )
    if len(items) != strokes:
        raise TorchcalliError(
            f"trajectory has {len(items)} strokes but simulated_strokes has {strokes}"
        )
    out = []
    for s, x in enumerate(items):
        if x.ndim != 2 or x.shape[-1] != 3 or x.shape[0] < 2:
            raise TorchcalliError(f"trajectory stroke {s} must be (M, 3) mm, M >= 2, got {x.shape}")
        x = x.astype(np.float64)
        if not np.isfinite(x).all():
            raise TorchcalliError(f"trajectory stroke {s} contains NaN or infinite values")
        out.append(x)
    return out


def _inked(x: np.ndarray) -> np.ndarray:
    return x > 0.5


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    """IoU of ink > 0.5 (torchcalli.optimize.iou, the project's one definition)."""
    return float(_iou_tensor(torch.from_numpy(a), torch.from_numpy(b)))


# --------------------------------------------------------------------------- scans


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
    fraction = float((ink > 0.5).mean())
    if fraction < _BLANK_FRACTION:
        raise TorchcalliError(f"scan {path} is blank: no ink darker than half the paper's gray")
    if fraction > _BLACK_FRACTION:
        raise TorchcalliError(
            f"scan {path} is ink all over ({100 * fraction:.0f} % dark): not a scan of writing"
        )
    return ink


# --------------------------------------------------------------------------- registration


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
    size_mm = _check_size(size_mm)
    shift = np.asarray(shift_mm, dtype=np.float64)
    if shift.shape != (2,) or not np.isfinite(shift).all():
        raise TorchcalliError(f"shift_mm must be 2 finite numbers (x, y) mm, got {shift_mm!r}")
    if not math.isfinite(rotation_deg) or not math.isfinite(scale) or scale <= 0:
        raise TorchcalliError(
            f"rotation_deg must be finite and scale > 0, got {rotation_deg}, {scale}"
        )
    a, b = _similarity_mm(shift, rotation_deg, scale, size_mm)
    return _mm_to_cv(a, b, size_mm, int(pixels))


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
    sim = _ink_image(simulated, "simulated")
    if sim.shape[0] != sim.shape[1]:
        raise TorchcalliError(f"simulated must be square (P, P), got {sim.shape}")
    obs = _ink_image(observed, "observed")
    size_mm = _check_size(size_mm)
    max_shift_mm = _check_positive(max_shift_mm, "max_shift_mm")
    max_rotation_deg = _check_positive(max_rotation_deg, "max_rotation_deg")
    max_scale_change = _check_positive(max_scale_change, "max_scale_change")
    for name, value in (("min_score", min_score), ("min_iou", min_iou)):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or math.isnan(value):
            raise TorchcalliError(f"{name} must be a number, got {value!r}")
    p = sim.shape[0]
    obs = resample(obs, p)
    if not _inked(sim).any():
        raise TorchcalliError("simulated has no ink > 0.5: nothing to register against")
    if not _inked(obs).any():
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


# --------------------------------------------------------------------------- gap


def _contour_points(ink: np.ndarray, mm_per_px: float) -> np.ndarray:
    """Sub-pixel points of the ink = 0.5 contour: (K, 2) mm, on pixel-centre grid lines."""
    a = ink - 0.5
    out = []
    for axis in (1, 0):
        lo = a[:, :-1] if axis == 1 else a[:-1, :]
        hi = a[:, 1:] if axis == 1 else a[1:, :]
        cross = (lo > 0) != (hi > 0)
        rows, cols = np.nonzero(cross)
        t = lo[cross] / (lo[cross] - hi[cross])
        x = cols + 0.5 + (t if axis == 1 else 0.0)
        y = rows + 0.5 + (t if axis == 0 else 0.0)
        out.append(np.stack((x, y), axis=1))
    return np.concatenate(out) * mm_per_px


def _contour_distance(a: np.ndarray, b: np.ndarray, mm_per_px: float) -> dict:
    """Symmetric distance between the ink contours of a and b: mean and 95th percentile, mm.

    Each contour is its sub-pixel crossings of ink = 0.5 (linear along pixel
    rows and columns); every point's distance to the other contour's nearest
    point, both ways, pooled. None where either image has no contour.
    """
    pa, pb = _contour_points(a, mm_per_px), _contour_points(b, mm_per_px)
    if len(pa) == 0 or len(pb) == 0:
        return {"mean": None, "p95": None}
    d = np.concatenate((cKDTree(pb).query(pa)[0], cKDTree(pa).query(pb)[0]))
    return {"mean": float(d.mean()), "p95": float(np.percentile(d, 95))}


def _areas(obs_mask: np.ndarray, sim_mask: np.ndarray, px_area: float) -> dict:
    """IoU, ink areas, missing and extra of two masks (mm^2; fractions of simulated ink)."""
    sim_n, obs_n = int(sim_mask.sum()), int(obs_mask.sum())
    union = int((sim_mask | obs_mask).sum())
    missing = int((sim_mask & ~obs_mask).sum())
    extra = int((obs_mask & ~sim_mask).sum())
    inter = sim_n - missing
    return {
        "iou": inter / union if union else None,
        "simulated_ink_mm2": sim_n * px_area,
        "observed_ink_mm2": obs_n * px_area,
        "missing_mm2": missing * px_area,
        "missing_fraction": missing / sim_n if sim_n else None,
        "extra_mm2": extra * px_area,
        "extra_fraction": extra / sim_n if sim_n else None,
    }


def _contact_path(points: np.ndarray) -> np.ndarray:
    """The stroke's handle path on paper (z > 0; all of it if it never touches): (K, 2) mm."""
    touch = points[:, 2] > 0
    if touch.sum() >= 2:
        first, last = np.nonzero(touch)[0][[0, -1]]
        points = points[first : last + 1]
    return points[:, :2]


def _resample_path(xy: np.ndarray, step: float) -> tuple[np.ndarray, np.ndarray]:
    """Uniform arc-length samples of a polyline: ((K, 2) mm, (K,) arc length mm)."""
    seg = np.hypot(*np.diff(xy, axis=0).T)
    arc = np.concatenate(([0.0], np.cumsum(seg)))
    length = arc[-1]
    if length <= 0:
        return xy[:1].copy(), np.zeros(1)
    s = np.linspace(0.0, length, max(2, math.ceil(length / step) + 1))
    return np.stack([np.interp(s, arc, xy[:, i]) for i in (0, 1)], axis=1), s


def _at(path: np.ndarray, arc: np.ndarray, s: np.ndarray) -> np.ndarray:
    return np.stack([np.interp(s, arc, path[:, i]) for i in (0, 1)], axis=1)


def _part_labels(
    path: np.ndarray, arc: np.ndarray, end_fraction: float, window_mm: float, angle_deg: float
) -> np.ndarray:
    """(K,) part label of every path sample: start, end, turn, else body (that precedence)."""
    length = arc[-1]
    half = window_mm / 2
    before = path - _at(path, arc, np.clip(arc - half, 0, length))
    after = _at(path, arc, np.clip(arc + half, 0, length)) - path
    nb, na = np.hypot(*before.T), np.hypot(*after.T)
    ok = (nb > 1e-9) & (na > 1e-9)
    cos = np.where(ok, (before * after).sum(1) / np.maximum(nb * na, 1e-18), 1.0)
    turning = np.degrees(np.arccos(np.clip(cos, -1, 1)))
    labels = np.full(len(path), _BODY)
    labels[turning > angle_deg] = _TURN
    labels[arc >= (1 - end_fraction) * length] = _END
    labels[arc <= end_fraction * length] = _START
    return labels


def _sample(image: np.ndarray, xy_mm: np.ndarray, mm_per_px: float) -> np.ndarray:
    """Bilinear ink at points (R, C, 2) mm: (R, C); 0 outside the image."""
    px = (xy_mm / mm_per_px - 0.5).astype(np.float32)
    out = cv2.remap(
        image.astype(np.float32),
        np.ascontiguousarray(px[..., 0]),
        np.ascontiguousarray(px[..., 1]),
        cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=0.0,
    )
    return out.astype(np.float64)


def _run_width(v: np.ndarray, offsets: np.ndarray, snap: int) -> float:
    """Width of the ink > 0.5 run through the profile's centre (or within ``snap`` of it), mm."""
    inside = v > 0.5
    c = len(v) // 2
    if not inside[c]:
        near = np.nonzero(inside[max(0, c - snap) : c + snap + 1])[0]
        if len(near) == 0:
            return 0.0
        c = max(0, c - snap) + near[np.argmin(np.abs(near + max(0, c - snap) - c))]
    lo = c
    while lo > 0 and inside[lo - 1]:
        lo -= 1
    hi = c
    while hi < len(v) - 1 and inside[hi + 1]:
        hi += 1

    def edge(i_in: int, i_out: int) -> float:  # linear crossing of 0.5 between two samples
        t = (v[i_in] - 0.5) / (v[i_in] - v[i_out])
        return offsets[i_in] + t * (offsets[i_out] - offsets[i_in])

    left = edge(lo, lo - 1) if lo > 0 else offsets[0]
    right = edge(hi, hi + 1) if hi < len(v) - 1 else offsets[-1]
    return float(right - left)


def _width_profile(
    path: np.ndarray, arc: np.ndarray, images: Sequence[np.ndarray], n: int, mm_per_px: float
) -> tuple[np.ndarray, list[np.ndarray]]:
    """Ink width across the path at n arc-length samples: ((n,) arc mm, [(n,) mm per image])."""
    length = arc[-1]
    s = (np.arange(n) + 0.5) / n * length
    centre = _at(path, arc, s)
    tangent = _at(path, arc, np.clip(s + 0.5, 0, length)) - _at(
        path, arc, np.clip(s - 0.5, 0, length)
    )
    tangent /= np.maximum(np.hypot(*tangent.T), 1e-12)[:, None]
    normal = np.stack((-tangent[:, 1], tangent[:, 0]), axis=1)
    step = 0.1 * mm_per_px
    reach = 15.0  # mm each way: wider than any brush
    k = math.ceil(reach / step)
    offsets = np.arange(-k, k + 1) * step
    line = centre[:, None, :] + offsets[None, :, None] * normal[:, None, :]
    snap = math.ceil(1.0 / step)  # the path may run up to 1 mm beside the ink
    widths = []
    for image in images:
        v = _sample(image, line, mm_per_px)
        widths.append(np.array([_run_width(row, offsets, snap) for row in v]))
    return s, widths


def _floats(x: np.ndarray) -> list[float]:
    return [float(v) for v in x]


def gap(
    observed: np.ndarray,
    simulated_strokes: np.ndarray,
    trajectory: np.ndarray,
    size_mm: float,
    *,
    assign_radius_mm: float = 3.0,
    end_fraction: float = 0.15,
    turn_window_mm: float = 3.0,
    turn_angle_deg: float = 35.0,
    width_samples: int = 20,
) -> dict:
    """Measure where the aligned observation differs from the simulation.

    Masks are ink > 0.5. Areas are in mm^2; ``*_fraction`` is a fraction of the
    simulated ink area of the same scope (character, stroke or part), for
    missing (simulated, not observed) and extra (observed, not simulated) alike.
    Contour distances (mm) pool both ways the distance from each sub-pixel ink =
    0.5 contour point to the other image's contour.

    Observed ink goes to the strokes whose simulated ink (> 0.5) is nearest,
    within ``assign_radius_mm``: ink inside several strokes' footprints counts
    for each of them; ink farther from every stroke is ``unassigned_extra_mm2``.
    A stroke's missing ink is its simulated ink where no ink was observed.

    Parts: each stroke's handle path on paper (z > 0) is resampled every
    0.25 mm; a sample is ``start`` in the first ``end_fraction`` of the arc
    length, ``end`` in the last, else ``turn`` where the path turns by more than
    ``turn_angle_deg`` over ``turn_window_mm``, else ``body``. Every pixel of the
    stroke's simulated or observed ink belongs to the part of its nearest sample.

    Width: at ``width_samples`` points equally spaced in arc length, the width
    across the path (perpendicular to its direction over 1 mm) of the ink > 0.5
    run through the path point (or the nearest within 1 mm), with linear
    sub-pixel edges. Both the simulated and the observed width are measured on
    the character's ink restricted to the pixels the stroke owns (those nearest
    its simulated ink, as above), so equal images give equal widths; where
    another stroke crosses, its ink merges into the run on both sides alike.

    Args:
        observed: (P, P) aligned observed ink in [0, 1] (``Registration.aligned``).
        simulated_strokes: (S, P, P) simulated ink per stroke in [0, 1].
        trajectory: (S, M, 3) mm commanded trajectory, paper frame (or S arrays
            (M_s, 3)), what drew ``simulated_strokes``.
        size_mm: side of the character box, mm.
        assign_radius_mm: how far from a stroke's ink observed ink is still its, mm.
        end_fraction: arc-length fraction of a stroke's start and of its end.
        turn_window_mm: arc length over which the turning angle is measured, mm.
        turn_angle_deg: a turn is sharper than this, degrees.
        width_samples: points of the width profile per stroke.
    Returns:
        Plain JSON dict::

            {"size_mm", "pixels", "mm_per_px", "settings": {...},
             "character": {"iou", "pixel_error": {"mse", "sum"},
                           "contour_mm": {"mean", "p95"}, "simulated_ink_mm2",
                           "observed_ink_mm2", "missing_mm2", "missing_fraction",
                           "extra_mm2", "extra_fraction", "unassigned_extra_mm2"},
             "strokes": [{"index", "iou", "simulated_ink_mm2", "observed_ink_mm2",
                          "missing_mm2", "missing_fraction", "extra_mm2",
                          "extra_fraction", "contour_mm": {"mean", "p95"},
                          "length_mm",
                          "parts": {part: {"length_mm", "iou", "simulated_ink_mm2",
                                           "observed_ink_mm2", "missing_mm2",
                                           "missing_fraction", "extra_mm2",
                                           "extra_fraction"}},
                          "width": {"arc_mm": [n], "simulated_mm": [n],
                                    "observed_mm": [n], "ratio_mean"}}]}

        ``iou`` and fractions are None where undefined (nothing inked), contour
        distances None where a contour is empty, ``ratio_mean`` (mean of
        observed / simulated width where the simulated width is > 0) None where
        none is.
    """
    obs = _ink_image(observed, "observed")
    strokes = _ink_image(simulated_strokes, "simulated_strokes", ndim=3)
    if obs.shape[0] != obs.shape[1] or strokes.shape[1:] != obs.shape:
        raise TorchcalliError(
            f"observed (P, P) and simulated_strokes (S, P, P) must share P x P, got "
            f"{obs.shape} and {strokes.shape} (register the scan first)"
        )
    paths = _trajectories(trajectory, len(strokes))
    size_mm = _check_size(size_mm)
    assign_radius_mm = _check_positive(assign_radius_mm, "assign_radius_mm", allow_zero=True)
    turn_window_mm = _check_positive(turn_window_mm, "turn_window_mm")
    turn_angle_deg = _check_positive(turn_angle_deg, "turn_angle_deg")
    if not (isinstance(end_fraction, (int, float)) and 0 <= end_fraction <= 0.5):
        raise TorchcalliError(f"end_fraction must be between 0 and 0.5, got {end_fraction!r}")
    if isinstance(width_samples, bool) or not isinstance(width_samples, int) or width_samples < 1:
        raise TorchcalliError(f"width_samples must be a whole number >= 1, got {width_samples!r}")

    p = obs.shape[0]
    mm_per_px = size_mm / p
    px_area = mm_per_px**2
    sim = composite(strokes)
    obs_mask, sim_mask = _inked(obs), _inked(sim)
    foot = _inked(strokes)  # (S, P, P)

    # distance (mm) of every pixel to each stroke's simulated ink
    dist = (
        np.stack(
            [
                cv2.distanceTransform((~f).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
                if f.any()
                else np.full(f.shape, np.inf, dtype=np.float32)
                for f in foot
            ]
        )
        * mm_per_px
    )
    nearest = dist.min(axis=0)
    # every pixel within reach belongs to its nearest strokes (all of them inside an
    # overlap), so a stroke's observed ink keeps its soft edge for sub-pixel contours
    region = (nearest <= assign_radius_mm)[None] & (dist <= nearest[None] + 1e-9)  # (S, P, P)
    owned = region & obs_mask[None]  # observed ink per stroke
    reach = obs_mask & (nearest <= assign_radius_mm)

    character = _areas(obs_mask, sim_mask, px_area)
    character["pixel_error"] = {
        "mse": float(((obs - sim) ** 2).mean()),
        "sum": float(((obs - sim) ** 2).sum()),
    }
    character["contour_mm"] = _contour_distance(obs, sim, mm_per_px)
    character["unassigned_extra_mm2"] = float((obs_mask & ~reach).sum() * px_area)

    rows = []
    for s, points in enumerate(paths):
        f, o = foot[s], owned[s]
        obs_s = np.where(region[s], obs, 0.0)  # the stroke's observed ink, soft edges kept
        row = {"index": s, **_areas(o, f, px_area)}
        row["contour_mm"] = _contour_distance(obs_s, strokes[s], mm_per_px)
        path, arc = _resample_path(_contact_path(points), _PATH_STEP_MM)
        row["length_mm"] = float(arc[-1])
        labels = _part_labels(path, arc, end_fraction, turn_window_mm, turn_angle_deg)
        union = f | o
        vv, uu = np.nonzero(union)
        part_of = np.full(f.shape, -1)
        if len(vv):
            centres = (np.stack((uu, vv), axis=1) + 0.5) * mm_per_px
            part_of[vv, uu] = labels[cKDTree(path).query(centres)[1]]
        seg = np.diff(arc) / 2  # each sample owns half of its two segments
        step_len = np.concatenate((seg, [0.0])) + np.concatenate(([0.0], seg))
        row["parts"] = {}
        for k, name in enumerate(PARTS):
            here = part_of == k
            row["parts"][name] = {
                "length_mm": float(step_len[labels == k].sum()),
                **_areas(o & here, f & here, px_area),
            }
        if arc[-1] > 0:
            s_w, (w_sim, w_obs) = _width_profile(
                path, arc, (np.where(region[s], sim, 0.0), obs_s), width_samples, mm_per_px
            )
        else:
            s_w, w_sim, w_obs = np.zeros(0), np.zeros(0), np.zeros(0)
        valid = w_sim > 0
        row["width"] = {
            "arc_mm": _floats(s_w),
            "simulated_mm": _floats(w_sim),
            "observed_mm": _floats(w_obs),
            "ratio_mean": float((w_obs[valid] / w_sim[valid]).mean()) if valid.any() else None,
        }
        rows.append(row)

    return {
        "size_mm": size_mm,
        "pixels": p,
        "mm_per_px": mm_per_px,
        "settings": {
            "assign_radius_mm": assign_radius_mm,
            "end_fraction": float(end_fraction),
            "turn_window_mm": turn_window_mm,
            "turn_angle_deg": turn_angle_deg,
            "width_samples": width_samples,
        },
        "character": character,
        "strokes": rows,
    }


# --------------------------------------------------------------------------- pictures


def overlay_map(observed: np.ndarray, simulated: np.ndarray) -> np.ndarray:
    """The paper's difference picture of observation against simulation, (P, P, 3) uint8 BGR.

    :func:`torchcalli.imaging.overlay` with the observation as the ink and the
    simulation as the reference: black where both have ink, green where the
    observation has ink the simulation lacks (extra), red where simulated ink
    was not observed (missing); ink > 0.5.

    Args:
        observed: (P, P) aligned observed ink in [0, 1].
        simulated: (P, P) simulated character ink in [0, 1].
    """
    obs = _ink_image(observed, "observed")
    sim = _ink_image(simulated, "simulated")
    if obs.shape != sim.shape:
        raise TorchcalliError(
            f"observed and simulated must have one shape, got {obs.shape}, {sim.shape}"
        )
    return overlay(obs, sim)


_GREEN, _RED, _BLUE, _GRAY = (0, 170, 0), (0, 0, 220), (200, 120, 0), (120, 120, 120)
_FONT = cv2.FONT_HERSHEY_SIMPLEX


def _check_gap(gap_dict: object) -> list[dict]:
    if not isinstance(gap_dict, dict) or not isinstance(gap_dict.get("strokes"), list):
        raise TorchcalliError("expected the dict returned by gap() (with a 'strokes' list)")
    return gap_dict["strokes"]


def _text(img: np.ndarray, text: str, org: tuple[int, int], scale: float = 0.4, color=(0, 0, 0)):
    cv2.putText(img, text, org, _FONT, scale, color, 1, cv2.LINE_AA)


def stroke_error_chart(gap_dict: dict, height: int = 320) -> np.ndarray:
    """Bar chart of missing (red) and extra (green) ink per stroke, mm^2: (height, W, 3) uint8 BGR.

    Args:
        gap_dict: what :func:`gap` returned.
        height: picture height in pixels (>= 160).
    """
    strokes = _check_gap(gap_dict)
    if isinstance(height, bool) or not isinstance(height, int) or height < 160:
        raise TorchcalliError(f"height must be a whole number >= 160 pixels, got {height!r}")
    n = max(1, len(strokes))
    left, right, top, bottom = 56, 16, 34, 36
    group = 44
    width = left + right + n * group
    img = np.full((height, max(width, 260), 3), 255, np.uint8)
    values = [(r["missing_mm2"], r["extra_mm2"]) for r in strokes]
    vmax = max([v for pair in values for v in pair] + [1e-9])
    ticks = _nice_ticks(vmax)
    vmax = ticks[-1]
    plot_h = height - top - bottom
    y0 = height - bottom

    def y_of(v: float) -> int:
        return int(round(y0 - plot_h * v / vmax))

    for t in ticks:
        cv2.line(img, (left, y_of(t)), (left + n * group, y_of(t)), (225, 225, 225), 1)
        _text(img, f"{t:g}", (4, y_of(t) + 4), 0.35, _GRAY)
    cv2.line(img, (left, top), (left, y0), (0, 0, 0), 1)
    cv2.line(img, (left, y0), (left + n * group, y0), (0, 0, 0), 1)
    for i, (miss, extra) in enumerate(values):
        x = left + i * group + 6
        cv2.rectangle(img, (x, y_of(miss)), (x + 14, y0), _RED, -1)
        cv2.rectangle(img, (x + 16, y_of(extra)), (x + 30, y0), _GREEN, -1)
        _text(img, str(strokes[i].get("index", i)), (x + 8, y0 + 16), 0.4)
    _text(img, "ink per stroke, mm^2: missing (red), extra (green)", (8, 18), 0.42)
    _text(img, "stroke", (left + 2, height - 6), 0.38, _GRAY)
    return img


def _nice_ticks(vmax: float) -> list[float]:
    """0 and round steps up to at least vmax (1, 2 or 5 times a power of ten)."""
    raw = vmax / 4
    mag = 10 ** math.floor(math.log10(raw))
    step = next(m * mag for m in (1, 2, 5, 10) if m * mag >= raw)
    return [i * step for i in range(math.ceil(vmax / step - 1e-9) + 1)]


def width_chart(gap_dict: dict, panel: tuple[int, int] = (240, 140)) -> np.ndarray:
    """Width profiles, simulated (blue) and observed (green) ink width against arc length.

    One panel per stroke, four to a row: (H, W, 3) uint8 BGR.

    Args:
        gap_dict: what :func:`gap` returned.
        panel: (width, height) of a stroke's panel in pixels.
    """
    strokes = _check_gap(gap_dict)
    pw, ph = panel
    if pw < 120 or ph < 80:
        raise TorchcalliError(f"panel must be at least (120, 80) pixels, got {panel!r}")
    cols = min(4, max(1, len(strokes)))
    rows = max(1, math.ceil(len(strokes) / cols))
    img = np.full((rows * ph + 24, cols * pw, 3), 255, np.uint8)
    _text(
        img, "ink width (mm) along each stroke: simulated (blue), observed (green)", (6, 16), 0.42
    )
    wmax = max(
        [w for r in strokes for w in r["width"]["simulated_mm"] + r["width"]["observed_mm"]]
        + [1e-9]
    )
    for i, r in enumerate(strokes):
        ox, oy = (i % cols) * pw, 24 + (i // cols) * ph
        x0, x1, y0, y1 = ox + 30, ox + pw - 8, oy + ph - 18, oy + 16
        cv2.rectangle(img, (x0, y1), (x1, y0), (200, 200, 200), 1)
        arc = np.asarray(r["width"]["arc_mm"])
        length = max(r.get("length_mm", float(arc[-1]) if len(arc) else 1.0), 1e-9)
        ratio = r["width"]["ratio_mean"]
        label = f"stroke {r.get('index', i)}" + (f"  obs/sim {ratio:.2f}" if ratio else "")
        _text(img, label, (x0, y1 - 4), 0.36)
        _text(img, f"{wmax:.1f}", (ox + 2, y1 + 8), 0.3, _GRAY)
        _text(img, "0", (ox + 18, y0), 0.3, _GRAY)
        for key, color in (("simulated_mm", _BLUE), ("observed_mm", _GREEN)):
            w = np.asarray(r["width"][key])
            if len(w) < 2:
                continue
            px = x0 + (x1 - x0) * arc / length
            py = y0 - (y0 - y1) * w / wmax
            pts = np.round(np.stack((px, py), axis=1)).astype(np.int32)
            cv2.polylines(img, [pts], False, color, 1, cv2.LINE_AA)
    return img
