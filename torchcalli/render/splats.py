"""Brush marks -> splats: each mark becomes a few anisotropic 2D Gaussians.

The amplitudes and sigmas put each splat's ink = 0.5 contour on the mark's
outline; the derivation follows (the figures measured on it are in
docs/how_it_works.md).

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
overlapping marks (``c`` large keeps this small).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import torch
from torch import Tensor

from torchcalli.checks import as_config, check_ranges
from torchcalli.errors import TorchcalliError, all_true
from torchcalli.footprint import DISC, TEARDROP, Footprint

__all__ = [
    "SplatConfig",
    "as_splat_config",
    "Splats",
    "splat_fields",
    "splats_per_mark",
    "check_footprint",
    "unchecked_splats",
    "splat_tangents",
    "splat_jacobian",
    "footprint_splats",
    "check_splats",
    "SPLAT_PARAMS",
    "splat_params",
    "params_splats",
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
    cfg = as_config(SplatConfig, cfg, "splat config")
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


def splat_fields(splats: Splats) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """(means, axis, sigma, amplitude), the fields in order."""
    return splats.means, splats.axis, splats.sigma, splats.amplitude


def splats_per_mark(shape: str, cfg: SplatConfig) -> int:
    """K: one splat for a disc, ``cfg.teardrop_splats`` for a teardrop."""
    return 1 if shape == DISC else int(cfg.teardrop_splats)


def check_footprint(fp: Footprint) -> None:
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
    check_footprint(fp)
    return unchecked_splats(fp, as_splat_config(cfg))


def check_splats(splats: Splats) -> None:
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
