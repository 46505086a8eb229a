"""The dense reference rasteriser: every splat against every pixel, plain torch.

The package's fast paths (:func:`torchcalli.render.rasterize` and the windowed
Jacobians) are tested against it, and ``benchmarks/bench_simulator.py`` times it
as their baseline.
"""

from __future__ import annotations

import torch
from torch import Tensor

from torchcalli.canvas import Canvas
from torchcalli.render import (
    SplatConfig,
    Splats,
    as_splat_config,
    cutoff_boxes,
    in_box,
    ink_from_density,
    splat_density,
)


def rasterize_dense(
    splats: Splats,
    canvas: Canvas,
    cfg: SplatConfig | None = None,
    *,
    truncate: bool = True,
) -> Tensor:
    """Reference rasteriser for tests: every splat against every pixel.

    Args:
        splats: (B, G) splats, mm.
        canvas: the raster.
        cfg: splat settings.
        truncate: apply the same cut-off boxes as :func:`rasterize` (then both
            agree to rounding); False keeps every tail.
    Returns:
        (B, H, W) ink; works under torch.func transforms (jacfwd, vmap).
    """
    cfg = as_splat_config(cfg)
    centers = canvas.pixel_centers(splats.means.device, splats.means.dtype)  # (H, W, 2)
    px = centers[..., 0].reshape(1, 1, -1)
    py = centers[..., 1].reshape(1, 1, -1)
    dx = px - splats.means[..., :1]  # (B, G, H*W)
    dy = py - splats.means[..., 1:]
    rho = splat_density(splats, dx, dy)
    if truncate:
        box = cutoff_boxes(splats, cfg.cutoff, canvas)  # (B, G, 2, 2)
        first, last = box[..., 0, :].unsqueeze(-2), box[..., 1, :].unsqueeze(-2)
        idx = torch.arange(canvas.pixels, device=splats.means.device)
        in_x = in_box(idx, first[..., 0], last[..., 0], canvas.pixels)  # (B, G, W)
        in_y = in_box(idx, first[..., 1], last[..., 1], canvas.pixels)  # (B, G, H)
        inside = (in_y.unsqueeze(-1) & in_x.unsqueeze(-2)).flatten(-2)
        rho = torch.where(inside, rho, torch.zeros_like(rho))
    B = splats.amplitude.shape[0]
    return ink_from_density(rho.sum(dim=1).reshape((B,) + canvas.shape))


def relax_dense(target: Tensor, start: Tensor, k: float) -> Tensor:
    """Reference for :meth:`DynamicBrush._relax`: the whole run as one (M, M) matmul.

    Paper eqs. (6), (7): s_i = k s_(i-1) + (1 - k) target_i, s_0 = start, written as
    s = target L^T + start k^i with L_ij = (1 - k) k^(i-j) (1 <= j <= i): the
    brush's own path before it went in blocks (memory M^2).

    Args:
        target: (B, M) mm; start: (B,) mm.
    Returns:
        (B, M) mm.
    """
    m = target.shape[1]
    i = torch.arange(m, device=target.device)
    lag = i[:, None] - i[None, :]
    use = (lag >= 0) & (i[None, :] >= 1)
    full = torch.full((m, m), k, dtype=target.dtype, device=target.device)
    lower = torch.where(use, (1.0 - k) * full.pow(lag.clamp(min=0)), torch.zeros_like(full))
    carry = torch.full((m,), k, dtype=target.dtype, device=target.device).pow(i)
    return target @ lower.T + start[:, None] * carry


class ForwardMode:
    """A brush without tangents of its own: ``render_jacobian`` takes torch.func.jvp
    through it, the reference of a brush's ``footprint_tangents``."""

    def __init__(self, brush):
        self.brush, self.kind = brush, brush.kind

    def initial_state(self, points):
        return self.brush.initial_state(points)

    def footprints(self, points, init_state=None):
        return self.brush.footprints(points, init_state)
