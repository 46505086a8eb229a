"""Differentiable Gaussian-splat rasteriser: brush marks -> ink.

Every mark (:class:`~torchcalli.footprint.Footprint`) becomes a few anisotropic 2D
Gaussians ("splats"). Their densities add up over all marks of a problem and the
ink is ``1 - exp(-density)`` (Beer-Lambert), so overlapping marks saturate
smoothly instead of exceeding full black.

Outline condition (how amplitudes and sigmas are chosen)
--------------------------------------------------------
A splat ``rho(p) = a exp(-q/2)`` with ``q = u^2/sa^2 + v^2/sc^2`` (u along its
axis, v across) paints ink 0.5 where ``rho = ln 2``, i.e. on the ellipse
``q = 2 ln(a / ln 2)``. Each splat is given a target outline ellipse with
semi-axes ``(ra, rc)`` and

- ``sc^2 = (rc / c)^2 + b^2``: the outline is ``c`` sigmas out (``c`` =
  ``sharpness``), widened by the anti-aliasing filter ``b`` (``blur_mm``), a
  Gaussian pixel filter whose variance adds;
- level ``L = rc^2 / (2 sc^2)`` and ``a = ln 2 (exp(L) - 1)``, so the ink = 0.5
  contour across the axis is ``sc sqrt(2 ln(e^L - 1)) = rc (1 - O(e^-L / L))``:
  the blur softens the edge without moving it. The ``- 1`` makes ``a -> 0``
  (with zero slope) as the mark vanishes, so a zero-width mark paints nothing and
  has zero gradient, and a mark thinner than about a blur width fades to grey, as
  the area coverage of a sub-pixel mark does;
- along the axis the same level: ``sa^2 = ra^2 / (2 max(L, 1/2)) + b^2``, so the
  contour's half-length is ``sqrt(ra^2 + 2 L b^2)``: ``ra`` for long ellipses,
  about ``b sqrt(2 L)`` for the shortest (the blurred flat end below).

Disc (simple brush, Kwok et al.): one isotropic splat, ``ra = rc = width / 2``
(``sa = sc``), centred on the root.

Teardrop (dynamic brush, paper Fig. 3, the paper's code: a flat end of width w at
the root, a parabola ``h(s) = (w/2) sqrt(1 - s/d)`` to a tip at distance d):
``K`` nested ellipses, all tangent to the flat end. Ellipse ``k`` spans the
axis from the root to ``lam_k d`` with ``lam_k = k / (K - 1)``; the widest
ellipse of that length that fits inside the parabola and touches the root has
half-width ``(w/4) (1 + sqrt(1 - lam_k))``, the mean of the flat end's half-width
and ``h(lam_k d)`` (minimise ``(1 - lam t) / (4 t (1 - t))`` over ``t``: at
``t = 1 / (1 + sqrt(1 - lam))``). Ellipse 0 (``lam = 0``) is the flat end itself,
a line of width w softened by the blur. Each splat is centred one outline
half-length ``sa * rc / sc`` ahead of the root, so its contour touches the root.

A dense straight run of marks thus paints a band whose ink = 0.5 edge is the
root ellipses' outline, the flat end's half-width ``w/2``: neighbouring marks add
density there, which moves the edge out by about ``sc^2 ln(F) / rc`` for F
overlapping marks (``c`` large keeps this small). Measured at the defaults
(tests/test_render.py): marks every 1 mm paint a band within 2 % of w for
w = 2.4 to 8 mm (+7 % at w = 1.5 mm); marks every 0.3 mm, +2 to +7 % for
w = 3 to 8 mm, +10 % at 2.4 mm. A single teardrop's ink > 0.5 region overlaps
its outline with IoU 0.76 (w = 2.4 mm) to 0.90 (w = 8 mm).

Fast path and reference
-----------------------
:func:`rasterize` evaluates each splat only on the pixels whose centres lie in
its cut-off box: the bounding box of the ellipse where its density has fallen to
``cutoff`` (``q = 2 ln(a / cutoff)``); results are scattered into the image.
Windows come in up to :data:`SIZE_GROUPS` sizes, each fitting the largest box
among a run of the splats sorted by box size, the runs cut where the windows'
summed area is least.
:func:`rasterize_dense` of ``tests/reference.py`` evaluates every splat against every
pixel; with ``truncate=True`` it applies the same cut-off boxes and equals the
fast path, forward and backward (gsplat keeps such a pure-torch reference).
Dropping the tails changes the density of a pixel by at most ``cutoff`` per
splat.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields

import numpy as np
import torch
from torch import Tensor

from torchcalli.canvas import Canvas
from torchcalli.checks import check_ranges
from torchcalli.errors import TorchcalliError, all_true
from torchcalli.footprint import DISC, TEARDROP, Footprint

__all__ = [
    "SplatConfig",
    "Splats",
    "SplatWindows",
    "footprint_splats",
    "unchecked_splats",
    "splat_windows",
    "splats_per_mark",
    "window_density",
    "scatter_pixels",
    "rasterize",
    "cutoff_boxes",
    "in_box",
    "splat_density",
    "render_footprint",
    "SPLAT_PARAMS",
    "splat_params",
    "splat_tangents",
    "splat_jacobian",
    "params_splats",
    "MarkWindows",
    "mark_windows",
    "rasterize_jacobian",
    "ink_from_density",
    "as_splat_config",
]

_LN2 = math.log(2.0)


@dataclass
class SplatConfig:
    """How marks become Gaussians (a Hydra structured config; plain defaults).

    Attributes:
        teardrop_splats: Gaussians per teardrop mark, K >= 2 (nested ellipses
            tangent to the flat end). A disc always uses one.
        sharpness: c, the outline sits c sigmas from a splat's centre before the
            blur; larger = crisper edges and less widening where marks overlap.
        blur_mm: sigma in mm of the anti-aliasing filter added to every splat
            (the default is about a quarter pixel of the 128 px optimisation
            canvas of a 120 mm box; the ink field is defined in mm, so every
            raster samples the same field).
        cutoff: density below which a splat's tail is dropped (sets the size of
            each splat's window; each dropped tail is < cutoff per pixel).
    """

    teardrop_splats: int = 4
    sharpness: float = 5.0
    blur_mm: float = 0.25
    cutoff: float = 1e-4

    def check(self) -> None:
        """Raise a one-line :class:`TorchcalliError` naming ``splat.<field>``: a splat's
        window is sharpness sigmas wide, so both stay small for the window to fit."""
        check_ranges(
            "splat",
            self,
            {
                "teardrop_splats": (2, 64, True, True),
                "sharpness": (0.0, 100.0, False, True),
                "blur_mm": (0.0, 10.0, False, True, "mm"),
                "cutoff": (0.0, 0.5, False, True),
            },
            integers=("teardrop_splats",),
        )


def as_splat_config(cfg: SplatConfig | Mapping | None) -> SplatConfig:
    """A checked :class:`SplatConfig` from itself, a mapping (OmegaConf) or None."""
    if cfg is None:
        return SplatConfig()
    if not isinstance(cfg, SplatConfig):
        try:
            items = dict(cfg)
        except (TypeError, ValueError):
            raise TorchcalliError(
                f"splat config must be a SplatConfig or a mapping, got {type(cfg).__name__}"
            ) from None
        known = {f.name for f in fields(SplatConfig)}
        unknown = sorted(set(items) - known)
        if unknown:
            raise TorchcalliError(
                f"unknown splat config key(s) {unknown}: expected some of {sorted(known)}"
            )
        cfg = SplatConfig(**items)
    cfg.check()
    return cfg


@dataclass(frozen=True)
class Splats:
    """Anisotropic 2D Gaussians, batch first; splat ``g = i * K + k`` belongs to mark i.

    Attributes:
        means: (B, G, 2) mm, paper frame.
        axis: (B, G, 2) unit vector of the first principal axis (along the mark).
        sigma: (B, G, 2) mm, (along, across) standard deviations.
        amplitude: (B, G) peak density (dimensionless).
    """

    means: Tensor
    axis: Tensor
    sigma: Tensor
    amplitude: Tensor


def _fields(splats: Splats) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """(means, axis, sigma, amplitude), the fields in order."""
    return splats.means, splats.axis, splats.sigma, splats.amplitude


def splats_per_mark(shape: str, cfg: SplatConfig) -> int:
    """K: one splat for a disc, ``cfg.teardrop_splats`` for a teardrop."""
    return 1 if shape == DISC else int(cfg.teardrop_splats)


def _check_footprint(fp: Footprint) -> None:
    if not isinstance(fp, Footprint):
        raise TorchcalliError(f"expected a Footprint, got {type(fp).__name__}")
    if fp.shape not in (DISC, TEARDROP):
        raise TorchcalliError(f"footprint shape must be {DISC!r} or {TEARDROP!r}, got {fp.shape!r}")
    for name in ("root", "direction", "width", "length"):
        if not isinstance(getattr(fp, name), Tensor):
            raise TorchcalliError(f"footprint.{name} must be a tensor")
    if fp.root.dim() != 3 or fp.root.shape[-1] != 2:
        raise TorchcalliError(f"footprint.root must be (B, M, 2) mm, got {tuple(fp.root.shape)}")
    bm = tuple(fp.root.shape[:2])
    if tuple(fp.direction.shape) != bm + (2,):
        raise TorchcalliError(
            f"footprint.direction must be (B, M, 2) = {bm + (2,)}, got {tuple(fp.direction.shape)}"
        )
    for name in ("width", "length"):
        if tuple(getattr(fp, name).shape) != bm:
            raise TorchcalliError(
                f"footprint.{name} must be (B, M) = {bm}, got {tuple(getattr(fp, name).shape)}"
            )
    for name in ("root", "direction", "width", "length"):
        t = getattr(fp, name)
        if not t.is_floating_point():
            raise TorchcalliError(f"footprint.{name} must be a floating-point tensor")
        if not all_true(torch.isfinite(t.detach())):
            raise TorchcalliError(f"footprint.{name} contains NaN or Inf")


def unchecked_splats(fp: Footprint, cfg: SplatConfig) -> Splats:
    """The splat layout of the module docstring, check-free (works under torch.func)."""
    c, b2 = float(cfg.sharpness), float(cfg.blur_mm) ** 2
    B, M = fp.width.shape
    half = torch.relu(fp.width) / 2  # a width <= 0 paints nothing
    if fp.shape == DISC:
        var = (half / c) ** 2 + b2
        level = half**2 / (2 * var)
        sigma = var.sqrt().unsqueeze(-1).expand(B, M, 2)
        axis = torch.stack((torch.ones_like(half), torch.zeros_like(half)), dim=-1)
        return Splats(fp.root, axis, sigma, _LN2 * torch.expm1(level))
    K = int(cfg.teardrop_splats)
    dtype, device = fp.width.dtype, fp.width.device
    lam = torch.arange(K, dtype=dtype, device=device) / (K - 1)  # (K,)
    drag = torch.relu(fp.length).unsqueeze(-1)  # (B, M, 1)
    r_along = lam * drag / 2  # (B, M, K) outline half-length of ellipse k
    r_across = half.unsqueeze(-1) * (1 + torch.sqrt(1 - lam)) / 2  # inscribed half-width
    var_c = (r_across / c) ** 2 + b2
    level = r_across**2 / (2 * var_c)
    var_a = r_along**2 / (2 * level.clamp(min=0.5)) + b2
    sig_a, sig_c = var_a.sqrt(), var_c.sqrt()
    # contour half-length along = sa sqrt(2L) = sa rc / sc: the ellipse touches the root
    ahead = sig_a * r_across / sig_c
    means = fp.root.unsqueeze(2) + ahead.unsqueeze(-1) * fp.direction.unsqueeze(2)
    axis = fp.direction.unsqueeze(2).expand(B, M, K, 2)
    sigma = torch.stack((sig_a, sig_c), dim=-1)
    return Splats(
        means.reshape(B, M * K, 2),
        axis.reshape(B, M * K, 2),
        sigma.reshape(B, M * K, 2),
        (_LN2 * torch.expm1(level)).reshape(B, M * K),
    )


def splat_tangents(fp: Footprint, tangents: Footprint, cfg: SplatConfig) -> Tensor:
    """(T, B, G, 7): the forward derivative of :func:`splat_params` of
    :func:`unchecked_splats` along the marks' ``tangents`` (fields with a leading T),
    by hand: forward mode's per-op cost in torch 2.13 (see
    :meth:`~torchcalli.brush.DynamicBrush.footprint_tangents`) made this layout a
    fifth of the Jacobian's time. Teardrops only; tested against torch.func.jvp."""
    if fp.shape != TEARDROP:
        raise TorchcalliError(f"splat_tangents takes teardrop marks, got {fp.shape!r}")
    c, b2 = float(cfg.sharpness), float(cfg.blur_mm) ** 2
    K = int(cfg.teardrop_splats)
    lam = torch.arange(K, dtype=fp.width.dtype, device=fp.width.device) / (K - 1)
    half = (torch.relu(fp.width) / 2).unsqueeze(-1)  # (B, M, 1)
    dhalf = torch.where(fp.width > 0, tangents.width / 2, 0.0).unsqueeze(-1)
    drag = torch.relu(fp.length).unsqueeze(-1)
    ddrag = torch.where(fp.length > 0, tangents.length, 0.0).unsqueeze(-1)
    across = (1 + torch.sqrt(1 - lam)) / 2
    r_along, dr_along = lam * drag / 2, lam * ddrag / 2  # (..., B, M, K)
    r_across, dr_across = half * across, dhalf * across
    var_c = (r_across / c) ** 2 + b2
    dvar_c = 2 * r_across * dr_across / c**2
    level = r_across**2 / (2 * var_c)
    dlevel = (r_across * dr_across - level * dvar_c) / var_c
    floor = level.clamp(min=0.5)
    dfloor = torch.where(level >= 0.5, dlevel, 0.0)
    var_a = r_along**2 / (2 * floor) + b2
    dvar_a = (r_along * dr_along - (var_a - b2) * dfloor) / floor
    sig_a, sig_c = var_a.sqrt(), var_c.sqrt()
    dsig_a, dsig_c = dvar_a / (2 * sig_a), dvar_c / (2 * sig_c)
    ahead = sig_a * r_across / sig_c
    dahead = (dsig_a * r_across + sig_a * dr_across - ahead * dsig_c) / sig_c
    direction, ddirection = fp.direction.unsqueeze(-2), tangents.direction.unsqueeze(-2)
    dmeans = (
        tangents.root.unsqueeze(-2)
        + dahead.unsqueeze(-1) * direction
        + ahead.unsqueeze(-1) * ddirection
    )
    shape = dmeans.shape  # (T, B, M, K, 2)
    out = torch.cat(
        (
            dmeans,
            ddirection.expand(shape),
            torch.stack((dsig_a, dsig_c), dim=-1),
            (_LN2 * torch.exp(level) * dlevel).unsqueeze(-1),
        ),
        dim=-1,
    )
    return out.reshape(shape[:2] + (-1, SPLAT_PARAMS))


def splat_jacobian(fp: Footprint, tangents: Footprint, cfg: SplatConfig) -> Tensor:
    """(B, G, 7, T): :func:`splat_tangents` in the layout of :func:`rasterize_jacobian`,
    by the chain rule through a mark's six numbers (root, direction, width, length).

    The layout is linear in the marks' tangents: it is taken along the six unit
    tangents (``splat_tangents`` with T = 6), then each mark's (7 K, 6) block times
    its (6, T) tangents is one batched matmul, instead of the layout's arithmetic
    on all T tangents of every splat."""
    B, M = fp.width.shape
    T = tangents.width.shape[0]
    unit = torch.eye(6, dtype=fp.width.dtype, device=fp.width.device)[:, None, None]
    six = Footprint(
        shape=fp.shape,
        root=unit[..., 0:2].expand(6, B, M, 2),
        direction=unit[..., 2:4].expand(6, B, M, 2),
        width=unit[..., 4].expand(6, B, M),
        length=unit[..., 5].expand(6, B, M),
    )
    layout = splat_tangents(fp, six, cfg)  # (6, B, G, 7)
    K = layout.shape[2] // M
    layout = layout.reshape(6, B * M, K * SPLAT_PARAMS).permute(1, 2, 0)
    marks = torch.cat(
        (tangents.root, tangents.direction, tangents.width[..., None], tangents.length[..., None]),
        dim=-1,
    )  # (T, B, M, 6)
    rhs = torch.bmm(layout, marks.reshape(T, B * M, 6).permute(1, 2, 0))  # (B M, 7 K, T)
    return rhs.reshape(B, M * K, SPLAT_PARAMS, T)


def footprint_splats(fp: Footprint, cfg: SplatConfig | None = None) -> Splats:
    """Turn marks into Gaussians (layout and amplitudes: module docstring).

    Args:
        fp: marks with (B, M) fields, mm.
        cfg: splat settings (default :class:`SplatConfig`).
    Returns:
        :class:`Splats` with G = M * K splats per problem, K = 1 (disc) or
        ``cfg.teardrop_splats`` (teardrop); splat ``i * K + k`` belongs to mark i.
    """
    _check_footprint(fp)
    return unchecked_splats(fp, as_splat_config(cfg))


def _check_splats(splats: Splats) -> None:
    if not isinstance(splats, Splats):
        raise TorchcalliError(f"expected Splats, got {type(splats).__name__}")
    if splats.means.dim() != 3 or splats.means.shape[-1] != 2:
        raise TorchcalliError(f"splats.means must be (B, G, 2) mm, got {tuple(splats.means.shape)}")
    bg = tuple(splats.means.shape[:2])
    for name, shape in (("axis", bg + (2,)), ("sigma", bg + (2,)), ("amplitude", bg)):
        t = getattr(splats, name)
        if tuple(t.shape) != shape:
            raise TorchcalliError(f"splats.{name} must be {shape}, got {tuple(t.shape)}")
    for name in ("means", "axis", "sigma", "amplitude"):
        if not all_true(torch.isfinite(getattr(splats, name).detach())):
            raise TorchcalliError(f"splats.{name} contains NaN or Inf")
    if not all_true(splats.sigma.detach() > 0):
        raise TorchcalliError("splats.sigma must be > 0 mm")
    if not all_true(splats.amplitude.detach() >= 0):
        raise TorchcalliError("splats.amplitude must be >= 0")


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


def _group_count(rows: int) -> int:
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


def _size_groups(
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
    for end in _cheapest_runs(count, _group_count(first.shape[0])):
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


#: splat parameters in the order of :func:`splat_params`: mean x, y, axis x, y,
#: sigma along, across, amplitude
SPLAT_PARAMS = 7


def splat_params(splats: Splats) -> Tensor:
    """(B, G, 7) mean x, y (mm), axis x, y, sigma along, across (mm), amplitude."""
    return torch.cat(
        (splats.means, splats.axis, splats.sigma, splats.amplitude.unsqueeze(-1)), dim=-1
    )


def params_splats(params: Tensor) -> Splats:
    """Inverse of :func:`splat_params`: (B, G, 7) -> :class:`Splats`."""
    return Splats(params[..., 0:2], params[..., 2:4], params[..., 4:6], params[..., 6])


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
    :data:`SIZE_GROUPS` sizes, :func:`_size_groups`); the chain rule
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
        marks = Splats(*(t.reshape((B * M, K) + t.shape[2:]) for t in _fields(splats)))
        rhs = tangents.reshape(B * M, K * SPLAT_PARAMS, C)
        every = torch.arange(B * M, device=rhs.device)
        if _group_count(B * M) > 1:
            box = cutoff_boxes(marks, cfg.cutoff, canvas)  # (B M, K, 2, 2)
            groups = _size_groups(box[..., 0, :].amin(1), box[..., 1, :].amax(1), canvas)
        else:
            groups = [(every, None)]
        density = rhs.new_zeros(B * H * W + 1)
        parts = []  # per group: flat pixel index and dD (pixels, C) of its windows
        for rows, size in groups:
            mine = marks if rows is every else Splats(*(t[rows] for t in _fields(marks)))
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


def ink_from_density(density: Tensor) -> Tensor:
    """Beer-Lambert: ink = 1 - exp(-density), in [0, 1] (exactly 1 once saturated)."""
    return -torch.expm1(-density)


def _rasterize(splats: Splats, canvas: Canvas, cfg: SplatConfig) -> Tensor:
    B, G = splats.amplitude.shape
    H, W = canvas.shape
    if _group_count(B * G) == 1:  # a small batch: the windows of all splats at once
        windows = splat_windows(splats, canvas, cfg)
        density = scatter_pixels(window_density(splats, windows, canvas), windows, canvas)
        return ink_from_density(density.reshape((B,) + canvas.shape))
    # one row per splat, the rows in groups of like window size
    one = Splats(*(t.reshape((B * G, 1) + t.shape[2:]) for t in _fields(splats)))
    box = cutoff_boxes(one, cfg.cutoff, canvas)[:, 0]  # (B G, 2, 2)
    density = splats.means.new_zeros(B * H * W + 1)
    for rows, size in _size_groups(box[:, 0], box[:, 1], canvas):
        mine = Splats(*(t[rows] for t in _fields(one)))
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
    _check_splats(splats)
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
    _check_footprint(fp)
    if not isinstance(canvas, Canvas):
        raise TorchcalliError(f"canvas must be a Canvas, got {type(canvas).__name__}")
    cfg = as_splat_config(cfg)
    return _rasterize(unchecked_splats(fp, cfg), canvas, cfg)
