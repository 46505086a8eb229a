"""Where each splat is evaluated: cut-off boxes, pixel windows, density on them.

A splat's cut-off box bounds the ellipse where its density has fallen to
``cutoff`` (``q = 2 ln(a / cutoff)``); it is evaluated only on the pixels whose
centres lie in it and the results are scattered into the image. Windows come in
up to :data:`SIZE_GROUPS` sizes, each fitting the largest box among a run of the
splats sorted by box size, the runs cut where the windows' summed area is least.
Dropping the tails changes the density of a pixel by at most ``cutoff`` per
splat; :func:`rasterize_dense` of ``tests/reference.py`` with ``truncate=True``
applies the same boxes and equals the fast path, forward and backward.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from torchcalli.canvas import Canvas
from torchcalli.render.splats import SplatConfig, Splats, as_splat_config

__all__ = [
    "cutoff_boxes",
    "in_box",
    "splat_density",
    "SplatWindows",
    "splat_windows",
    "SIZE_GROUPS",
    "GROUP_ROWS",
    "group_count",
    "size_groups",
    "window_density",
    "scatter_pixels",
    "MarkWindows",
    "mark_windows",
]


def cutoff_boxes(splats: Splats, cutoff: float, canvas: Canvas) -> Tensor:
    """Each splat's cut-off box as inclusive pixel index ranges; detached.

    The box bounds the ellipse where the density falls to ``cutoff``
    (q = 2 ln(a / cutoff)); pixel column i is in it when its centre
    (i + 1/2) h lies between the box's x limits. Every path (windows, marks,
    dense reference) uses these integers, so they keep the same pixels.

    Returns:
        (B, G, 2, 2) long: [..., 0, :] first (column, row), [..., 1, :] last;
        first > last for an empty box (amplitude <= cutoff).
    """
    amp = splats.amplitude.detach()
    q_cut = (2 * torch.log(amp / cutoff)).clamp(min=0)  # amp = 0 -> a point
    ax, ay = splats.axis.detach().unbind(-1)
    sa, sc = splats.sigma.detach().unbind(-1)
    ex = torch.sqrt(q_cut * ((sa * ax) ** 2 + (sc * ay) ** 2))
    ey = torch.sqrt(q_cut * ((sa * ay) ** 2 + (sc * ax) ** 2))
    ext = torch.stack((ex, ey), dim=-1)
    means = splats.means.detach()
    h = canvas.mm_per_px
    first = torch.ceil((means - ext) / h - 0.5).long()
    last = torch.floor((means + ext) / h - 0.5).long()
    empty = (amp <= cutoff).unsqueeze(-1)
    last = torch.where(empty, first - 1, last)
    return torch.stack((first, last), dim=-2)


def in_box(index: Tensor, box_first: Tensor, box_last: Tensor, pixels: int) -> Tensor:
    """index within [first, last] and on the canvas (shapes broadcast)."""
    return (index >= box_first) & (index <= box_last) & (index >= 0) & (index < pixels)


def splat_density(splats: Splats, dx: Tensor, dy: Tensor) -> Tensor:
    """a exp(-q/2) at offsets dx, dy (mm) from the means; shapes broadcast with (B, G)."""
    ax, ay = splats.axis[..., 0], splats.axis[..., 1]
    sa, sc = splats.sigma[..., 0], splats.sigma[..., 1]
    amp = splats.amplitude
    extra = dx.dim() - ax.dim()
    shape = ax.shape + (1,) * extra
    ax, ay, sa, sc, amp = (t.reshape(shape) for t in (ax, ay, sa, sc, amp))
    u = dx * ax + dy * ay
    v = dy * ax - dx * ay
    return amp * torch.exp(-0.5 * ((u / sa) ** 2 + (v / sc) ** 2))


@dataclass(frozen=True)
class SplatWindows:
    """Where each splat is evaluated: a (Py, Px) block of pixels around its mean.

    Attributes:
        ix: (B, G, Px) long pixel columns; iy: (B, G, Py) long pixel rows.
        mask: (B, G, Py, Px) bool, pixel centre inside the splat's cut-off box
            and on the canvas.
        index: (B, G, Py, Px) long flat pixel index ``b*H*W + row*W + col`` of the
            image batch, ``B*H*W`` (one past the end) where ``mask`` is False.
    """

    ix: Tensor
    iy: Tensor
    mask: Tensor
    index: Tensor


def _span_sizes(first: Tensor, last: Tensor, canvas: Canvas) -> Tensor:
    """(..., 2) long: columns and rows of inclusive index ranges clipped to the canvas."""
    return (last.clamp(max=canvas.pixels - 1) - first.clamp(min=0) + 1).clamp(min=1)


def _pixel_span(
    first: Tensor, last: Tensor, canvas: Canvas, size: tuple[int, int] | None = None
) -> tuple[Tensor, Tensor]:
    """Pixel columns (..., Px) and rows (..., Py) covering index ranges (..., 2) on the canvas.

    One block size (Px, Py) for all: ``size``, or the largest range clipped to the
    canvas, read from the data (a wait for the device).
    """
    if size is None:
        sizes = _span_sizes(first, last, canvas).reshape(-1, 2)
        size = tuple(sizes.amax(dim=0).tolist()) if sizes.numel() else (1, 1)
    sx, sy = size
    first = first.clamp(min=0)
    ix = first[..., :1] + torch.arange(sx, device=first.device)
    iy = first[..., 1:] + torch.arange(sy, device=first.device)
    return ix, iy


def splat_windows(
    splats: Splats,
    canvas: Canvas,
    cfg: SplatConfig | None = None,
    problem: Tensor | None = None,
    batch: int | None = None,
    size: tuple[int, int] | None = None,
) -> SplatWindows:
    """Per-splat pixel windows (detached; their placement has zero derivative).

    Args:
        splats: (B, G) splats.
        canvas: the raster.
        cfg: splat settings (``cutoff``).
        problem, batch: (B,) long, the image each row of splats paints into, of
            ``batch`` images (None: row b paints image b).
        size: the windows' (columns, rows), at least the largest clipped cut-off
            box's; None: read from the data.
    Returns:
        :class:`SplatWindows`, sized by the largest cut-off box of the batch.
    """
    cfg = as_splat_config(cfg)
    H, W = canvas.shape
    B = splats.amplitude.shape[0]
    problem, batch = _problems(problem, batch, B, splats.means.device)
    box = cutoff_boxes(splats, cfg.cutoff, canvas)  # (B, G, 2, 2)
    first, last = box[..., 0, :], box[..., 1, :]
    ix, iy = _pixel_span(first, last, canvas, size)  # (B, G, Px), (B, G, Py)
    in_x = in_box(ix, first[..., :1], last[..., :1], W)
    in_y = in_box(iy, first[..., 1:], last[..., 1:], H)
    mask = in_y.unsqueeze(-1) & in_x.unsqueeze(-2)
    flat = problem.view(B, 1, 1, 1) * (H * W) + iy.unsqueeze(-1) * W + ix.unsqueeze(-2)
    index = torch.where(mask, flat, torch.full_like(flat, batch * H * W))
    return SplatWindows(ix, iy, mask, index)


def _problems(problem: Tensor | None, batch: int | None, rows: int, device) -> tuple[Tensor, int]:
    if problem is None:
        return torch.arange(rows, device=device), rows
    return problem, int(batch)


#: Windows come in up to this many sizes: the marks (or splats), sorted by the longer
#: side of their cut-off box, are cut into runs where the windows' summed area is
#: least (:func:`_cheapest_runs`), each run's windows as large as its largest box, not
#: as the batch's (a few wide marks of one stroke made every window of a 16-character
#: batch as large as theirs). A batch of under 2 GROUP_ROWS rows is one run: there a
#: call costs its ops, not its pixels.
SIZE_GROUPS = 4
GROUP_ROWS = 256


def group_count(rows: int) -> int:
    return max(1, min(SIZE_GROUPS, rows // GROUP_ROWS))


def _cheapest_runs(counts: list[int], runs: int) -> list[int]:
    """The largest side of each of at most ``runs`` consecutive runs of rows sorted by
    window side whose windows' summed area is least, ``counts[s]`` rows having side s
    and a run's windows all as large as its largest (rows x side^2): an exact dynamic
    programme over the distinct sides (a few dozen)."""
    count = np.asarray(counts, dtype=np.float64)
    side = np.flatnonzero(count)
    total = np.cumsum(count[side])  # rows up to and including each distinct side
    before = total - count[side]
    d = len(side)
    first, last = np.arange(d)[:, None], np.arange(d)[None, :]
    # area[i, j]: one run of the sides i..j, all at side j's window
    area = np.where(first <= last, (total[None] - before[:, None]) * side[None] ** 2.0, np.inf)
    best, starts = area[0], []  # best[j]: least area of sides 0..j in the runs so far
    for _ in range(runs - 1):
        # the last run starts at side i >= 1 after the best of 0..i-1, or there is no new run
        split = np.concatenate(([np.inf], best[:-1]))[:, None] + area
        split[0] = best
        starts.append(split.argmin(0))
        best = split.min(0)
    ends, j = [d - 1], d - 1
    for start in reversed(starts):
        if start[j] > 0:
            j = int(start[j]) - 1
            ends.append(j)
    return [int(side[e]) for e in reversed(ends)]


def size_groups(
    first: Tensor, last: Tensor, canvas: Canvas
) -> list[tuple[Tensor, tuple[int, int]]]:
    """Rows grouped by window size: inclusive pixel ranges (N, 2) -> each group's rows
    and its window (columns, rows), read from the data at once: per side, how many
    rows and their widest columns and rows."""
    sizes = _span_sizes(first, last, canvas)  # (N, 2), each at most canvas.pixels
    side = sizes.amax(-1)
    per_side = sizes.new_zeros(3, canvas.pixels + 1)
    per_side[0] = torch.bincount(side, minlength=canvas.pixels + 1)
    per_side[1:].scatter_reduce_(1, side.expand(2, -1), sizes.mT, "amax")
    count, columns, rows = per_side.tolist()
    shares, spans, start = [], [], 0
    for end in _cheapest_runs(count, group_count(first.shape[0])):
        shares.append(sum(count[start : end + 1]))
        spans.append((max(columns[start : end + 1]), max(rows[start : end + 1])))
        start = end + 1
    return list(zip(side.argsort().split(shares), spans, strict=True))


def window_density(splats: Splats, windows: SplatWindows, canvas: Canvas) -> Tensor:
    """Each splat's density on its window, zero outside its box.

    Args:
        splats: (B, G) splats.
        windows: from :func:`splat_windows` for the same splats.
        canvas: the raster.
    Returns:
        (B, G, Py, Px) density; differentiable in the splat parameters.
    """
    h = canvas.mm_per_px
    dtype = splats.means.dtype
    dx = (windows.ix.to(dtype) + 0.5) * h - splats.means[..., :1]  # (B, G, Px)
    dy = (windows.iy.to(dtype) + 0.5) * h - splats.means[..., 1:]  # (B, G, Py)
    rho = splat_density(splats, dx.unsqueeze(-2), dy.unsqueeze(-1))
    return torch.where(windows.mask, rho, torch.zeros_like(rho))


def scatter_pixels(values: Tensor, windows: SplatWindows, canvas: Canvas) -> Tensor:
    """Sum window values into images.

    Args:
        values: (B, G, Py, Px, *rest) per window pixel.
        windows: the matching :class:`SplatWindows`.
        canvas: the raster.
    Returns:
        (B, H*W, *rest) sums over all splats touching each pixel.
    """
    B = windows.index.shape[0]
    H, W = canvas.shape
    rest = values.shape[4:]
    src = values.reshape((-1,) + rest)
    out = values.new_zeros((B * H * W + 1,) + rest).index_add(0, windows.index.reshape(-1), src)
    return out[:-1].reshape((B, H * W) + rest)


@dataclass(frozen=True)
class MarkWindows:
    """One (Py, Px) block of pixels per mark, shared by its K splats.

    Attributes:
        ix: (B, M, Px) long pixel columns; iy: (B, M, Py) long pixel rows.
        mask: (B, M, Py, Px, K) bool, pixel centre inside splat k's cut-off box
            (the same rule as :func:`splat_windows`) and on the canvas; splats
            last, the layout of the Jacobian's inner products.
        index: (B, M, Py, Px) long flat pixel index ``b*H*W + row*W + col``,
            ``B*H*W`` (one past the end) off the canvas.
    """

    ix: Tensor
    iy: Tensor
    mask: Tensor
    index: Tensor


def mark_windows(
    splats: Splats,
    per_mark: int,
    canvas: Canvas,
    cfg: SplatConfig | None = None,
    problem: Tensor | None = None,
    batch: int | None = None,
    size: tuple[int, int] | None = None,
) -> MarkWindows:
    """Windows covering all cut-off boxes of each mark's K splats (detached).

    Args:
        splats: (B, G = M K) splats, splat ``i K + k`` of mark i.
        per_mark: K.
        canvas: the raster.
        cfg: splat settings (``cutoff``).
        problem, batch, size: as :func:`splat_windows` (``size`` of a mark's window).
    Returns:
        :class:`MarkWindows`, sized by the largest mark of the batch.
    """
    cfg = as_splat_config(cfg)
    H, W = canvas.shape
    B, G = splats.amplitude.shape
    M, K = G // per_mark, per_mark
    device = splats.means.device
    problem, batch = _problems(problem, batch, B, device)
    box = cutoff_boxes(splats, cfg.cutoff, canvas).reshape(B, M, K, 2, 2)
    first, last = box[..., 0, :], box[..., 1, :]  # (B, M, K, 2)
    # one block per mark covering the union of its splats' boxes
    ix, iy = _pixel_span(first.amin(dim=2), last.amax(dim=2), canvas, size)  # (B, M, Px|Py)
    in_x = in_box(ix.unsqueeze(-1), first[:, :, None, :, 0], last[:, :, None, :, 0], W)
    in_y = in_box(iy.unsqueeze(-1), first[:, :, None, :, 1], last[:, :, None, :, 1], H)
    mask = in_y.unsqueeze(3) & in_x.unsqueeze(2)  # (B, M, Py, 1, K) & (B, M, 1, Px, K)
    on_x, on_y = (ix >= 0) & (ix < W), (iy >= 0) & (iy < H)
    flat = problem.view(B, 1, 1, 1) * (H * W) + iy.unsqueeze(-1) * W + ix.unsqueeze(-2)
    on = on_y.unsqueeze(-1) & on_x.unsqueeze(-2)
    index = torch.where(on, flat, torch.full_like(flat, batch * H * W))
    return MarkWindows(ix, iy, mask, index)
