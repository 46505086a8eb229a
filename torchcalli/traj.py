"""Pseudospectral stroke trajectories: CGL nodes, barycentric interpolation, order batches.

A stroke is three Chebyshev polynomials x(t), y(t), z(t) of order N, stored by
their values at the N + 1 Chebyshev-Gauss-Lobatto nodes (paper eq. (12)); the
decision variables of one problem are ``nodes`` (3, N+1) mm, flattened as
``nodes.reshape(3 * (N+1))`` (all x nodes, then all y, then all z; paper eq. (17)).

Time: the stroke runs over normalised time tau in [0, 1]; Chebyshev time is
t = 1 - 2 tau, so node k = 0 (t = 1) is the start of the stroke and node N
(t = -1) its end. The M dense samples are evenly spaced in tau, and evaluating
them is one matmul with a fixed barycentric matrix (M, N+1) (paper eq. (13)).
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
    "sample_times",
    "interpolation_matrix",
    "OrderBatch",
    "nodes_from_median",
]

#: Polynomial orders tried for every stroke (paper, section V-E: 3 to 8).
MIN_ORDER = 3
MAX_ORDER = 8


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


def sample_times(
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
    t_nodes = cgl_nodes(n)
    w = barycentric_weights(n)
    t = _chebyshev_times(m)
    diff = t[:, None] - t_nodes[None, :]  # (M, N+1)
    hit = diff == 0
    # A sample on a node gets that node's one-hot row; elsewhere eq. (13) is regular.
    safe = torch.where(hit, torch.ones_like(diff), diff)
    terms = w[None, :] / safe
    rows = terms / terms.sum(dim=1, keepdim=True)
    on_node = hit.any(dim=1, keepdim=True)
    rows = torch.where(on_node, hit.to(rows.dtype), rows)
    return rows.to(dtype=dtype, device=device)


@dataclass(frozen=True)
class OrderBatch:
    """A batch of (stroke, order) problems padded to the largest order.

    Attributes:
        orders: (B,) long, the order N of each problem (MIN_ORDER..MAX_ORDER).
        mask: (B, Nmax+1) bool, True for a problem's real nodes 0..N.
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
        dtype: torch.dtype = torch.float32,
        device: torch.device | str | None = None,
    ) -> OrderBatch:
        """Stack the interpolation matrices of ``orders`` for ``m`` samples.

        Args:
            orders: B polynomial orders, each in MIN_ORDER..MAX_ORDER.
            m: number of dense samples M >= 2.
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
        n_max = max(orders)
        matrix = torch.zeros(len(orders), m, n_max + 1, dtype=torch.float64)
        mask = torch.zeros(len(orders), n_max + 1, dtype=torch.bool)
        by_order = {n: interpolation_matrix(n, m) for n in set(orders)}
        for b, n in enumerate(orders):
            matrix[b, :, : n + 1] = by_order[n]
            mask[b, : n + 1] = True
        return cls(
            orders=torch.tensor(orders, dtype=torch.long, device=device),
            mask=mask.to(device=device),
            matrix=matrix.to(dtype=dtype, device=device),
        )

    @property
    def n_max(self) -> int:
        """Largest order Nmax of the batch."""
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


def nodes_from_median(median_mm: Tensor, n: int, z0: float) -> Tensor:
    """Initial node values from a stroke's median polyline (paper, section V-F).

    x, y are taken at arc length s_k = L tau_k along the polyline, tau_k = (1 - t_k) / 2,
    so node 0 is the median's first point and node N its last; z is the constant z0.

    Args:
        median_mm: (P, 2) mm, the median polyline in the paper frame, P >= 2.
        n: polynomial order N >= 1.
        z0: initial press depth in mm (the paper's code: 2.25 mm).
    Returns:
        (3, N+1) mm node values in the dtype and device of ``median_mm``.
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
    pts = median_mm.to(torch.float64)
    seg = torch.linalg.vector_norm(pts[1:] - pts[:-1], dim=1)  # (P-1,)
    cum = torch.cat((seg.new_zeros(1), torch.cumsum(seg, dim=0)))  # (P,)
    tau = (1.0 - cgl_nodes(n)) / 2.0  # (N+1,) from 0 to 1
    s = tau * cum[-1]
    # segment holding each target arc length; zero-length segments are never chosen
    idx = torch.searchsorted(cum, s, right=True).sub(1).clamp(0, pts.shape[0] - 2)
    length = seg[idx]
    frac = torch.where(length > 0, (s - cum[idx]) / torch.where(length > 0, length, 1.0), 0.0)
    frac = frac.clamp(0.0, 1.0)
    xy = pts[idx] + frac[:, None] * (pts[idx + 1] - pts[idx])  # (N+1, 2)
    z = torch.full((n + 1,), float(z0), dtype=torch.float64)
    out = torch.stack((xy[:, 0], xy[:, 1], z))
    return out.to(dtype=median_mm.dtype, device=median_mm.device)
