"""A result's strokes drawn again, on the optimisation or the evaluation canvas, and scored."""

from __future__ import annotations

import torch
from torch import Tensor

from torchcalli.canvas import Canvas
from torchcalli.chars import Character
from torchcalli.optimize.configure import Setup
from torchcalli.optimize.metrics import composite, iou
from torchcalli.optimize.result import Result
from torchcalli.schedule import Schedule
from torchcalli.simulate import simulate
from torchcalli.traj import OrderBatch

__all__ = ["character_metrics", "dense", "render_result", "render_strokes"]


def dense(nodes: Tensor, orders: Tensor, m: int, breaks=None) -> Tensor:
    """(S, 3, Nmax+1) nodes of mixed orders (and pieces: ``breaks`` per stroke, None:
    one each) -> (S, M, 3) dense samples."""
    batch = OrderBatch.build(
        orders.tolist(), m, breaks=breaks, dtype=nodes.dtype, device=nodes.device
    )
    # the chosen strokes may all be narrower than the padded width; those columns are zero
    return batch.dense(nodes[..., : batch.n_max + 1])


def render_strokes(
    nodes: Tensor,
    orders: Tensor,
    su: Setup,
    m: int,
    canvas: Canvas,
    schedule: Schedule,
    breaks=None,
) -> Tensor:
    """Stroke images (S, H, W) of one character, dipping as its schedule says."""
    with torch.no_grad():
        points = dense(nodes, orders, m, breaks)
        return simulate(points, su.brush, canvas, splat=su.splat, schedule=schedule)


def character_metrics(
    character, su, nodes, nodes0, orders, breaks, reference, initial, optimized, schedule
) -> dict:
    eval_canvas = su.app.canvas.eval_canvas()
    ref512 = character.stroke_masks(eval_canvas).to(su.device)
    m = su.opt.draw_samples
    init512 = render_strokes(nodes0, orders, su, m, eval_canvas, schedule, breaks)
    opt512 = render_strokes(nodes, orders, su, m, eval_canvas, schedule, breaks)
    iou_i, iou_o = iou(initial, reference), iou(optimized, reference)
    return {
        "char": character.char,
        "codepoint": character.codepoint,
        "brush": su.app.brush.kind,
        "sim2real_effects": [e.describe(v.tolist()) | {"name": e.name} for e, v in su.effects],
        "schedule": schedule.to_dict(),
        "iou": {
            "initial": float(iou(composite(initial), composite(reference))),
            "optimized": float(iou(composite(optimized), composite(reference))),
        },
        "iou_512": {
            "initial": float(iou(composite(init512), composite(ref512))),
            "optimized": float(iou(composite(opt512), composite(ref512))),
        },
        "strokes": [
            {
                "order": int(orders[s]),
                "pieces": len(breaks[s]) - 1,
                "iou": float(iou_o[s]),
                "iou_initial": float(iou_i[s]),
                "iou_512": float(iou(opt512[s], ref512[s])),
            }
            for s in range(len(orders))
        ],
    }


def render_result(result: Result, character: Character, su: Setup) -> dict[str, Tensor]:
    """Images of a result on the evaluation canvas (``canvas.eval_pixels``).

    Returns:
        ``reference``, ``initial``, ``optimized``: (H, W) character images, and
        ``*_strokes``: (S, H, W) per-stroke images, ink in [0, 1].
    """
    canvas = su.app.canvas.eval_canvas()
    ref = character.stroke_masks(canvas).to(su.device)
    m = su.opt.draw_samples
    cut, when = result.stroke_breaks(), result.schedule
    init = render_strokes(result.initial_nodes, result.orders, su, m, canvas, when, cut)
    opt = render_strokes(result.nodes, result.orders, su, m, canvas, when, cut)
    return {
        "reference": composite(ref),
        "initial": composite(init),
        "optimized": composite(opt),
        "reference_strokes": ref,
        "initial_strokes": init,
        "optimized_strokes": opt,
    }
