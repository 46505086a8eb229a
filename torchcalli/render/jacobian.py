"""The ink and its Jacobian in the splats' parameters, in closed form (no autograd).

Each mark's K splats share one window; the chain rule through the seven numbers
of a splat is one batched matmul per mark, scattered into the pixels.
"""

from __future__ import annotations

import torch
from torch import Tensor

from torchcalli.canvas import Canvas
from torchcalli.render.raster import ink_from_density
from torchcalli.render.splats import (
    SPLAT_PARAMS,
    SplatConfig,
    Splats,
    as_splat_config,
    splat_fields,
)
from torchcalli.render.windows import (
    MarkWindows,
    cutoff_boxes,
    group_count,
    mark_windows,
    size_groups,
)

__all__ = ["rasterize_jacobian"]


def _density_features(splats: Splats, windows: MarkWindows, canvas: Canvas):
    """Density (B, M, Py, Px, K) on the marks' windows, and its derivative in the splat
    parameters as features (B, M, Py, Px, 7, K) times per-splat coefficients
    (B, M, K, 7, 7): d rho_k / d s_kp = sum_f features_fk coefficients_kfp.

    rho = a e, e = exp(-q/2), q = u^2/sa^2 + v^2/sc^2, u = dx ax + dy ay,
    v = dy ax - dx ay, (dx, dy) = pixel centre - mean; with U = u/sa^2, V = v/sc^2:
    d/dmx = rho (U ax - V ay), d/dmy = rho (U ay + V ax), d/dax = -rho (U dx + V dy),
    d/day = -rho (U dy - V dx), d/dsa = rho U u / sa, d/dsc = rho V v / sc, d/da = e.
    In coordinates (x, y) from the window's first pixel centre, dx = x - mx, every one
    of these is a sum over the seven features rho U, rho V, rho U x, rho U y, rho V x,
    rho V y and e with coefficients of the splat alone, so the pixels pay for seven
    products and the seven partials are folded into the tangents, per splat.
    """
    h = canvas.mm_per_px
    B, M, Py, Px, K = windows.mask.shape
    dtype = splats.means.dtype

    def per(t: Tensor) -> Tensor:  # (B, G) -> (B, M, 1, 1, K)
        return t.reshape(B, M, 1, 1, K)

    origin = ((windows.ix[..., :1].to(dtype) + 0.5) * h, (windows.iy[..., :1].to(dtype) + 0.5) * h)
    mx = per(splats.means[..., 0]) - origin[0].reshape(B, M, 1, 1, 1)
    my = per(splats.means[..., 1]) - origin[1].reshape(B, M, 1, 1, 1)
    ax, ay = per(splats.axis[..., 0]), per(splats.axis[..., 1])
    sa, sc = per(splats.sigma[..., 0]), per(splats.sigma[..., 1])
    x = (torch.arange(Px, dtype=dtype, device=mx.device) * h).reshape(1, 1, 1, Px, 1)
    y = (torch.arange(Py, dtype=dtype, device=mx.device) * h).reshape(1, 1, Py, 1, 1)
    # u / sa and v / sc: a row part plus a column part, one full-size add each
    us = ((x - mx) * (ax / sa)) + ((y - my) * (ay / sa))
    vs = ((y - my) * (ax / sc)) - ((x - mx) * (ay / sc))
    e = torch.exp(-0.5 * (us * us + vs * vs)) * windows.mask
    amp = per(splats.amplitude)
    # written in place, features before splats (each store contiguous in K): a stack
    # of the seven was the largest copy of the Jacobian
    out = e.new_empty(B, M, Py, Px, SPLAT_PARAMS, K)
    ru, rv, rux, ruy, rvx, rvy, e_out = out.unbind(-2)
    torch.mul(e * us, amp / sa, out=ru)  # rho U
    torch.mul(e * vs, amp / sc, out=rv)  # rho V
    torch.mul(ru, x, out=rux)
    torch.mul(ru, y, out=ruy)
    torch.mul(rv, x, out=rvx)
    torch.mul(rv, y, out=rvy)
    e_out.copy_(e)
    rho = amp * e
    # coefficients (feature f, parameter p), p as splat_params: mx, my, ax, ay, sa, sc, a
    mx, my, ax, ay, sa, sc = (t.reshape(B, M, K) for t in (mx, my, ax, ay, sa, sc))
    zero, one = torch.zeros_like(mx), torch.ones_like(mx)
    coefficients = torch.stack(
        (
            torch.stack((ax, ay, mx, my, -(mx * ax + my * ay) / sa, zero, zero), -1),  # rho U
            torch.stack((-ay, ax, my, -mx, zero, -(my * ax - mx * ay) / sc, zero), -1),  # rho V
            torch.stack((zero, zero, -one, zero, ax / sa, zero, zero), -1),  # rho U x
            torch.stack((zero, zero, zero, -one, ay / sa, zero, zero), -1),  # rho U y
            torch.stack((zero, zero, zero, one, zero, -ay / sc, zero), -1),  # rho V x
            torch.stack((zero, zero, -one, zero, zero, ax / sc, zero), -1),  # rho V y
            torch.stack((zero, zero, zero, zero, zero, zero, one), -1),  # e
        ),
        dim=-2,
    )
    return rho, out, coefficients


def rasterize_jacobian(
    splats: Splats,
    tangents: Tensor,
    per_mark: int,
    canvas: Canvas,
    cfg: SplatConfig | None = None,
    compact: bool = False,
) -> tuple[Tensor, ...]:
    """Ink and its Jacobian, given the splats' Jacobian in some parameters.

    Each mark's K splats are evaluated on one window (windows in
    :data:`SIZE_GROUPS` sizes, :func:`size_groups`); the chain rule
    ``dD/dx = sum_k sum_p d rho_k / d s_p  d s_p / dx`` is one batched matmul
    per mark (inner size 7 K), scattered into the pixels the window covers.

    Args:
        splats: (B, G = M K) splats.
        tangents: (B, G, 7, C) d :func:`splat_params` / d parameters.
        per_mark: K, splats per mark.
        canvas: the raster.
        cfg: splat settings (``cutoff``).
        compact: J only on the pixels some mark's window covers (a stroke's
            windows cover a few hundred to a few thousand of the canvas' pixels;
            J is zero on all the others).
    Returns:
        ink (B, H, W), equal to :func:`rasterize` up to rounding, and
        J (B, H*W, C) = d ink / d parameters; with ``compact``, J (B, R, C) and
        pixels (B, R) long, the index in H*W of each row (H*W on the rows that pad
        a problem to the batch's largest count R; their J is 0). No autograd graph.
    """
    cfg = as_splat_config(cfg)
    H, W = canvas.shape
    B, G = splats.amplitude.shape
    C = tangents.shape[-1]
    K = per_mark
    M = G // K
    with torch.no_grad():
        # one row per mark, the rows in groups of like window size (a small batch: one)
        marks = Splats(*(t.reshape((B * M, K) + t.shape[2:]) for t in splat_fields(splats)))
        rhs = tangents.reshape(B * M, K * SPLAT_PARAMS, C)
        every = torch.arange(B * M, device=rhs.device)
        if group_count(B * M) > 1:
            box = cutoff_boxes(marks, cfg.cutoff, canvas)  # (B M, K, 2, 2)
            groups = size_groups(box[..., 0, :].amin(1), box[..., 1, :].amax(1), canvas)
        else:
            groups = [(every, None)]
        density = rhs.new_zeros(B * H * W + 1)
        parts = []  # per group: flat pixel index and dD (pixels, C) of its windows
        for rows, size in groups:
            mine = marks if rows is every else Splats(*(t[rows] for t in splat_fields(marks)))
            windows = mark_windows(mine, K, canvas, cfg, problem=rows // M, batch=B, size=size)
            n, _, Py, Px, _ = windows.mask.shape
            rho, features, coefficients = _density_features(mine, windows, canvas)
            mine_rhs = (rhs if rows is every else rhs[rows]).reshape(n, K, SPLAT_PARAMS, C)
            folded = coefficients.reshape(n, K, SPLAT_PARAMS, SPLAT_PARAMS) @ mine_rhs
            folded = folded.transpose(1, 2).reshape(n, SPLAT_PARAMS * K, C)  # features first
            lhs = features.reshape(n, Py * Px, SPLAT_PARAMS * K)
            d_win = torch.bmm(lhs, folded)  # (n, Py Px, C)
            index = windows.index.reshape(-1)
            density.index_add_(0, index, rho.sum(dim=-1).reshape(-1))
            parts.append((index, d_win.reshape(-1, C)))
        ink = ink_from_density(density[:-1]).reshape(B, H, W)
        # dD summed over the marks, each group scattered on its own (one concatenation
        # of them all was a copy as large as the windows); then d ink = exp(-D) dD, a
        # factor of the pixel alone, on the summed rows (fewer than the windows' entries)
        if not compact:
            jac = rhs.new_zeros(B * H * W + 1, C)
            for index, d_win in parts:
                jac.index_add_(0, index, d_win)
            return ink, (jac[:-1] * torch.exp(-density[:-1, None])).reshape(B, H * W, C)
        slot, pixels = _compact_rows(torch.cat([p[0] for p in parts]), B, H * W)
        jac = rhs.new_zeros(pixels.numel() + 1, C)
        for index, d_win in parts:
            jac.index_add_(0, slot[index], d_win)
        # a padding row's pixel (H*W) reads the next problem's first: its row is zero
        flat = (torch.arange(B, device=pixels.device)[:, None] * (H * W) + pixels).reshape(-1)
        jac = jac[:-1] * torch.exp(-density[flat, None])
        return ink, jac.reshape(pixels.shape + (C,)), pixels


def _compact_rows(index: Tensor, batch: int, n: int) -> tuple[Tensor, Tensor]:
    """Rows of a compact Jacobian for the flat pixel indices ``index`` (``batch * n``
    off the canvas).

    Returns:
        slot (batch * n + 1,) long: the row of every flat pixel in the compact
        (batch * R) rows, ``batch * R`` (one past the end) for a pixel no window
        covers and for the off-canvas index; pixels (batch, R) long, each row's
        pixel, ``n`` on padding rows. R, the largest count of covered pixels, is
        read from the data once (as the windows' sizes are).
    """
    device = index.device
    covered = torch.zeros(batch * n + 1, dtype=torch.bool, device=device)
    covered[index] = True
    flat = covered[:-1].nonzero()[:, 0]  # ascending: problem by problem
    problem = flat // n
    count = torch.bincount(problem, minlength=batch)
    rows = max(int(count.max()), 1) if batch else 1
    rank = torch.arange(len(flat), device=device) - (count.cumsum(0) - count)[problem]
    dest = problem * rows + rank
    slot = torch.full((batch * n + 1,), batch * rows, dtype=torch.long, device=device)
    slot[flat] = dest
    pixels = torch.full((batch * rows,), n, dtype=torch.long, device=device)
    pixels[dest] = flat - problem * n
    return slot, pixels.reshape(batch, rows)
