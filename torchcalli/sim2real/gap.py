"""The gap: where the written character differs from the simulated one.

A registered scan (:func:`torchcalli.sim2real.registration.register`) is
compared with the simulation per character, per stroke, per part of each stroke
and along each stroke's width (:func:`gap`); :func:`overlay_map` is its
difference picture and :mod:`torchcalli.sim2real.charts` draws the rest. Images
follow :mod:`torchcalli.sim2real.scan`'s pixel convention; a pixel has ink where
its ink is > 0.5.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import cv2
import numpy as np
from torch import Tensor

from torchcalli.errors import TorchcalliError
from torchcalli.imaging import composite, overlay
from torchcalli.sim2real.scan import check_ink, check_positive, check_size, inked

__all__ = ["PARTS", "gap", "overlay_map", "width_response"]

#: Stroke parts of :func:`gap`, in the order of their labels.
PARTS = ("start", "body", "end", "turn")
_START, _BODY, _END, _TURN = range(4)

#: Arc-length step of the resampled stroke paths, mm.
_PATH_STEP_MM = 0.25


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
    from scipy.spatial import cKDTree  # 0.2 s to import: only where a gap is measured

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


#: A stroke's ink starts where this much of it lies before (and ends where this much
#: lies after), mm^2: a stray pixel does not move it, and a shorter stroke's caps lie
#: where a longer one's do.
_REACH_AREA_MM2 = 1.0


def _run_on(path: np.ndarray, arc: np.ndarray, reach_mm: float = 15.0):
    """The path run on straight past both ends by ``reach_mm`` along its end directions
    (over its last mm), arc length < 0 before the start: ((K', 2), (K',)) mm."""
    if arc[-1] <= 0:
        return path, arc
    k = max(1, min(len(arc) - 1, round(1.0 / _PATH_STEP_MM)))
    d = np.arange(1, math.ceil(reach_mm / _PATH_STEP_MM) + 1) * _PATH_STEP_MM
    ends = []
    for tip, back in ((path[0], path[k]), (path[-1], path[-1 - k])):
        u = (tip - back) / max(float(np.hypot(*(tip - back))), 1e-12)
        ends.append(tip + d[:, None] * u)
    before, after = ends
    return (
        np.concatenate((before[::-1], path, after)),
        np.concatenate((-d[::-1], arc, arc[-1] + d)),
    )


def _reach_delta(along: np.ndarray, simulated: np.ndarray, observed: np.ndarray, px_area: float):
    """How much later the observed ink of a stroke begins along its path than the
    simulated, and how much earlier it ends (mm; None where either has no ink)."""
    a_sim, a_obs = np.sort(along[simulated]), np.sort(along[observed])
    if not (a_sim.size and a_obs.size):
        return None, None
    k = max(1, round(_REACH_AREA_MM2 / px_area))
    k_sim, k_obs = min(k, a_sim.size) - 1, min(k, a_obs.size) - 1
    start = float(a_obs[k_obs] - a_sim[k_sim])
    end = float(a_sim[-1 - k_sim] - a_obs[-1 - k_obs])
    return start, end


def width_response(strokes: Sequence[dict]) -> dict | None:
    """Observed width as ``slope`` w + ``offset_mm`` of the simulated w, fitted by least
    squares over strokes' mean widths (``gap()["strokes"][].width``, of one scan or
    pooled); None with fewer than three strokes or no spread of simulated widths."""
    pairs = [
        (st["width"]["simulated_mean_mm"], st["width"]["observed_mean_mm"])
        for st in strokes
        if st["width"].get("simulated_mean_mm") is not None
    ]
    if len(pairs) < 3:
        return None
    w_sim, w_obs = np.array(pairs).T
    if np.ptp(w_sim) < 1e-6:
        return None
    slope, offset = np.polyfit(w_sim, w_obs, 1)
    return {"slope": float(slope), "offset_mm": float(offset), "strokes": len(pairs)}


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
                          "length_mm", "start_late_mm", "end_short_mm",
                          "parts": {part: {"length_mm", "iou", "simulated_ink_mm2",
                                           "observed_ink_mm2", "missing_mm2",
                                           "missing_fraction", "extra_mm2",
                                           "extra_fraction"}},
                          "width": {"arc_mm": [n], "simulated_mm": [n],
                                    "observed_mm": [n], "ratio_mean",
                                    "simulated_mean_mm", "observed_mean_mm"}}]}

        ``iou`` and fractions are None where undefined (nothing inked), contour
        distances None where a contour is empty, ``ratio_mean`` (mean of
        observed / simulated width where the simulated width is > 0) None where
        none is. ``start_late_mm``: how much further along the path the stroke's
        observed ink begins than its simulated ink (past the first 1 mm^2 of each,
        a pixel at its nearest point of the path run on past its ends),
        ``end_short_mm`` how much sooner it ends (before the last 1 mm^2);
        the ``*_mean_mm`` widths are over the samples where both have ink.
    """
    from scipy.spatial import cKDTree

    obs = check_ink(observed, "observed")
    strokes = check_ink(simulated_strokes, "simulated_strokes", ndim=3)
    if obs.shape[0] != obs.shape[1] or strokes.shape[1:] != obs.shape:
        raise TorchcalliError(
            f"observed (P, P) and simulated_strokes (S, P, P) must share P x P, got "
            f"{obs.shape} and {strokes.shape} (register the scan first)"
        )
    paths = _trajectories(trajectory, len(strokes))
    size_mm = check_size(size_mm)
    assign_radius_mm = check_positive(assign_radius_mm, "assign_radius_mm", allow_zero=True)
    turn_window_mm = check_positive(turn_window_mm, "turn_window_mm")
    turn_angle_deg = check_positive(turn_angle_deg, "turn_angle_deg")
    if not (isinstance(end_fraction, (int, float)) and 0 <= end_fraction <= 0.5):
        raise TorchcalliError(f"end_fraction must be between 0 and 0.5, got {end_fraction!r}")
    if isinstance(width_samples, bool) or not isinstance(width_samples, int) or width_samples < 1:
        raise TorchcalliError(f"width_samples must be a whole number >= 1, got {width_samples!r}")

    p = obs.shape[0]
    mm_per_px = size_mm / p
    px_area = mm_per_px**2
    sim = composite(strokes)
    obs_mask, sim_mask = inked(obs), inked(sim)
    foot = inked(strokes)  # (S, P, P)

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
        along = np.full(f.shape, np.nan)  # arc length of each pixel's nearest point
        if len(vv):
            centres = (np.stack((uu, vv), axis=1) + 0.5) * mm_per_px
            part_of[vv, uu] = labels[cKDTree(path).query(centres)[1]]
            # on the path run on past its ends, so that an end's cap is not folded onto it
            path_ext, arc_ext = _run_on(path, arc)
            along[vv, uu] = arc_ext[cKDTree(path_ext).query(centres)[1]]
        row["start_late_mm"], row["end_short_mm"] = _reach_delta(along, f, o, px_area)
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
        both = valid & (w_obs > 0)
        row["width"] = {
            "arc_mm": _floats(s_w),
            "simulated_mm": _floats(w_sim),
            "observed_mm": _floats(w_obs),
            "ratio_mean": float((w_obs[valid] / w_sim[valid]).mean()) if valid.any() else None,
            "simulated_mean_mm": float(w_sim[both].mean()) if both.any() else None,
            "observed_mean_mm": float(w_obs[both].mean()) if both.any() else None,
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
    obs = check_ink(observed, "observed")
    sim = check_ink(simulated, "simulated")
    if obs.shape != sim.shape:
        raise TorchcalliError(
            f"observed and simulated must have one shape, got {obs.shape}, {sim.shape}"
        )
    return overlay(obs, sim)
