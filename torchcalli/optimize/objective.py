"""The objective of one batch of (stroke, order) problems (paper eq. (17)), for the LM.

``|V(X) - I|^2 + sum_k beta_k z_k^2 + gamma |xy_k - xy_k(start)|^2``: ``V`` the
virtual brush's image of the stroke drawn along the Chebyshev trajectory with
node values ``X``, ``I`` the stroke's reference image; the last term, not the
paper's, a weak tether of every node to where it started (``optimize.tether``):
it holds a node that paints nothing, where nothing else would. The Jacobian is
the rasteriser's fast one (:func:`torchcalli.simulate.render_jacobian`), on the
pixels the marks can reach.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import torch
from torch import Tensor

from torchcalli.canvas import Canvas
from torchcalli.render import SplatConfig
from torchcalli.simulate import render_jacobian, render_points
from torchcalli.traj import OrderBatch

if TYPE_CHECKING:
    from torchcalli.optimize.problems import Problems

__all__ = ["objective"]


def take_batch(batch: OrderBatch, index: Tensor) -> OrderBatch:
    """The rows ``index`` of an :class:`~torchcalli.traj.OrderBatch`."""
    return OrderBatch(
        orders=batch.orders[index], mask=batch.mask[index], matrix=batch.matrix[index]
    )


def objective(
    prob: Problems, brush, canvas: Canvas, splat: SplatConfig
) -> tuple[Callable, Callable]:
    """residual(x, index) and jacobian(x, index) of eq. (17) for the LM solver.

    Neither refuses a point far off the page: the start was checked when the
    problems were built, and a wild trial step only costs more, so the solver
    rejects it (a refusal there would fail every problem of the batch)."""
    n1 = prob.batch.n_max + 1

    def pieces(x: Tensor, index: Tensor):
        nodes = x.reshape(len(index), 3, n1)
        batch = take_batch(prob.batch, index)
        state = None if prob.init_state is None else prob.init_state[index]
        return nodes, batch, state

    start = prob.x0.reshape(len(prob.x0), 3, n1)[:, :2]

    def regulariser(nodes: Tensor, index: Tensor) -> Tensor:  # (b, 3 (Nmax+1))
        z = prob.sqrt_beta[index] * nodes[:, 2, :]
        xy = prob.sqrt_gamma[index, None] * (nodes[:, :2] - start[index])
        return torch.cat((z, xy.flatten(1)), dim=1)

    def residual(x: Tensor, index: Tensor) -> Tensor:
        nodes, batch, state = pieces(x, index)
        img = render_points(
            batch.dense(nodes), brush, canvas, init_state=state, splat=splat, check=False
        )
        r_img = (img - prob.reference[index]).reshape(len(index), -1)
        return torch.cat([r_img, regulariser(nodes, index)], dim=1)

    def jacobian(x: Tensor, index: Tensor) -> tuple[Tensor, Tensor]:
        # the pixels the marks' windows cover, where J is nonzero, and one residual for
        # all the others (its J row zero): J^T J, J^T r and |r| are the full canvas'
        nodes, batch, state = pieces(x, index)
        img, j_img, pixels = render_jacobian(
            nodes, batch, brush, canvas, init_state=state, splat=splat, check=False, compact=True
        )
        b = len(index)
        diff = (img - prob.reference[index]).reshape(b, -1)
        diff = torch.cat((diff, diff.new_zeros(b, 1)), dim=1)  # column H*W: padding rows
        near = diff.gather(1, pixels)
        covered = torch.zeros_like(diff, dtype=torch.bool).scatter_(1, pixels, True)
        far = (diff.square() * ~covered).sum(1, keepdim=True).sqrt()
        j_reg = torch.zeros(b, 3 * n1 + 1, 3 * n1, dtype=j_img.dtype, device=j_img.device)
        k = torch.arange(n1, device=x.device)
        j_reg[:, 1 + k, 2 * n1 + k] = prob.sqrt_beta[index]  # z terms
        j_reg[:, 1 + n1 + k, k] = prob.sqrt_gamma[index]  # x tethers
        j_reg[:, 1 + 2 * n1 + k, n1 + k] = prob.sqrt_gamma[index]  # y tethers
        r = torch.cat([near, far, regulariser(nodes, index)], dim=1)
        return r, torch.cat([j_img, j_reg], dim=1)

    return residual, jacobian
