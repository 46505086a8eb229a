"""Pseudospectral stroke trajectories: CGL nodes, barycentric interpolation, order batches.

A stroke is three Chebyshev polynomials x(t), y(t), z(t) of order N, stored by
their values at the N + 1 Chebyshev-Gauss-Lobatto nodes (paper eq. (12)); the
decision variables of one problem are ``nodes`` (3, N+1) mm, flattened as
``nodes.reshape(3 * (N+1))`` (all x nodes, then all y, then all z; paper eq. (17)).

Time: the stroke runs over normalised time tau in [0, 1]; Chebyshev time is
t = 1 - 2 tau, so node k = 0 (t = 1) is the start of the stroke and node N
(t = -1) its end. The M dense samples are evenly spaced in tau, and evaluating
them is one matmul with a fixed barycentric matrix (M, N+1) (paper eq. (13)).

Pieces: a stroke whose median turns sharply (a hook, a corner) can be split there
into P pieces over tau intervals [b_i, b_(i+1)] (``breaks`` b_0 = 0 < ... < b_P =
1), each its own order-N CGL polynomial. Neighbouring pieces share the node at
their junction, so position is continuous: P N + 1 node columns, piece i owning
columns i N .. i N + N. ``breaks = (0, 1)`` is the one polynomial above.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch import Tensor

from torchcalli.errors import TorchcalliError

__all__ = [
    "MIN_ORDER",
    "MAX_ORDER",
    "cgl_nodes",
    "barycentric_weights",
    "sample_taus",
    "interpolation_matrix",
    "OrderBatch",
    "ONE_PIECE",
    "check_breaks",
    "corner_breaks",
    "piece_columns",
    "piece_matrix",
    "nodes_from_median",
    "SPACINGS",
    "INITS",
]

#: Polynomial orders tried for every stroke (paper, section V-E: 3 to 8).
MIN_ORDER = 3
MAX_ORDER = 8

#: The breaks of a stroke that is one polynomial.
ONE_PIECE = (0.0, 1.0)


def _check_count(name: str, value: int, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise TorchcalliError(f"{name} must be a whole number, got {value!r}")
    if value < low:
        raise TorchcalliError(f"{name} must be >= {low}, got {value}")
    return value


def cgl_nodes(
    n: int, *, dtype: torch.dtype = torch.float64, device: torch.device | str | None = None
) -> Tensor:
    """Chebyshev-Gauss-Lobatto nodes t_k = cos(pi k / N), k = 0..N (paper eq. (12)).

    Computed as sin(pi (N - 2k) / (2N)), equal in exact arithmetic, so that the
    nodes are exactly antisymmetric and the middle node of an even order is 0.

    Args:
        n: polynomial order N >= 1.
    Returns:
        (N+1,) nodes, decreasing from 1 to -1.
    """
    _check_count("order n", n, 1)
    k = torch.arange(n + 1, dtype=torch.float64)
    t = torch.sin(math.pi * (n - 2.0 * k) / (2.0 * n))
    return t.to(dtype=dtype, device=device)


def barycentric_weights(
    n: int, *, dtype: torch.dtype = torch.float64, device: torch.device | str | None = None
) -> Tensor:
    """Barycentric weights of the CGL nodes (paper eq. (14)).

    Args:
        n: polynomial order N >= 1.
    Returns:
        (N+1,) w_k = (-1)^k, halved at k = 0 and k = N.
    """
    _check_count("order n", n, 1)
    w = torch.ones(n + 1, dtype=torch.float64)
    w[1::2] = -1.0
    w[0] *= 0.5
    w[-1] *= 0.5
    return w.to(dtype=dtype, device=device)


def sample_taus(
    m: int, *, dtype: torch.dtype = torch.float64, device: torch.device | str | None = None
) -> Tensor:
    """Normalised stroke times of the dense samples.

    Args:
        m: number of samples M >= 2.
    Returns:
        (M,) tau_j = j / (M - 1) in [0, 1], evenly spaced; Chebyshev time is 1 - 2 tau.
    """
    _check_count("number of samples m", m, 2)
    j = torch.arange(m, dtype=torch.float64)
    return (j / (m - 1)).to(dtype=dtype, device=device)


def _chebyshev_times(m: int) -> Tensor:
    """(M,) float64 t_j = 1 - 2 tau_j, computed as (M - 1 - 2j) / (M - 1) so t = 0 is exact."""
    j = torch.arange(m, dtype=torch.float64)
    return (m - 1 - 2.0 * j) / (m - 1)


def interpolation_matrix(
    n: int,
    m: int,
    *,
    dtype: torch.dtype = torch.float64,
    device: torch.device | str | None = None,
) -> Tensor:
    """Barycentric interpolation matrix from CGL node values to dense samples.

    Row j holds w_k / (t_j - t_k) / sum_l w_l / (t_j - t_l) (paper eq. (13)), so
    ``matrix @ values`` evaluates the degree-N interpolant at the sample times.
    Where a sample time equals a node the row is one-hot (the formula's pole is
    never evaluated). Built in float64, then cast.

    Args:
        n: polynomial order N >= 1.
        m: number of samples M >= 2.
    Returns:
        (M, N+1) matrix; every row sums to 1.
    """
    _check_count("order n", n, 1)
    _check_count("number of samples m", m, 2)
    return _barycentric_rows(n, _chebyshev_times(m)).to(dtype=dtype, device=device)


def _barycentric_rows(n: int, t: Tensor) -> Tensor:
    """(M, N+1) float64 rows of eq. (13) at Chebyshev times t (M,)."""
    diff = t[:, None] - cgl_nodes(n)[None, :]  # (M, N+1)
    hit = diff == 0
    # A sample on a node gets that node's one-hot row; elsewhere eq. (13) is regular.
    safe = torch.where(hit, torch.ones_like(diff), diff)
    terms = barycentric_weights(n)[None, :] / safe
    rows = terms / terms.sum(dim=1, keepdim=True)
    on_node = hit.any(dim=1, keepdim=True)
    return torch.where(on_node, hit.to(rows.dtype), rows)


def check_breaks(breaks: Sequence[float]) -> tuple[float, ...]:
    """``breaks`` as floats, refused unless they rise strictly from 0 to 1."""
    b = tuple(float(v) for v in breaks)
    if (
        len(b) < 2
        or b[0] != 0.0
        or b[-1] != 1.0
        or any(u >= v for u, v in zip(b, b[1:], strict=False))
    ):
        raise TorchcalliError(f"breaks must rise strictly from 0 to 1, got {breaks!r}")
    return b


def piece_columns(n: int, breaks: Sequence[float]) -> int:
    """P N + 1: the node columns of a stroke of P pieces of order N."""
    return (len(breaks) - 1) * n + 1


def piece_matrix(
    n: int,
    m: int,
    breaks: Sequence[float],
    *,
    dtype: torch.dtype = torch.float64,
    device: torch.device | str | None = None,
) -> Tensor:
    """Interpolation matrix of a stroke in pieces (module docstring).

    Sample j (tau_j = j / (M - 1)) lies in the piece i with b_i <= tau_j < b_(i+1)
    (the last sample in the last piece) and is interpolated from that piece's
    columns at its local Chebyshev time 1 - 2 (tau_j - b_i) / (b_(i+1) - b_i).

    Args:
        n: order N of every piece.
        m: number of samples M >= 2.
        breaks: (P+1,) rising from 0 to 1; ``ONE_PIECE`` gives
            :func:`interpolation_matrix`.
    Returns:
        (M, P N + 1) matrix; every row sums to 1.
    """
    b = check_breaks(breaks)
    if b == ONE_PIECE:
        return interpolation_matrix(n, m, dtype=dtype, device=device)
    _check_count("order n", n, 1)
    _check_count("number of samples m", m, 2)
    edges = torch.tensor(b, dtype=torch.float64)
    tau = sample_taus(m)
    piece = (torch.searchsorted(edges, tau, right=True) - 1).clamp(0, len(b) - 2)
    out = torch.zeros(m, piece_columns(n, b), dtype=torch.float64)
    for i in range(len(b) - 1):
        rows = piece == i
        local = (tau[rows] - edges[i]) / (edges[i + 1] - edges[i])
        out[rows, i * n : i * n + n + 1] = _barycentric_rows(n, 1.0 - 2.0 * local)
    return out.to(dtype=dtype, device=device)


def corner_breaks(
    median_mm: Tensor, split_angle_deg: float, min_share: float = 0.0, min_mm: float = 0.0
) -> tuple[float, ...]:
    """Where to split a stroke: its median's corners.

    A vertex of the median polyline where the direction turns by more than
    ``split_angle_deg`` is a corner; the breaks are the corners' arc-length
    fractions along the median. Nodes from :func:`nodes_from_median` with these
    breaks put a junction node on every corner. A corner closer than
    ``min_share`` of the median's length, or than ``min_mm``, to the previous
    break or to the end is left out: two vertices of one turn, the jitter of a
    median's last millimetres, a piece no dense sample would fall in.

    Args:
        median_mm: (P, 2) mm, the median polyline, P >= 2.
        split_angle_deg: degrees; 180 never splits.
        min_share: the shortest piece, as a share of the median's length.
        min_mm: the shortest piece in mm.
    Returns:
        (0, ..., 1), ``ONE_PIECE`` where no vertex turns that sharply.
    """
    pts = median_mm.detach().to(torch.float64).cpu()
    seg = pts[1:] - pts[:-1]
    length = torch.linalg.vector_norm(seg, dim=1)
    keep = length > 0  # repeated points turn nowhere
    seg, length = seg[keep], length[keep]
    cum = torch.cumsum(length, dim=0)
    if len(seg) < 2:  # a straight median turns nowhere
        return ONE_PIECE
    cos = (seg[1:] * seg[:-1]).sum(1) / (length[1:] * length[:-1])
    turn = torch.rad2deg(torch.arccos(cos.clamp(-1.0, 1.0)))
    shortest = max(min_share, min_mm / float(cum[-1]))
    kept = [0.0]
    for v in (cum[:-1] / cum[-1])[turn > split_angle_deg].tolist():
        if v - kept[-1] >= shortest and 1.0 - v >= shortest:
            kept.append(v)
    return (*kept, 1.0)


@dataclass(frozen=True)
class OrderBatch:
    """A batch of (stroke, order) problems padded to the widest.

    Attributes:
        orders: (B,) long, the order N of each problem (of each of its pieces).
        mask: (B, Nmax+1) bool, True for a problem's real node columns 0..P N
            (``Nmax + 1`` is the widest problem's ``piece_columns``).
        matrix: (B, M, Nmax+1) interpolation matrices; columns of padded nodes are 0,
            so padded node values never reach the samples.
    """

    orders: Tensor
    mask: Tensor
    matrix: Tensor

    @classmethod
    def build(
        cls,
        orders: Sequence[int],
        m: int,
        *,
        breaks: Sequence[Sequence[float]] | None = None,
        dtype: torch.dtype = torch.float32,
        device: torch.device | str | None = None,
    ) -> OrderBatch:
        """Stack the interpolation matrices of ``orders`` for ``m`` samples.

        Args:
            orders: B polynomial orders, each in MIN_ORDER..MAX_ORDER.
            m: number of dense samples M >= 2.
            breaks: per problem, the breaks of its pieces (:func:`piece_matrix`);
                None: every problem one piece.
        Returns:
            The batch, on ``device`` in ``dtype``.
        """
        orders = list(orders)
        if not orders:
            raise TorchcalliError("OrderBatch needs at least one order")
        for n in orders:
            if isinstance(n, bool) or not isinstance(n, int) or not MIN_ORDER <= n <= MAX_ORDER:
                raise TorchcalliError(
                    f"polynomial orders must be whole numbers in {MIN_ORDER}..{MAX_ORDER}, "
                    f"got {n!r}"
                )
        _check_count("number of samples m", m, 2)
        breaks = [ONE_PIECE] * len(orders) if breaks is None else [tuple(b) for b in breaks]
        if len(breaks) != len(orders):
            raise TorchcalliError(f"{len(breaks)} breaks for {len(orders)} orders")
        rows = list(zip(orders, breaks, strict=True))
        width = max(piece_columns(n, cut) for n, cut in rows)
        matrix = torch.zeros(len(orders), m, width, dtype=torch.float64)
        mask = torch.zeros(len(orders), width, dtype=torch.bool)
        made = {(n, cut): piece_matrix(n, m, cut) for n, cut in set(rows)}
        for b, key in enumerate(rows):
            k = made[key].shape[1]
            matrix[b, :, :k] = made[key]
            mask[b, :k] = True
        return cls(
            orders=torch.tensor(orders, dtype=torch.long, device=device),
            mask=mask.to(device=device),
            matrix=matrix.to(dtype=dtype, device=device),
        )

    @property
    def n_max(self) -> int:
        """Node columns of the widest problem, less one (its order Nmax if one piece)."""
        return self.mask.shape[1] - 1

    @property
    def num_samples(self) -> int:
        """Number of dense samples M."""
        return self.matrix.shape[1]

    def dense(self, nodes: Tensor) -> Tensor:
        """Dense samples of every problem.

        Args:
            nodes: (B, 3, Nmax+1) mm, x, y, z values at the CGL nodes (padded
                entries are ignored).
        Returns:
            (B, M, 3) mm, the trajectory at the sample times.
        """
        b, _, k = self.matrix.shape
        if nodes.ndim != 3 or tuple(nodes.shape) != (b, 3, k):
            raise TorchcalliError(
                f"nodes must have shape (B, 3, Nmax+1) = ({b}, 3, {k}), got {tuple(nodes.shape)}"
            )
        return torch.einsum("bmk,bck->bmc", self.matrix.to(nodes.dtype), nodes)


#: How nodes are placed along a median: at equal arc length, or (the authors' code,
#: Wang et al. 2020) at equal parameter time per median segment.
SPACINGS = ("arc", "segment")

#: ``optimize.init`` -> (node spacing, press depth in mm; None: ``optimize.z0``). w20:
#: the authors' code, z = 1.8 x 2.5 x 100 / 8 / 10000 m = 5.625 mm.
INITS = {"median": ("arc", None), "w20": ("segment", 5.625)}


def nodes_from_median(
    median_mm: Tensor,
    n: int,
    z0: float,
    breaks: Sequence[float] = ONE_PIECE,
    spacing: str = "arc",
) -> Tensor:
    """Initial node values from a stroke's median polyline (paper, section V-F).

    x, y are taken at arc length s_k = L tau_k along the polyline, tau_k = (1 - t_k) / 2,
    so node 0 is the median's first point and node N its last; z is the constant z0.
    In pieces, piece i's nodes sit at tau = b_i + (b_(i+1) - b_i) (1 - t_k) / 2: a
    junction lands on the median at its break (a corner, from :func:`corner_breaks`).
    With ``spacing="segment"`` each of the P - 1 segments takes an equal share of tau
    whatever its length (the authors' code): node k at segment index tau_k (P - 1).

    Args:
        median_mm: (P, 2) mm, the median polyline in the paper frame, P >= 2.
        n: polynomial order N >= 1 (of each piece).
        z0: initial press depth in mm.
        breaks: (0, ..., 1) of the pieces; default one polynomial.
        spacing: ``"arc"`` or ``"segment"`` (:data:`SPACINGS`).
    Returns:
        (3, P N + 1) mm node values in the dtype and device of ``median_mm``.
    """
    _check_count("order n", n, 1)
    if not isinstance(median_mm, Tensor) or median_mm.ndim != 2 or median_mm.shape[1] != 2:
        shape = tuple(median_mm.shape) if isinstance(median_mm, Tensor) else type(median_mm)
        raise TorchcalliError(f"median must be a (P, 2) tensor of mm, got {shape}")
    if not median_mm.is_floating_point():
        raise TorchcalliError(f"median must be a floating-point tensor, got {median_mm.dtype}")
    if median_mm.shape[0] < 2:
        raise TorchcalliError(f"median needs at least 2 points, got {median_mm.shape[0]}")
    if not bool(torch.isfinite(median_mm).all()):
        raise TorchcalliError("median contains NaN or infinite coordinates")
    if not isinstance(z0, (int, float)) or not math.isfinite(z0):
        raise TorchcalliError(f"z0 must be a finite number of mm, got {z0!r}")
    if spacing not in SPACINGS:
        raise TorchcalliError(f"node spacing must be one of {SPACINGS}, got {spacing!r}")
    pts = median_mm.to(torch.float64)
    seg = torch.linalg.vector_norm(pts[1:] - pts[:-1], dim=1)  # (P-1,)
    if spacing == "segment":  # every segment one unit long: tau maps to segment index
        seg = torch.ones_like(seg)
    cum = torch.cat((seg.new_zeros(1), torch.cumsum(seg, dim=0)))  # (P,)
    b = torch.tensor(check_breaks(breaks), dtype=torch.float64)
    local = (1.0 - cgl_nodes(n)) / 2.0  # (N+1,) from 0 to 1
    tau = torch.cat([b[:1]] + [b[i] + (b[i + 1] - b[i]) * local[1:] for i in range(len(b) - 1)])
    s = tau * cum[-1]
    # segment holding each target arc length; zero-length segments are never chosen
    idx = torch.searchsorted(cum, s, right=True).sub(1).clamp(0, pts.shape[0] - 2)
    length = seg[idx]
    frac = torch.where(length > 0, (s - cum[idx]) / torch.where(length > 0, length, 1.0), 0.0)
    frac = frac.clamp(0.0, 1.0)
    xy = pts[idx] + frac[:, None] * (pts[idx + 1] - pts[idx])  # (N+1, 2)
    z = torch.full((len(tau),), float(z0), dtype=torch.float64)
    out = torch.stack((xy[:, 0], xy[:, 1], z))
    return out.to(dtype=median_mm.dtype, device=median_mm.device)
