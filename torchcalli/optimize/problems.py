"""The (stroke, order) least-squares problems of eq. (17), their bounds, for any solver."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import torch
from torch import Tensor

from torchcalli.canvas import Canvas
from torchcalli.chars import Character
from torchcalli.config import OptimizeConfig
from torchcalli.optimize.configure import DTYPES, Setup
from torchcalli.optimize.objective import objective
from torchcalli.render import SplatConfig
from torchcalli.simulate import render_points
from torchcalli.traj import (
    INITS,
    ONE_PIECE,
    OrderBatch,
    corner_breaks,
    nodes_from_median,
    piece_columns,
)

__all__ = [
    "ProblemSet",
    "Problems",
    "bounds",
    "build_problems",
    "character_problems",
    "pixel_error",
    "problem_set",
    "raised_restart",
    "stroke_breaks",
]


@dataclass(frozen=True)
class Problems:
    """A batch of (stroke, order) problems; B rows."""

    batch: OrderBatch
    breaks: tuple[tuple[float, ...], ...]  # per problem, its pieces (torchcalli.traj)
    x0: Tensor  # (B, 3 (Nmax+1)) flattened nodes
    reference: Tensor  # (B, H, W)
    sqrt_beta: Tensor  # (B, Nmax+1) zero at padded nodes
    sqrt_gamma: Tensor  # (B, Nmax+1) the tether's, zero at padded nodes
    init_state: Tensor | None  # (B, 7) or None (freshly dipped)
    stroke: Tensor  # (B,) long index into the flat list of strokes
    order: Tensor  # (B,) long


#: The fewest dense samples a piece of a stroke split at its corners spans, and its
#: shortest length in mm: the last 2-5 mm of a median often zigzag (笔's sixth
#: stroke), and such pieces cost solve time for no visible ink (思: 9.0 s at 3 mm,
#: 6.8 s at 5 mm, IoU 0.950 and 0.944 at 512 px).
PIECE_SAMPLES = 3
PIECE_MM = 5.0


def stroke_breaks(median: Tensor, opt: OptimizeConfig) -> tuple[float, ...]:
    """Where a stroke's median is split into pieces (:func:`torchcalli.traj.corner_breaks`)."""
    return corner_breaks(median, opt.split_angle, PIECE_SAMPLES / (opt.samples - 1), PIECE_MM)


def build_problems(
    medians: Sequence[Tensor],
    references: Tensor,
    strokes: Sequence[int],
    opt: OptimizeConfig,
    init_state: Tensor | None,
    device: torch.device,
) -> Problems:
    rows_stroke, rows_order, rows_breaks = [], [], []
    for s in strokes:  # a stroke split at its corners tries the piece orders instead
        cut = stroke_breaks(medians[s], opt)
        for n in opt.orders if cut == ONE_PIECE else opt.piece_orders:
            rows_stroke.append(s)
            rows_order.append(n)
            rows_breaks.append(cut)
    dtype = DTYPES[opt.dtype]
    batch = OrderBatch.build(
        rows_order, opt.samples, breaks=rows_breaks, dtype=dtype, device=device
    )
    width = batch.n_max + 1
    x0 = torch.zeros(len(rows_order), 3, width, dtype=dtype, device=device)
    beta = torch.zeros(len(rows_order), width, dtype=dtype, device=device)
    spacing, z0 = INITS[opt.init]
    z0 = opt.z0 if z0 is None else z0
    for b, (s, n, cut) in enumerate(zip(rows_stroke, rows_order, rows_breaks, strict=True)):
        k = piece_columns(n, cut)
        x0[b, :, :k] = nodes_from_median(medians[s], n, z0, cut, spacing).to(x0)
        beta[b, :k] = opt.beta
        beta[b, k - 1] += opt.beta_end
    stroke = torch.tensor(rows_stroke, dtype=torch.long, device=device)
    state = None if init_state is None else init_state.to(x0).expand(len(rows_order), -1)
    return Problems(
        batch=batch,
        breaks=tuple(rows_breaks),
        x0=x0.reshape(len(rows_order), -1),
        reference=references.to(device=device, dtype=dtype)[stroke],
        sqrt_beta=beta.sqrt(),
        sqrt_gamma=batch.mask.to(dtype) * opt.tether**0.5,
        init_state=state,
        stroke=stroke,
        order=torch.tensor(rows_order, dtype=torch.long, device=device),
    )


#: How far beyond the character box a node may go, as a share of the box's side: a
#: stroke's marks reach the box from there, farther out they paint nothing it sees.
PAGE_MARGIN = 0.1

#: How far a node's x and y may move from the start (the median, or the coarse
#: solution): a piece of a stroke the optimiser lifts off the paper paints nothing,
#: and without it its nodes went to the page's corners (笔, tested).
NODE_REACH_MM = 15.0


def bounds(prob: Problems, opt: OptimizeConfig, size_mm: float) -> tuple[Tensor, Tensor, Tensor]:
    """(lower, upper, active) (B, P): x and y on the page, the box of side ``size_mm``
    and :data:`PAGE_MARGIN` around it (without, a stroke the model cannot match is
    cheapest painted nowhere: an LM run on 乱 with running-dry ink sent one 0.8 m off,
    out of the arm's reach), and no farther than :data:`NODE_REACH_MM` from where they
    started; z between the paper and the deepest press."""
    b, p = prob.x0.shape
    n1 = p // 3
    start = prob.x0.reshape(b, 3, n1).to(torch.float32)
    lower = (start - NODE_REACH_MM).clamp(min=-PAGE_MARGIN * size_mm)
    upper = (start + NODE_REACH_MM).clamp(max=(1 + PAGE_MARGIN) * size_mm)
    lower[:, 2] = 0.0  # the brush stays on or above the paper at the nodes
    upper[:, 2] = opt.z_max  # no deeper than the deepest calibrated press
    active = prob.batch.mask[:, None, :].expand(b, 3, n1)
    return lower.reshape(b, p), upper.reshape(b, p), active.reshape(b, p)


@dataclass(frozen=True)
class ProblemSet:
    """The (stroke, order) least-squares problems of a character, for any solver.

    Attributes:
        residual: residual(x (b, P), index (b,) long) -> r (b, R): eq. (17) as
            residuals, pixel differences then sqrt(beta_k) z_k.
        jacobian: jacobian(x, index) -> (r (b, R'), J (b, R', P)), the fast path: the
            pixels the marks' windows cover, one residual for all the others (its J
            row zero) and the z terms, so J^T J, J^T r and |r| are the full ones.
        x0: (B, P) initial node values, flattened (B, 3, Nmax+1).
        lower, upper: (B, P) box bounds (:func:`bounds`).
        active: (B, P) bool, False at padded nodes.
        stroke, order: (B,) long, which stroke and order each problem is.
        restart: ``lm.solve``'s restart (:func:`raised_restart`), or None
            (``optimize.restart_from_lower`` false).
    """

    residual: Callable
    jacobian: Callable
    x0: Tensor
    lower: Tensor
    upper: Tensor
    active: Tensor
    stroke: Tensor
    order: Tensor
    restart: Callable | None = None


def problem_set(prob: Problems, su: Setup) -> ProblemSet:
    residual, jacobian = objective(prob, su.brush, su.canvas, su.splat)
    lower, upper, active = bounds(prob, su.opt, su.canvas.size_mm)
    restart = raised_restart(prob) if su.opt.restart_from_lower else None
    return ProblemSet(
        residual, jacobian, prob.x0, lower, upper, active, prob.stroke, prob.order, restart
    )


def raised_restart(prob: Problems) -> Callable:
    """``lm.solve``'s restart: a stopped problem whose cost is above that of a lower
    order of its stroke (the same pieces) starts again from that order's current
    solution, raised to its own order.

    A polynomial of order n is one of every higher order, so the raised nodes draw
    the same dense trajectory (least squares on the samples, exact up to rounding):
    only the z and tether terms differ, and the solver takes the start only where its
    cost is lower. On 思, 9 of the 45 problems restart and the summed cost falls
    from 198.5 to 188.3 (``benchmarks/bench_optimize.py``'s problems; when this was
    written, with other window groups, 14 and 201.6 to 184.1: the fifth stroke's
    order 7 had stopped at 4.96, its order 5 at 1.86).
    """
    ids: dict[tuple[float, ...], int] = {}
    cut = torch.tensor([ids.setdefault(b, len(ids)) for b in prob.breaks], device=prob.x0.device)
    # (B, B): [b, s], s a lower order of b's stroke, in the same pieces
    lower = (prob.stroke[:, None] == prob.stroke[None, :]) & (cut[:, None] == cut[None, :])
    lower &= prob.order[None, :] < prob.order[:, None]
    matrix, mask = prob.batch.matrix, prob.batch.mask  # (B, M, K), (B, K)

    def restart(x: Tensor, cost: Tensor, rows: Tensor) -> tuple[Tensor, Tensor]:
        best, src = torch.where(lower[rows], cost[None, :], torch.inf).min(dim=1)
        keep = (best < cost[rows]).nonzero()[:, 0]
        rows, src = rows[keep], src[keep]
        n1 = mask.shape[1]
        dense = torch.einsum("bmk,bck->bmc", matrix[src], x[src].reshape(len(src), 3, n1))
        # pinv, not lstsq: a padded column of the matrix is zero (rank deficient)
        nodes = torch.linalg.pinv(matrix[rows].double()) @ dense.double()  # (c, K, 3)
        nodes = nodes.mT.to(x.dtype) * mask[rows, None, :]
        return rows, nodes.reshape(len(rows), 3 * n1)

    return restart


def character_problems(character: Character, su: Setup) -> ProblemSet:
    """All strokes x orders of a freshly dipped character as one :class:`ProblemSet`."""
    prob = build_problems(
        character.medians_mm(su.canvas),
        character.stroke_masks(su.canvas),
        list(range(len(character))),
        su.opt,
        None,
        su.device,
    )
    return problem_set(prob, su)


def pixel_error(prob: Problems, x: Tensor, brush, canvas: Canvas, splat: SplatConfig) -> Tensor:
    """(B,) sum of squared pixel differences, and the images (B, H, W)."""
    b = len(x)
    nodes = x.reshape(b, 3, -1)
    with torch.no_grad():
        img = render_points(
            prob.batch.dense(nodes), brush, canvas, init_state=prob.init_state, splat=splat
        )
    return ((img - prob.reference) ** 2).sum((-2, -1)), img
