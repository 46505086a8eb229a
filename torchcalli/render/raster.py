"""Splats -> ink: densities summed over the windows, ``ink = 1 - exp(-density)``.

Beer-Lambert, so overlapping marks saturate smoothly instead of exceeding full
black. The windowed fast path; :func:`rasterize_dense` of ``tests/reference.py``
(every splat against every pixel) is its reference.
"""

from __future__ import annotations

import torch
from torch import Tensor

from torchcalli.canvas import Canvas
from torchcalli.errors import TorchcalliError
from torchcalli.footprint import Footprint
from torchcalli.render.splats import (
    SplatConfig,
    Splats,
    as_splat_config,
    check_footprint,
    check_splats,
    splat_fields,
    unchecked_splats,
)
from torchcalli.render.windows import (
    cutoff_boxes,
    group_count,
    scatter_pixels,
    size_groups,
    splat_windows,
    window_density,
)

__all__ = ["ink_from_density", "rasterize", "render_footprint"]


def ink_from_density(density: Tensor) -> Tensor:
    """Beer-Lambert: ink = 1 - exp(-density), in [0, 1] (exactly 1 once saturated)."""
    return -torch.expm1(-density)


def _rasterize(splats: Splats, canvas: Canvas, cfg: SplatConfig) -> Tensor:
    B, G = splats.amplitude.shape
    H, W = canvas.shape
    if group_count(B * G) == 1:  # a small batch: the windows of all splats at once
        windows = splat_windows(splats, canvas, cfg)
        density = scatter_pixels(window_density(splats, windows, canvas), windows, canvas)
        return ink_from_density(density.reshape((B,) + canvas.shape))
    # one row per splat, the rows in groups of like window size
    one = Splats(*(t.reshape((B * G, 1) + t.shape[2:]) for t in splat_fields(splats)))
    box = cutoff_boxes(one, cfg.cutoff, canvas)[:, 0]  # (B G, 2, 2)
    density = splats.means.new_zeros(B * H * W + 1)
    for rows, size in size_groups(box[:, 0], box[:, 1], canvas):
        mine = Splats(*(t[rows] for t in splat_fields(one)))
        windows = splat_windows(mine, canvas, cfg, problem=rows // G, batch=B, size=size)
        values = window_density(mine, windows, canvas).reshape(-1)
        density = density.index_add(0, windows.index.reshape(-1), values)
    return ink_from_density(density[:-1].reshape((B,) + canvas.shape))


def rasterize(splats: Splats, canvas: Canvas, cfg: SplatConfig | None = None) -> Tensor:
    """Windowed rasteriser: each splat touches only the pixels near its mean.

    Args:
        splats: (B, G) splats, mm.
        canvas: the raster (H = W = ``canvas.pixels``).
        cfg: splat settings (``cutoff`` sizes the windows).
    Returns:
        (B, H, W) ink in [0, 1], differentiable in every splat parameter (not
        under torch.func transforms: the window size is read once from the data).
    """
    check_splats(splats)
    if not isinstance(canvas, Canvas):
        raise TorchcalliError(f"canvas must be a Canvas, got {type(canvas).__name__}")
    return _rasterize(splats, canvas, as_splat_config(cfg))


def render_footprint(fp: Footprint, canvas: Canvas, cfg: SplatConfig | None = None) -> Tensor:
    """Marks -> ink: :func:`footprint_splats` then :func:`rasterize`.

    Args:
        fp: marks with (B, M) fields, mm.
        canvas: the raster.
        cfg: splat settings.
    Returns:
        (B, H, W) ink in [0, 1].
    """
    check_footprint(fp)
    if not isinstance(canvas, Canvas):
        raise TorchcalliError(f"canvas must be a Canvas, got {type(canvas).__name__}")
    cfg = as_splat_config(cfg)
    return _rasterize(unchecked_splats(fp, cfg), canvas, cfg)
