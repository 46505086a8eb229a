"""Orchestration: every character's strokes x orders solved, the best order kept, the Results.

When every stroke starts from a freshly dipped brush (the default schedule), all
strokes x orders are independent and solved in one LM batch; otherwise a stroke
not dipped starts from stroke s-1's chosen final state, so the strokes run in
order, each batched over its orders (:mod:`torchcalli.schedule`).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, replace

import torch
import torch.nn.functional as F
from torch import Tensor

from torchcalli import lm
from torchcalli.canvas import Canvas
from torchcalli.chars import Character, load_character
from torchcalli.errors import TorchcalliError
from torchcalli.optimize.configure import Setup, aimed_references, schedule_of, setup
from torchcalli.optimize.evaluate import character_metrics, dense, render_strokes
from torchcalli.optimize.problems import (
    Problems,
    build_problems,
    pixel_error,
    problem_set,
    stroke_breaks,
)
from torchcalli.optimize.progress import Progress
from torchcalli.optimize.result import Result
from torchcalli.simulate import next_state, stroke_footprints
from torchcalli.traj import ONE_PIECE, piece_columns

__all__ = [
    "initial_result",
    "optimize_character",
    "optimize_characters",
    "optimize_loaded",
]


def solve_problems(prob: Problems, su: Setup, progress) -> tuple[Tensor, lm.LMInfo]:
    ps = problem_set(prob, su)
    return lm.solve(
        ps.residual,
        ps.x0,
        jacobian=ps.jacobian,
        lower=ps.lower,
        upper=ps.upper,
        active=ps.active,
        cfg=su.solver,
        callback=progress,
        restart=ps.restart,
    )


@dataclass(frozen=True)
class Solved:
    """Every solved problem of a run, concatenated over the LM batches."""

    x: Tensor  # (B, P)
    x0: Tensor  # (B, P)
    stroke: Tensor  # (B,) global stroke index
    order: Tensor  # (B,)
    error: Tensor  # (B,) final sum of squared pixel differences
    cost: Tensor  # (B, T+1)
    iterations: Tensor  # (B,)
    converged: Tensor  # (B,)
    restarts: Tensor  # (B,) restarts from a lower order (lm.LMInfo.restarts)
    reasons: list[str]
    breaks: tuple[tuple[float, ...], ...]  # (B,) each problem's pieces


def refine(prob: Problems, x: Tensor, info: lm.LMInfo, fine, label: str, writer):
    """The second, finer pass of coarse to fine: the same problems on ``fine`` = (its
    Setup, the references on its canvas), started from the coarse solution ``x``.

    Returns:
        x, the LM info (cost: the coarse history, then the fine one, in its own
        larger units; iterations of both passes) and the fine pixel error.
    """
    fine_su, fine_refs = fine
    prob_f = replace(prob, x0=x, reference=fine_refs.to(prob.reference)[prob.stroke])
    x_f, info_f = solve_problems(
        prob_f, fine_su, Progress(f"{label} fine", prob_f, writer, tag="cost_fine")
    )
    merged = replace(
        info_f,
        cost=torch.cat((info.cost, info_f.cost), dim=1),
        iterations=info.iterations + info_f.iterations,
        accepted=info.accepted + info_f.accepted,
        restarts=info.restarts + info_f.restarts,
    )
    err, _ = pixel_error(prob_f, x_f, fine_su.brush, fine_su.canvas, fine_su.splat)
    return x_f, merged, err


#: An LM batch of its own costs about as much a solver iteration as this many problem
#: node columns more in a batch (fitted to measured times: docs/bench_optimize.md):
#: narrower strokes join a wider batch while padding them costs less.
BATCH_COLUMNS = 128


def width_groups(medians, opt) -> list[list[int]]:
    """Freshly dipped strokes grouped into LM batches by their problems' node columns.

    A batch pads every problem to its widest (a stroke in three pieces of order 5
    has 16 columns, one polynomial of order 8 has 9), and the Jacobian's cost goes
    with the columns; from the widest down, the strokes of a narrower width join the
    batch before them when padding their problems costs fewer than
    :data:`BATCH_COLUMNS` columns, else they start a batch."""
    widths: dict[int, list[int]] = {}
    rows: dict[int, int] = {}
    for s, median in enumerate(medians):
        cut = stroke_breaks(median, opt)
        orders = opt.orders if cut == ONE_PIECE else opt.piece_orders
        w = max(piece_columns(n, cut) for n in orders)
        widths.setdefault(w, []).append(s)
        rows[w] = rows.get(w, 0) + len(orders)
    groups: list[list[int]] = []
    top = 0  # the width of the batch being filled
    for w in sorted(widths, reverse=True):
        if groups and rows[w] * (top - w) < BATCH_COLUMNS:
            groups[-1] += widths[w]
        else:
            groups.append(list(widths[w]))
            top = w
    return [sorted(g) for g in groups]


def solve_all(medians, references, dipped, su: Setup, writer, solve: bool, fine=None) -> Solved:
    """Solve every (stroke, order) problem; ``dipped`` (one flag per stroke) from the schedules.

    ``fine``: (Setup, references) of a finer canvas to solve again on (:func:`refine`);
    the best order of a stroke is then the one of least pixel error there.
    """
    batched = all(dipped)
    if batched and su.opt.batch_by_width:  # every stroke freshly dipped: a batch a width
        groups = width_groups(medians, su.opt)
    elif batched:  # or all strokes x orders in one batch
        groups = [list(range(len(medians)))]
    else:  # a stroke not dipped starts from stroke s-1's final state: strokes in order
        groups = [[s] for s in range(len(medians))]
    parts, state = [], None
    for g, strokes in enumerate(groups):
        if dipped[strokes[0]]:
            state = None
        prob = build_problems(medians, references, strokes, su.opt, state, su.device)
        label = f"[{len(prob.x0)} problems]" if batched else f"[stroke {g + 1}/{len(groups)}]"
        if solve:
            progress = Progress(label, prob, writer)
            x, info = solve_problems(prob, su, progress)
        else:
            x, info = prob.x0, unsolved_info(prob, su)
        if solve and fine is not None:
            x, info, err = refine(prob, x, info, fine, label, writer)
        else:
            err, _ = pixel_error(prob, x, su.brush, su.canvas, su.splat)
        if not batched:
            best = err.argmin()
            points = prob.batch.dense(x.reshape(len(x), 3, -1))[best : best + 1]
            start = None if prob.init_state is None else prob.init_state[best : best + 1]
            state = next_state(su.brush.footprints(points, init_state=start)[1])
        parts.append((prob, x, info, err))
    t_max = max(info.cost.shape[1] for _, _, info, _ in parts)
    width = max(p.x0.shape[1] for p, *_ in parts)

    def pad(c: Tensor) -> Tensor:
        return torch.cat([c, c[:, -1:].expand(-1, t_max - c.shape[1])], dim=1)

    def widen(x: Tensor) -> Tensor:  # (b, 3 K) nodes -> (b, 3 K_max), zero columns
        return F.pad(x.reshape(len(x), 3, -1), (0, (width - x.shape[1]) // 3)).flatten(1)

    return Solved(
        x=torch.cat([widen(x) for _, x, _, _ in parts]),
        x0=torch.cat([widen(p.x0) for p, *_ in parts]),
        stroke=torch.cat([p.stroke for p, *_ in parts]),
        order=torch.cat([p.order for p, *_ in parts]),
        error=torch.cat([e for *_, e in parts]),
        cost=torch.cat([pad(info.cost) for _, _, info, _ in parts]),
        iterations=torch.cat([info.iterations for _, _, info, _ in parts]),
        converged=torch.cat([info.converged for _, _, info, _ in parts]),
        restarts=torch.cat([info.restarts for _, _, info, _ in parts]),
        reasons=sum((info.reason_names() for _, _, info, _ in parts), []),
        breaks=sum((p.breaks for p, *_ in parts), ()),
    )


def character_result(
    character: Character, strokes: range, solved: Solved, su: Setup, timings
) -> Result:
    """The Result of one character whose global stroke indices are ``strokes``."""
    opt = su.opt
    mine = [(solved.stroke == s).nonzero().flatten() for s in strokes]
    rows = torch.stack([cand[solved.error[cand].argmin()] for cand in mine])  # (S,)
    problems = torch.cat(mine)
    S = len(character)
    cut = tuple(solved.breaks[r] for r in rows.tolist())
    orders = solved.order[rows]
    # Nmax + 1 columns, as before pieces, or as many as the widest chosen stroke's
    n1 = max(
        [max(opt.orders) + 1]
        + [piece_columns(n, c) for n, c in zip(orders.tolist(), cut, strict=True)]
    )

    def chosen(x: Tensor) -> Tensor:  # (B, 3 K) -> the rows' (S, 3, n1), zero padded
        x = x[rows].reshape(S, 3, -1)
        return F.pad(x, (0, max(n1 - x.shape[-1], 0)))[..., :n1]

    nodes, nodes0 = chosen(solved.x), chosen(solved.x0)
    traj = dense(nodes, orders, opt.draw_samples, cut)
    schedule = schedule_of(character, su)
    with torch.no_grad():
        states = stroke_footprints(traj, su.brush, schedule)[1]
    times = schedule.times(traj)  # the robot's writing program times the samples alike
    reference = character.stroke_masks(su.canvas).to(su.device)
    initial = render_strokes(nodes0, orders, su, opt.samples, su.canvas, schedule, cut)
    optimized = render_strokes(nodes, orders, su, opt.samples, su.canvas, schedule, cut)
    metrics = character_metrics(
        character, su, nodes, nodes0, orders, cut, reference, initial, optimized, schedule
    )
    metrics["pixel_error"] = {
        "initial": float(((initial - reference) ** 2).sum()),
        "optimized": float(((optimized - reference) ** 2).sum()),
    }
    for s, (row, cand) in enumerate(zip(rows.tolist(), mine, strict=True)):
        metrics["strokes"][s].update(
            pixel_error=float(solved.error[row]),
            iterations=int(solved.iterations[row]),
            stop=solved.reasons[row],
            pixel_error_by_order={
                str(int(solved.order[b])): float(solved.error[b]) for b in cand.tolist()
            },
        )
    reasons = [solved.reasons[b] for b in problems.tolist()]
    metrics["problems"] = {
        "count": len(problems),
        "converged": int(solved.converged[problems].sum()),
        "restarted": int(solved.restarts[problems].sum()),
        "iterations_max": int(solved.iterations[problems].max()),
        "stop_reasons": {r: reasons.count(r) for r in sorted(set(reasons))},
    }
    metrics["time_s"] = timings
    return Result(
        char=character.char,
        orders=orders,
        nodes=nodes.detach(),
        initial_nodes=nodes0,
        trajectory=traj.detach(),
        times=times.detach(),
        states=states.detach(),
        reference=reference,
        initial=initial,
        optimized=optimized,
        cost=solved.cost[problems],
        problem_stroke=solved.stroke[problems] - strokes.start,
        problem_order=solved.order[problems],
        metrics=metrics,
        breaks=cut,
        brush=su.app.brush,
        schedule=schedule,
    )


def optimize_loaded(
    characters: list[Character], su: Setup, writer=None, references: list[Tensor] | None = None
) -> list[Result]:
    """Optimise loaded characters with a :func:`setup`; one LM batch when dipping.

    Args:
        references: per character (S, H, W) stroke images to paint on the
            optimisation canvas instead of the glyph's (e.g. another simulation's
            strokes); None: the glyphs. Metrics still compare with the glyphs.
    """
    return run_characters(characters, su, writer, solve=True, references=references)


def initial_result(character: Character, su: Setup) -> Result:
    """The Result of the initial trajectories from the medians, nothing optimised."""
    return run_characters([character], su, None, solve=False)[0]


def run_characters(
    characters: list[Character], su: Setup, writer, solve: bool, references=None
) -> list[Result]:
    t0 = time.perf_counter()
    given = references
    medians, refs, dipped, spans = [], [], [], []
    for c, ch in enumerate(characters):
        spans.append(range(len(medians), len(medians) + len(ch)))
        medians += ch.medians_mm(su.canvas)
        ref = ch.stroke_masks(su.canvas) if references is None else references[c].cpu()
        if tuple(ref.shape) != (len(ch), *su.canvas.shape):
            raise TorchcalliError(
                f"references of {ch.char} must be (S, H, W) = ({len(ch)}, {su.canvas.pixels}, "
                f"{su.canvas.pixels}), got {tuple(ref.shape)}"
            )
        refs.append(aimed_references(ref.float(), su, su.canvas))
        dipped += schedule_of(ch, su).dipped
    references = torch.cat(refs).to(su.device)
    fine = None
    if solve and su.opt.refine_pixels:
        fine = fine_setup(characters, None if given is None else refs, su)
    t_setup = time.perf_counter() - t0
    solved = solve_all(medians, references, dipped, su, writer, solve, fine)
    t_solve = time.perf_counter() - t0 - t_setup
    results = []
    for ch, span in zip(characters, spans, strict=True):
        timings = {"setup": t_setup, "solve": t_solve}
        results.append(character_result(ch, span, solved, su, timings))
    total = time.perf_counter() - t0
    for r in results:
        r.metrics["time_s"]["finish"] = total - t_setup - t_solve
        r.metrics["time_s"]["total"] = total
    return results


def fine_setup(characters: list[Character], refs: list[Tensor] | None, su: Setup):
    """(Setup, references) on the ``optimize.refine_pixels`` canvas: the glyphs drawn
    there (``refs`` None), or the references given on the canvas, resampled."""
    canvas = Canvas(size_mm=su.canvas.size_mm, pixels=su.opt.refine_pixels)
    fine_su = replace(su, canvas=canvas)
    if refs is None:
        fine = [
            aimed_references(ch.stroke_masks(canvas).float(), fine_su, canvas) for ch in characters
        ]
    else:
        fine = [
            F.interpolate(r[None].cpu(), size=canvas.shape, mode="bilinear").clamp(0, 1)[0]
            for r in refs
        ]
    return fine_su, torch.cat(fine).to(su.device)


def unsolved_info(prob: Problems, su: Setup) -> lm.LMInfo:
    err, _ = pixel_error(prob, prob.x0, su.brush, su.canvas, su.splat)
    b = len(err)
    zeros = torch.zeros(b, dtype=torch.long, device=err.device)
    return lm.LMInfo(
        cost=(0.5 * err)[:, None],
        iterations=zeros,
        converged=torch.zeros(b, dtype=torch.bool, device=err.device),
        reason=zeros,
        lambda_=torch.full((b,), su.solver.lambda_init, device=err.device),
        accepted=zeros,
        restarts=zeros,
    )


def optimize_character(char: str, cfg=None, writer=None) -> Result:
    """Optimise one character's strokes at every order; the best order per stroke wins.

    Args:
        char: the character (``思``), ``U+601D`` or hex ``601d``.
        cfg: an :class:`~torchcalli.config.AppConfig`, a Hydra/OmegaConf config of
            the same shape, or None for the defaults.
        writer: optional TensorBoard ``SummaryWriter`` for cost curves.
    Returns:
        The :class:`Result`, tensors on the configured device.
    """
    return optimize_characters([char], cfg, writer=writer)[0]


def optimize_characters(chars: Sequence[str], cfg=None, writer=None) -> list[Result]:
    """Optimise several characters in one batch of all their strokes and orders."""
    if isinstance(chars, str):
        chars = list(chars)
    if not chars:
        raise TorchcalliError("no characters to optimise")
    su = setup(cfg)
    characters = [load_character(c, source=su.app.data.source) for c in chars]
    return optimize_loaded(characters, su, writer)
