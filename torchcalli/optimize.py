"""Character optimisation: every stroke at every polynomial order in one LM batch.

The objective of one (stroke, order) problem is the paper's eq. (17):
``|V(X) - I|^2 + sum_k beta_k z_k^2``, with ``V`` the virtual brush's image of
the stroke drawn along the Chebyshev trajectory with node values ``X`` and ``I``
the stroke's reference image. Per stroke, the order with the smallest final pixel
error wins (paper, section V-E).

The writing schedule (:mod:`torchcalli.schedule`) says which strokes start from a
freshly dipped brush. When every stroke does (default), all strokes x orders are
independent and solved in one batch; otherwise a stroke not dipped starts from
stroke s-1's chosen final state, so the strokes run in order, each batched over
its orders.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import Tensor

from torchcalli import lm
from torchcalli.brush import build_brush
from torchcalli.canvas import Canvas
from torchcalli.chars import Character, load_character
from torchcalli.config import AppConfig, OptimizeConfig, resolve_device, to_app_config
from torchcalli.errors import TorchcalliError
from torchcalli.io import atomic_write, check_complete, load_torch
from torchcalli.render import SplatConfig
from torchcalli.schedule import Schedule
from torchcalli.simulate import render_jacobian, render_points, simulate, stroke_footprints
from torchcalli.traj import MAX_ORDER, MIN_ORDER, OrderBatch, nodes_from_median

__all__ = [
    "OptimizeConfig",
    "Result",
    "setup",
    "ProblemSet",
    "character_problems",
    "optimize_character",
    "optimize_characters",
    "optimize_loaded",
    "initial_result",
    "render_result",
    "iou",
    "composite",
]

log = logging.getLogger("torchcalli")

DTYPES = {"float32": torch.float32, "float64": torch.float64}


def _validate(opt: OptimizeConfig, solver: lm.LMConfig) -> None:
    orders = list(opt.orders)
    if not orders:
        raise TorchcalliError("optimize.orders is empty: give orders between 3 and 8, e.g. [3,4,5]")
    bad = [n for n in orders if not isinstance(n, int) or not MIN_ORDER <= n <= MAX_ORDER]
    if bad:
        raise TorchcalliError(
            f"optimize.orders {bad} out of range: polynomial orders are {MIN_ORDER} to {MAX_ORDER}"
        )
    if len(set(orders)) != len(orders):
        raise TorchcalliError(f"optimize.orders {orders} has repeated orders")
    for name in ("samples", "draw_samples"):
        if getattr(opt, name) < 2:
            raise TorchcalliError(f"optimize.{name} must be >= 2, got {getattr(opt, name)}")
    if not (math.isfinite(opt.z_max) and opt.z_max > 0):
        raise TorchcalliError(
            f"optimize.z_max must be > 0 mm (bounds are 0 <= z <= z_max), got {opt.z_max}"
        )
    if not 0 <= opt.z0 <= opt.z_max:
        raise TorchcalliError(
            f"optimize.z0 = {opt.z0} mm is outside the bounds [0, z_max = {opt.z_max}] mm"
        )
    if opt.dtype not in DTYPES:
        raise TorchcalliError(f"optimize.dtype must be one of {sorted(DTYPES)}, got {opt.dtype!r}")
    if opt.beta < 0 or opt.beta_end < 0:
        raise TorchcalliError("optimize.beta and optimize.beta_end must be >= 0")


# --------------------------------------------------------------------------- metrics


def iou(ink: Tensor, reference: Tensor) -> Tensor:
    """Intersection over union of ink > 0.5 against reference > 0.5.

    Args:
        ink, reference: (..., H, W) in [0, 1].
    Returns:
        (...) IoU; 1 where both are empty.
    """
    a, b = ink > 0.5, reference > 0.5
    inter = (a & b).sum((-2, -1)).float()
    union = (a | b).sum((-2, -1)).float()
    return torch.where(union > 0, inter / union.clamp_min(1), torch.ones_like(union))


def composite(strokes: Tensor) -> Tensor:
    """Stack stroke images (S, H, W) into the character (H, W): ink = 1 - prod(1 - ink_s)."""
    return 1.0 - torch.prod(1.0 - strokes.clamp(0, 1), dim=0)


# --------------------------------------------------------------------------- result


@dataclass(frozen=True)
class Result:
    """The optimised character, as tensors on the configured device.

    Attributes:
        char: the character.
        orders: (S,) long, chosen polynomial order per stroke.
        nodes: (S, 3, Nmax+1) mm, CGL node values of the chosen order (padded columns 0).
        initial_nodes: (S, 3, Nmax+1) mm, the nodes the optimisation started from.
        trajectory: (S, M, 3) mm, dense commanded brush trajectory in the paper frame
            (``M = draw_samples``), what :func:`torchcalli.simulate` takes.
        times: (S, M) s, time stamps of ``trajectory`` from the schedule (3-D arc
            length at the writing speed, as the robot writes it).
        states: (S, M, 7) brush states (x, y, z, w, d, o, theta) along ``trajectory``.
        reference, initial, optimized: (S, H, W) stroke images on the optimisation canvas.
        cost: (B, T+1) LM cost history of every (stroke, order) problem.
        problem_stroke, problem_order: (B,) long, which stroke and order each problem is.
        metrics: plain-JSON summary (IoU, pixel errors, iterations, timings).
    """

    char: str
    orders: Tensor
    nodes: Tensor
    initial_nodes: Tensor
    trajectory: Tensor
    times: Tensor
    states: Tensor
    reference: Tensor
    initial: Tensor
    optimized: Tensor
    cost: Tensor
    problem_stroke: Tensor
    problem_order: Tensor
    metrics: dict

    @property
    def schedule(self) -> Schedule:
        """The writing schedule the strokes were optimised for (``metrics["schedule"]``)."""
        if "schedule" not in self.metrics:  # a result written before schedules: dipped always
            return Schedule(dipped=(True,) * len(self.orders))
        return Schedule.from_dict(self.metrics["schedule"])

    def node_list(self) -> list[Tensor]:
        """Per stroke, its (3, N_s+1) node values."""
        return [self.nodes[s, :, : int(n) + 1] for s, n in enumerate(self.orders)]

    def to_dict(self) -> dict:
        return {f: getattr(self, f) for f in self.__dataclass_fields__}

    def save(self, path: str | Path) -> Path:
        """Write the result as a ``torch.save`` dict of tensors (atomically)."""
        data = {
            k: v.detach().cpu() if isinstance(v, Tensor) else v for k, v in self.to_dict().items()
        }
        return atomic_write(path, lambda p: torch.save(data, p))

    @classmethod
    def load(cls, path: str | Path, map_location: str | torch.device = "cpu") -> Result:
        """Read a result written by :meth:`save`; refused in a run marked ``INCOMPLETE``."""
        check_complete(Path(path).parent)
        data = load_torch(path, map_location)
        if not isinstance(data, dict):
            raise TorchcalliError(f"{path} is not a torchcalli result (not a dict)")
        missing = set(cls.__dataclass_fields__) - set(data)
        if missing:
            raise TorchcalliError(f"{path} is not a torchcalli result (missing {sorted(missing)})")
        return cls(**{k: data[k] for k in cls.__dataclass_fields__})


# --------------------------------------------------------------------------- problems


@dataclass(frozen=True)
class _Problems:
    """A batch of (stroke, order) problems; B rows."""

    batch: OrderBatch
    x0: Tensor  # (B, 3 (Nmax+1)) flattened nodes
    reference: Tensor  # (B, H, W)
    sqrt_beta: Tensor  # (B, Nmax+1) zero at padded nodes
    init_state: Tensor | None  # (B, 7) or None (freshly dipped)
    stroke: Tensor  # (B,) long index into the flat list of strokes
    order: Tensor  # (B,) long


def _take_batch(batch: OrderBatch, index: Tensor) -> OrderBatch:
    return OrderBatch(
        orders=batch.orders[index], mask=batch.mask[index], matrix=batch.matrix[index]
    )


def _build_problems(
    medians: Sequence[Tensor],
    references: Tensor,
    strokes: Sequence[int],
    opt: OptimizeConfig,
    init_state: Tensor | None,
    device: torch.device,
) -> _Problems:
    orders = list(opt.orders)
    n_max = max(orders)
    rows_stroke = [s for s in strokes for _ in orders]
    rows_order = [n for _ in strokes for n in orders]
    dtype = DTYPES[opt.dtype]
    batch = OrderBatch.build(rows_order, opt.samples, dtype=dtype, device=device)
    x0 = torch.zeros(len(rows_order), 3, n_max + 1, dtype=dtype, device=device)
    beta = torch.zeros(len(rows_order), n_max + 1, dtype=dtype, device=device)
    for b, (s, n) in enumerate(zip(rows_stroke, rows_order, strict=True)):
        x0[b, :, : n + 1] = nodes_from_median(medians[s], n, opt.z0).to(x0)
        beta[b, : n + 1] = opt.beta
        beta[b, n] += opt.beta_end
    stroke = torch.tensor(rows_stroke, dtype=torch.long, device=device)
    state = None if init_state is None else init_state.to(x0).expand(len(rows_order), -1)
    return _Problems(
        batch=batch,
        x0=x0.reshape(len(rows_order), -1),
        reference=references.to(device=device, dtype=dtype)[stroke],
        sqrt_beta=beta.sqrt(),
        init_state=state,
        stroke=stroke,
        order=torch.tensor(rows_order, dtype=torch.long, device=device),
    )


def _objective(
    prob: _Problems, brush, canvas: Canvas, splat: SplatConfig
) -> tuple[Callable, Callable]:
    """residual(x, index) and jacobian(x, index) of eq. (17) for the LM solver."""
    n1 = prob.batch.n_max + 1

    def pieces(x: Tensor, index: Tensor):
        nodes = x.reshape(len(index), 3, n1)
        batch = _take_batch(prob.batch, index)
        state = None if prob.init_state is None else prob.init_state[index]
        return nodes, batch, state

    def regulariser(nodes: Tensor, index: Tensor) -> Tensor:
        return prob.sqrt_beta[index] * nodes[:, 2, :]  # (b, Nmax+1)

    def residual(x: Tensor, index: Tensor) -> Tensor:
        nodes, batch, state = pieces(x, index)
        img = render_points(batch.dense(nodes), brush, canvas, init_state=state, splat=splat)
        r_img = (img - prob.reference[index]).reshape(len(index), -1)
        return torch.cat([r_img, regulariser(nodes, index)], dim=1)

    def jacobian(x: Tensor, index: Tensor) -> tuple[Tensor, Tensor]:
        nodes, batch, state = pieces(x, index)
        img, j_img = render_jacobian(nodes, batch, brush, canvas, init_state=state, splat=splat)
        r_img = (img - prob.reference[index]).reshape(len(index), -1)
        j_reg = torch.zeros(len(index), n1, 3 * n1, dtype=j_img.dtype, device=j_img.device)
        k = torch.arange(n1, device=x.device)
        j_reg[:, k, 2 * n1 + k] = prob.sqrt_beta[index]
        r = torch.cat([r_img, regulariser(nodes, index)], dim=1)
        return r, torch.cat([j_img, j_reg], dim=1)

    return residual, jacobian


def _bounds(prob: _Problems, opt: OptimizeConfig) -> tuple[Tensor, Tensor, Tensor]:
    b, p = prob.x0.shape
    n1 = p // 3
    lower = torch.full((b, 3, n1), -math.inf, device=prob.x0.device)
    upper = torch.full((b, 3, n1), math.inf, device=prob.x0.device)
    lower[:, 2] = 0.0  # the brush stays on or above the paper at the nodes
    upper[:, 2] = opt.z_max  # no deeper than the deepest calibrated press
    active = prob.batch.mask[:, None, :].expand(b, 3, n1)
    return lower.reshape(b, p), upper.reshape(b, p), active.reshape(b, p)


class _Progress:
    """One log line per LM iteration and cost curves for TensorBoard."""

    def __init__(self, label: str, prob: _Problems, writer=None, every: int = 1):
        self.label, self.prob, self.writer, self.every = label, prob, writer, every
        self.t0 = time.perf_counter()

    def __call__(self, it: int, x: Tensor, cost: Tensor, running: Tensor) -> None:
        if self.writer is not None:
            for b in range(len(cost)):
                tag = (
                    f"cost/stroke{int(self.prob.stroke[b]) + 1:02d}/order{int(self.prob.order[b])}"
                )
                self.writer.add_scalar(tag, float(cost[b]), it)
        if it % self.every == 0:
            log.info(
                "%s iter %3d: %d/%d problems running, total cost %.2f, %.1f s",
                self.label,
                it,
                int(running.sum()),
                len(running),
                float(cost.sum()),
                time.perf_counter() - self.t0,
            )


@dataclass(frozen=True)
class ProblemSet:
    """The (stroke, order) least-squares problems of a character, for any solver.

    Attributes:
        residual: residual(x (b, P), index (b,) long) -> r (b, R): eq. (17) as
            residuals, pixel differences then sqrt(beta_k) z_k.
        jacobian: jacobian(x, index) -> (r (b, R), J (b, R, P)), the fast path.
        x0: (B, P) initial node values, flattened (B, 3, Nmax+1).
        lower, upper: (B, P) box bounds (z in [0, z_max]; x, y free).
        active: (B, P) bool, False at padded nodes.
        stroke, order: (B,) long, which stroke and order each problem is.
    """

    residual: Callable
    jacobian: Callable
    x0: Tensor
    lower: Tensor
    upper: Tensor
    active: Tensor
    stroke: Tensor
    order: Tensor


def _problem_set(prob: _Problems, su: Setup) -> ProblemSet:
    residual, jacobian = _objective(prob, su.brush, su.canvas, su.splat)
    lower, upper, active = _bounds(prob, su.opt)
    return ProblemSet(residual, jacobian, prob.x0, lower, upper, active, prob.stroke, prob.order)


def character_problems(character: Character, su: Setup) -> ProblemSet:
    """All strokes x orders of a freshly dipped character as one :class:`ProblemSet`."""
    prob = _build_problems(
        character.medians_mm(su.canvas),
        character.stroke_masks(su.canvas),
        list(range(len(character))),
        su.opt,
        None,
        su.device,
    )
    return _problem_set(prob, su)


def _solve(prob: _Problems, su: Setup, progress) -> tuple[Tensor, lm.LMInfo]:
    ps = _problem_set(prob, su)
    return lm.solve(
        ps.residual,
        ps.x0,
        jacobian=ps.jacobian,
        lower=ps.lower,
        upper=ps.upper,
        active=ps.active,
        cfg=su.solver,
        callback=progress,
    )


def _pixel_error(prob: _Problems, x: Tensor, brush, canvas: Canvas, splat: SplatConfig) -> Tensor:
    """(B,) sum of squared pixel differences, and the images (B, H, W)."""
    b = len(x)
    nodes = x.reshape(b, 3, -1)
    with torch.no_grad():
        img = render_points(
            prob.batch.dense(nodes), brush, canvas, init_state=prob.init_state, splat=splat
        )
    return ((img - prob.reference) ** 2).sum((-2, -1)), img


# --------------------------------------------------------------------------- API


@dataclass(frozen=True)
class Setup:
    """A validated configuration and what it builds; from :func:`setup`."""

    app: AppConfig
    opt: OptimizeConfig
    solver: lm.LMConfig
    brush: object
    splat: SplatConfig
    canvas: Canvas
    device: torch.device
    effects: tuple = ()  # fitted sim-to-real effects [(effect, values)], in the brush


def setup(cfg) -> Setup:
    """Validate a configuration and build what it describes (brush, canvas, device)."""
    app = to_app_config(cfg)
    opt = app.optimize
    solver = app.solver
    _validate(opt, solver)
    app.schedule.check()
    device = resolve_device(app.device)
    app.canvas.eval_canvas()  # checked now, not after the solve that would use it
    torch.manual_seed(app.seed)
    brush, effects = build_brush(app.brush), ()
    if app.sim2real.effects:
        # plan for the world the diagnosis found: its effects wrap the brush, and the
        # image effects change the reference aimed at (torchcalli.sim2real.catalog)
        from torchcalli.sim2real.catalog import EffectBrush, load_effects

        effects = tuple(load_effects(app.sim2real.effects))
        speed = app.schedule.write_speed_mm_s
        lift = app.robot.motion.approach_speed_mm_s
        brush = EffectBrush(brush, list(effects), speed, app.canvas.size_mm, lift)
    return Setup(
        app=app,
        opt=opt,
        solver=solver,
        brush=brush,
        splat=app.splat,
        canvas=app.canvas.canvas(),
        device=device,
        effects=effects,
    )


def aimed_references(references: Tensor, su: Setup, canvas: Canvas) -> Tensor:
    """The stroke images (S, H, W) to aim for: the references, or what the fitted
    image effects (ink spreading on the paper) turn into them."""
    for effect, values in su.effects:
        references = effect.compensate_reference(references, values, canvas.mm_per_px)
    return references


def _dense(nodes: Tensor, orders: Tensor, m: int) -> Tensor:
    """(S, 3, Nmax+1) nodes of mixed orders -> (S, M, 3) dense samples."""
    batch = OrderBatch.build(orders.tolist(), m, dtype=nodes.dtype, device=nodes.device)
    # the chosen orders may all be below the padded width; those columns are zero
    return batch.dense(nodes[..., : batch.n_max + 1])


def _render_strokes(
    nodes: Tensor, orders: Tensor, su: Setup, m: int, canvas: Canvas, schedule: Schedule
) -> Tensor:
    """Stroke images (S, H, W) of one character, dipping as its schedule says."""
    with torch.no_grad():
        points = _dense(nodes, orders, m)
        return simulate(points, su.brush, canvas, splat=su.splat, schedule=schedule)


def schedule_of(character: Character, su: Setup) -> Schedule:
    """The writing schedule of a character under a :func:`setup`."""
    return Schedule.build(len(character), su.app.schedule)


@dataclass(frozen=True)
class _Solved:
    """Every solved problem of a run, concatenated over the LM batches."""

    x: Tensor  # (B, P)
    x0: Tensor  # (B, P)
    stroke: Tensor  # (B,) global stroke index
    order: Tensor  # (B,)
    error: Tensor  # (B,) final sum of squared pixel differences
    image: Tensor  # (B, H, W)
    cost: Tensor  # (B, T+1)
    iterations: Tensor  # (B,)
    converged: Tensor  # (B,)
    reasons: list[str]


def _solve_all(medians, references, dipped, su: Setup, writer, solve: bool) -> _Solved:
    """Solve every (stroke, order) problem; ``dipped`` (one flag per stroke) from the schedules."""
    batched = all(dipped)
    if batched:  # every stroke freshly dipped: all strokes x orders in one batch
        groups = [list(range(len(medians)))]
    else:  # a stroke not dipped starts from stroke s-1's final state: strokes in order
        groups = [[s] for s in range(len(medians))]
    parts, state = [], None
    for g, strokes in enumerate(groups):
        if dipped[strokes[0]]:
            state = None
        prob = _build_problems(medians, references, strokes, su.opt, state, su.device)
        label = f"[{len(prob.x0)} problems]" if batched else f"[stroke {g + 1}/{len(groups)}]"
        if solve:
            progress = _Progress(label, prob, writer)
            x, info = _solve(prob, su, progress)
        else:
            x, info = prob.x0, _unsolved_info(prob, su)
        err, img = _pixel_error(prob, x, su.brush, su.canvas, su.splat)
        if not batched:
            best = err.argmin()
            points = prob.batch.dense(x.reshape(len(x), 3, -1))[best : best + 1]
            state = su.brush.footprints(
                points,
                init_state=prob.init_state[best : best + 1]
                if prob.init_state is not None
                else None,
            )[1][:, -1]
        parts.append((prob, x, info, err, img))
    t_max = max(info.cost.shape[1] for _, _, info, _, _ in parts)

    def pad(c: Tensor) -> Tensor:
        return torch.cat([c, c[:, -1:].expand(-1, t_max - c.shape[1])], dim=1)

    return _Solved(
        x=torch.cat([x for _, x, _, _, _ in parts]),
        x0=torch.cat([p.x0 for p, *_ in parts]),
        stroke=torch.cat([p.stroke for p, *_ in parts]),
        order=torch.cat([p.order for p, *_ in parts]),
        error=torch.cat([e for *_, e, _ in parts]),
        image=torch.cat([i for *_, i in parts]),
        cost=torch.cat([pad(info.cost) for _, _, info, _, _ in parts]),
        iterations=torch.cat([info.iterations for _, _, info, _, _ in parts]),
        converged=torch.cat([info.converged for _, _, info, _, _ in parts]),
        reasons=sum((info.reason_names() for _, _, info, _, _ in parts), []),
    )


def _result(character: Character, strokes: range, solved: _Solved, su: Setup, timings) -> Result:
    """The Result of one character whose global stroke indices are ``strokes``."""
    opt = su.opt
    n1 = max(opt.orders) + 1
    mine = [(solved.stroke == s).nonzero().flatten() for s in strokes]
    rows = torch.stack([cand[solved.error[cand].argmin()] for cand in mine])  # (S,)
    problems = torch.cat(mine)
    S = len(character)
    nodes = solved.x[rows].reshape(S, 3, n1)
    nodes0 = solved.x0[rows].reshape(S, 3, n1)
    orders = solved.order[rows]
    traj = _dense(nodes, orders, opt.draw_samples)
    schedule = schedule_of(character, su)
    with torch.no_grad():
        states = stroke_footprints(traj, su.brush, schedule)[1]
    times = schedule.times(traj)  # the robot's writing program times the samples alike
    reference = character.stroke_masks(su.canvas).to(su.device)
    initial = _render_strokes(nodes0, orders, su, opt.samples, su.canvas, schedule)
    optimized = _render_strokes(nodes, orders, su, opt.samples, su.canvas, schedule)
    metrics = _metrics(
        character, su, nodes, nodes0, orders, reference, initial, optimized, schedule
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
    )


def _metrics(character, su, nodes, nodes0, orders, reference, initial, optimized, schedule) -> dict:
    eval_canvas = su.app.canvas.eval_canvas()
    ref512 = character.stroke_masks(eval_canvas).to(su.device)
    init512 = _render_strokes(nodes0, orders, su, su.opt.draw_samples, eval_canvas, schedule)
    opt512 = _render_strokes(nodes, orders, su, su.opt.draw_samples, eval_canvas, schedule)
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
                "iou": float(iou_o[s]),
                "iou_initial": float(iou_i[s]),
                "iou_512": float(iou(opt512[s], ref512[s])),
            }
            for s in range(len(orders))
        ],
    }


def optimize_loaded(
    characters: list[Character], su: Setup, writer=None, references: list[Tensor] | None = None
) -> list[Result]:
    """Optimise loaded characters with a :func:`setup`; one LM batch when dipping.

    Args:
        references: per character (S, H, W) stroke images to paint on the
            optimisation canvas instead of the glyph's (e.g. another simulation's
            strokes); None: the glyphs. Metrics still compare with the glyphs.
    """
    return _run(characters, su, writer, solve=True, references=references)


def initial_result(character: Character, su: Setup) -> Result:
    """The Result of the initial trajectories from the medians, nothing optimised."""
    return _run([character], su, None, solve=False)[0]


def _run(
    characters: list[Character], su: Setup, writer, solve: bool, references=None
) -> list[Result]:
    t0 = time.perf_counter()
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
    t_setup = time.perf_counter() - t0
    solved = _solve_all(medians, references, dipped, su, writer, solve)
    t_solve = time.perf_counter() - t0 - t_setup
    results = []
    for ch, span in zip(characters, spans, strict=True):
        timings = {"setup": t_setup, "solve": t_solve}
        results.append(_result(ch, span, solved, su, timings))
    total = time.perf_counter() - t0
    for r in results:
        r.metrics["time_s"]["finish"] = total - t_setup - t_solve
        r.metrics["time_s"]["total"] = total
    return results


def _unsolved_info(prob: _Problems, su: Setup) -> lm.LMInfo:
    err, _ = _pixel_error(prob, prob.x0, su.brush, su.canvas, su.splat)
    b = len(err)
    zeros = torch.zeros(b, dtype=torch.long, device=err.device)
    return lm.LMInfo(
        cost=(0.5 * err)[:, None],
        iterations=zeros,
        converged=torch.zeros(b, dtype=torch.bool, device=err.device),
        reason=zeros,
        lambda_=torch.full((b,), su.solver.lambda_init, device=err.device),
        accepted=zeros,
    )


def render_result(result: Result, character: Character, su: Setup) -> dict[str, Tensor]:
    """Images of a result on the evaluation canvas (``canvas.eval_pixels``).

    Returns:
        ``reference``, ``initial``, ``optimized``: (H, W) character images, and
        ``*_strokes``: (S, H, W) per-stroke images, ink in [0, 1].
    """
    canvas = su.app.canvas.eval_canvas()
    ref = character.stroke_masks(canvas).to(su.device)
    m = su.opt.draw_samples
    init = _render_strokes(result.initial_nodes, result.orders, su, m, canvas, result.schedule)
    opt = _render_strokes(result.nodes, result.orders, su, m, canvas, result.schedule)
    return {
        "reference": composite(ref),
        "initial": composite(init),
        "optimized": composite(opt),
        "reference_strokes": ref,
        "initial_strokes": init,
        "optimized_strokes": opt,
    }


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
