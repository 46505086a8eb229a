"""The twin's brush when its hairs are not simulated: the model's brush, the model's ink.

With the ``bristles`` effect off, the twin's brush is the model: the run's brush
(the dynamic brush's width, drag, offset and direction, or the simple disc) and
the project's rasteriser lay its marks. That is the zero-gap reference: every
effect off, the twin writes what ``torchcalli.simulate`` paints.

A drying brush (the ``ink`` effect) lays narrower marks, and only the hair
clumps that still carry ink mark the paper: each mark is cut into lanes across
its width, filled as their exact outlines on the fine raster, and a lane inks
only while its clump's share of ink lasts, which draws the streaks of a dry
brush along the stroke. The same exact outlines give the dwell: how long the
brush covered each pixel, which the ``paper`` effect reads.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch

from torchcalli.brush import SimpleBrush
from torchcalli.canvas import Canvas
from torchcalli.footprint import DISC, Footprint
from torchcalli.render import SplatConfig, render_footprint
from torchcalli.simulate import next_state
from torchcalli.twin.ink import Reservoir, wetness, width_factor
from torchcalli.twin.raster import Raster, StrokePath

__all__ = ["LANES", "mark_outlines", "paint"]

#: Lanes across a mark: the hair clumps of a drying brush.
LANES = 16
#: Points along a teardrop's parabola (or a disc's circle).
OUTLINE_POINTS = 17
#: Fixed-point bits of cv2's polygon fill (sub-pixel vertices).
SHIFT = 4


def mark_outlines(fp: Footprint, states: torch.Tensor, brush):
    """One stroke's marks as numpy arrays.

    Args:
        fp: the brush's Footprint of one stroke, (1, K) fields.
        states: (1, K, 7) its brush states.
        brush: the brush that made them.
    Returns:
        root (K, 2) mm, direction (K, 2) unit, width (K,) mm, length (K,) mm
        (0 where lifted), whether the marks are discs, and the final state (1, 7).
    """
    disc = fp.shape == DISC or isinstance(brush, SimpleBrush)
    out = (fp.root[0], fp.direction[0], fp.width[0], fp.length[0])
    return (*(t.double().numpy().copy() for t in out), disc, next_state(states))


def _chord(root, direction, width, u: np.ndarray) -> np.ndarray:
    """The flat end of a lane: from u[-1] back to u[0] at the root, (2, 2) mm."""
    normal = np.array([-direction[1], direction[0]])
    return root + 0.5 * width * u[[-1, 0]][:, None] * normal


def _patch(outline: np.ndarray, raster: Raster):
    """A zero patch of the fine raster around an outline, and its slice (or None)."""
    lo = np.clip(np.floor(raster.to_px(outline.min(0))).astype(int) - 1, 0, raster.side)
    hi = np.clip(np.ceil(raster.to_px(outline.max(0))).astype(int) + 2, 0, raster.side)
    if np.any(hi <= lo):
        return None, None
    return np.zeros((hi[1] - lo[1], hi[0] - lo[0])), (slice(lo[1], hi[1]), slice(lo[0], hi[0]))


def _outline(root, direction, width, length, disc: bool, u: np.ndarray) -> np.ndarray:
    """(len(u), 2) mm outline points at lateral positions u in [-1, 1] across the mark."""
    if disc:
        a = np.pi * (u + 1.0)  # u runs once around the circle
        return root + 0.5 * width * np.stack((np.cos(a), np.sin(a)), axis=-1)
    normal = np.array([-direction[1], direction[0]])
    s = 0.5 * width * u
    along = length * (1.0 - u * u)  # the parabola x = d (1 - (2 s / w)^2)
    return root + s[:, None] * normal + along[:, None] * direction


def _fill(poly_mm: np.ndarray, raster: Raster, patch: np.ndarray, view) -> None:
    """Fill a convex outline (mm) into ``patch``, the part ``view`` of the fine raster."""
    origin = np.array([view[1].start, view[0].start])
    pts = np.round((raster.to_px(poly_mm) - origin - 0.5) * (1 << SHIFT)).astype(np.int32)
    cv2.fillConvexPoly(patch, pts, 1.0, lineType=cv2.LINE_8, shift=SHIFT)


def paint(
    path: StrokePath,
    raster: Raster,
    brush,
    reservoir: Reservoir,
    rng: np.random.Generator,
    state: torch.Tensor | None = None,
    splat: SplatConfig | None = None,
) -> tuple[np.ndarray, np.ndarray, torch.Tensor]:
    """Ink one stroke with the model's brush.

    Args:
        path: the stroke's tip path on the paper it touches.
        raster: the fine raster.
        brush: the run's brush object (dynamic or simple).
        reservoir: the brush's ink (refilled by the caller at a dip).
        rng: draws the hair clumps' shares of ink (they matter once it runs low).
        state: (1, 7) brush state carried from the previous stroke, or None.
        splat: the rasteriser's settings (the run's).
    Returns:
        ink (H, W) in [0, 1], dwell (H, W) s under the marks, and the final state.
    """
    init = None if path.dipped else state
    p = torch.as_tensor(path.points, dtype=torch.float64)[None]
    with torch.no_grad():
        fp, states = brush.footprints(p, init)
    root, direction, width, length, disc, final = mark_outlines(fp, states, brush)
    dt = np.diff(path.t, prepend=path.t[0])
    step = np.hypot(*np.diff(path.points[:, :2], axis=0, prepend=path.points[:1, :2]).T)
    clump = rng.random(LANES)  # the load, as a fraction, at which each lane runs dry
    wet = np.ones_like(width)
    for k in np.flatnonzero(width > 0):  # the reservoir empties mark by mark
        load = reservoir.lay(np.array([width[k] * step[k]]))  # the area newly swept
        wet[k] = float(wetness(load, reservoir.cfg)[0])
        width[k] *= float(width_factor(load, reservoir.cfg)[0]) if wet[k] > 0 else 0.0
    widths = torch.as_tensor(width, dtype=fp.width.dtype)[None]
    fp = Footprint(fp.shape, fp.root, fp.direction, widths, fp.length)
    canvas = Canvas(size_mm=raster.size_mm, pixels=raster.side)
    with torch.no_grad():
        ink = render_footprint(fp, canvas, splat)[0].numpy().astype(np.float64)
    dwell, outlines, lanes = raster.zeros(), raster.zeros(), raster.zeros()
    full_u = np.linspace(-1.0, 1.0, OUTLINE_POINTS)
    edges = np.linspace(-1.0, 1.0, LANES + 1)
    for k in np.flatnonzero(width > 0):
        outline = _outline(root[k], direction[k], width[k], length[k], disc, full_u)
        patch, view = _patch(outline, raster)
        if patch is None:
            continue
        _fill(outline, raster, patch, view)
        dwell[view] += patch * dt[k]
        outlines[view] = np.maximum(outlines[view], patch)
        if wet[k] < 1.0 and not disc:  # dry brush: only lanes whose clump holds ink
            patch[:] = 0.0
            for j in np.flatnonzero(clump < wet[k]):
                u = np.linspace(edges[j], edges[j + 1], 4)
                lane = _outline(root[k], direction[k], width[k], length[k], False, u)
                chord = _chord(root[k], direction[k], width[k], u)
                _fill(np.concatenate((lane, chord)), raster, patch, view)
        lanes[view] = np.maximum(lanes[view], patch)
    # the dry lanes inside the marks stay bare; the rasteriser's soft edge outside stays
    ink *= 1.0 - outlines + lanes
    return ink, dwell, final
