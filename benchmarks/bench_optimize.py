#!/usr/bin/env python
"""Character optimisation, this package's way against the paper's way, on 思.

The problems are the optimiser's: every stroke of the character times the
polynomial orders 3..8, a stroke split at its corners times the piece orders
3..5 (思: 6 strokes x 6 + 3 x 3 = 45 problems), the default configuration
(dynamic brush, 80 samples per stroke, 128 x 128 px canvas, the Gaussian-splat
renderer, float32). Three solvers minimise the same eq. (17):

(a) this package: one ``torchcalli.lm.solve`` batch of all problems with the
    fast chain-rule Jacobian, box bounds z in [0, z_max], ``AppConfig().solver``,
    a problem stopped above a lower order of its stroke restarted once from that
    order's solution (``optimize.restart_from_lower``; what ``optimize_character``
    does); timed ``--repeats`` times, before and between the baselines, at the
    median, so that a slow minute of a noisy machine weighs on (a) as little as on
    the baselines' minutes-long runs;
(b) the paper's way: GTSAM's LevenbergMarquardtOptimizer, one CustomFactor per
    (stroke, order) solved one after another, central-difference Jacobian,
    initial lambda 1e3 and lambda * I damping (the authors' code);
(c) scipy's ``least_squares(method='lm')`` (MINPACK lmdif), forward-difference
    Jacobian, one problem after another.

A baseline's variables are the active node values of its problem (3 (N+1) for
order N, 3 (P N + 1) for P pieces); its residual is ``ProblemSet.residual`` on
that single row. GTSAM and MINPACK have no box bounds: their residual clamps z
onto [0, z_max] before evaluating, and each solver's final x is projected onto
the box and scored by the same float32 residual function, one row at a time.

Stopping rules (AppConfig().solver -> baseline knob):
  max_iters      -> GTSAM setMaxIterations (outer iterations; each may hold several
                    lambda trials, while torchcalli.lm counts every trial);
                    MINPACK max_nfev = max_iters * (P + 1) (a forward-difference
                    Jacobian costs P calls, a trial one);
  cost_tol       -> GTSAM setRelativeErrorTol, MINPACK ftol (absoluteErrorTol 0);
  step_tol       -> MINPACK xtol (GTSAM has none);
  grad_tol       -> MINPACK gtol (GTSAM has none);
  lambda_max     -> GTSAM setlambdaUpperBound.

Finite differences: GTSAM's central step is ``--fd-step`` mm (default 1e-2 mm;
against the chain-rule Jacobian its relative error is about 0.2 %, 9 % at 0.1 mm
and about 80 % at 1 px ~ 0.94 mm, the authors' step of 1 in their pixel units).
MINPACK's forward step is sqrt(eps64) |x| = 1.5e-8 |x|, under half a float32
ulp (6e-8 |x|): x + h rounds to x in a float32 residual, whose difference
Jacobian is then exactly zero and MINPACK stops at x0. So (c) runs on the same
problems built in float64 (``--scipy-dtype float64``, the default) and is scored,
as the others, by the float32 residual.

Throughput: ``optimize_characters`` on the first ``--chars`` embedded characters
in one batch against one ``optimize_character`` run per character (same
config, no TensorBoard), the two alternated ``--throughput-repeats`` times and
compared at their medians, then the batch padded to its widest once; and the
process's peak resident set.

    python benchmarks/bench_optimize.py [--device cpu|cuda] [--problems N]
        [--skip-gtsam] [--skip-scipy] [--skip-throughput] [--chars 16] [--repeats 3]
        [--throughput-repeats 2] [--out FILE]

Cost convention everywhere: 0.5 * ||r||^2 per problem, summed over problems.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from functools import cached_property
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

sys.path.insert(0, str(Path(__file__).resolve().parent))

from baselines import (  # noqa: E402
    BaselineResult,
    solve_gtsam_sequential,
    solve_scipy_sequential,
)
from common import load_average, machine, peak_rss_mib  # noqa: E402

from torchcalli import lm  # noqa: E402
from torchcalli.chars import embedded_characters, load_character  # noqa: E402
from torchcalli.config import AppConfig, DataConfig  # noqa: E402
from torchcalli.io import atomic_write_text  # noqa: E402
from torchcalli.optimize import (  # noqa: E402
    ProblemSet,
    Setup,
    character_problems,
    optimize_character,
    optimize_characters,
    setup,
)

PAPER_LAMBDA_INIT = 1e3  # the authors' parameters.yaml
EQUAL_COST_RTOL = 1e-3  # "equal cost" in the target test: within 0.1 % of the sum


# --------------------------------------------------------------------------- problems


@dataclass(frozen=True)
class RowProblem:
    """Problem ``row`` of a :class:`ProblemSet` as numpy functions, for the baselines.

    The variables u (P_b,) are the active entries of the row's flattened nodes
    (3 (N+1) mm for order N); padded entries stay at x0. GTSAM and MINPACK have
    no box bounds, so every evaluation first clamps u onto [lower, upper].
    """

    ps: ProblemSet
    row: int

    @cached_property
    def mask(self) -> Tensor:
        return self.ps.active[self.row]  # (P,) bool

    @cached_property
    def lower(self) -> np.ndarray:
        return self.ps.lower[self.row, self.mask].double().cpu().numpy()

    @cached_property
    def upper(self) -> np.ndarray:
        return self.ps.upper[self.row, self.mask].double().cpu().numpy()

    @property
    def x0(self) -> np.ndarray:
        """(P_b,) float64 initial active variables."""
        return self.ps.x0[self.row, self.mask].double().cpu().numpy()

    def project(self, u: np.ndarray) -> np.ndarray:
        """(P_b,) u clamped onto the box (z in [0, z_max] mm; x, y free)."""
        return np.clip(u, self.lower, self.upper)

    def full(self, u: np.ndarray) -> Tensor:
        """(1, P) the row's flattened nodes with the projected u, in the problem's dtype."""
        x = self.ps.x0[self.row : self.row + 1].clone()
        x[0, self.mask] = torch.as_tensor(self.project(u), dtype=x.dtype, device=x.device)
        return x

    def residual(self, u: np.ndarray) -> np.ndarray:
        """(R,) float64 residual (pixel differences, then sqrt(beta) z) at the projected u."""
        index = torch.tensor([self.row], device=self.ps.x0.device)
        with torch.no_grad():
            r = self.ps.residual(self.full(u), index)
        return r[0].double().cpu().numpy()

    def active(self, x: Tensor) -> np.ndarray:
        """(P_b,) float64 active entries of a (P,) flattened row."""
        return x[self.mask].double().cpu().numpy()


def row_problems(ps: ProblemSet, n: int) -> list[RowProblem]:
    """The first ``n`` problems of ``ps``."""
    return [RowProblem(ps, b) for b in range(n)]


@dataclass(frozen=True)
class Scores:
    """Each problem scored at its projected final x by the same residual; (n,) arrays.

    Attributes:
        cost: 0.5 ||r||^2.
        pixel: sum of squared pixel differences (the order choice's error).
        outside: final x outside the box before projection.
    """

    cost: np.ndarray
    pixel: np.ndarray
    outside: np.ndarray


def score(scorers: Sequence[RowProblem], us: Sequence[np.ndarray], pixels: int) -> Scores:
    """Scores the solutions ``us`` (P_b,) of the problems ``scorers``; ``pixels`` = H * W."""
    cost, pixel, outside = [], [], []
    for rp, u in zip(scorers, us, strict=True):
        p = rp.project(u)
        r = rp.residual(p)
        cost.append(0.5 * float(r @ r))
        pixel.append(float(r[:pixels] @ r[:pixels]))
        outside.append(bool(np.any(p != u)))
    return Scores(np.array(cost), np.array(pixel), np.array(outside))


def best_order_error(pixel: np.ndarray, stroke: np.ndarray) -> float:
    """Sum over strokes of the smallest pixel error among the stroke's orders."""
    return float(sum(pixel[stroke == s].min() for s in np.unique(stroke)))


# --------------------------------------------------------------------------- solvers


@dataclass(frozen=True)
class SolverRun:
    """One solver on the n problems.

    Attributes:
        name: table label.
        us: n solutions (P_b,) as the solver returned them.
        seconds: wall time of the whole solve.
        cpu_seconds: CPU time of this process over the solve (all threads), less
            sensitive than wall time to other work on the machine.
        load: 1-minute load average at the start and at the end.
        iterations: (n,) per problem (torchcalli.lm: trial steps; GTSAM: outer
            iterations; MINPACK: nfev).
        evaluations: (n,) residual calls per problem (finite differences included).
        jacobians: (n,) chain-rule Jacobians per problem, or None.
    """

    name: str
    us: list[np.ndarray]
    seconds: float
    cpu_seconds: float
    load: tuple[float, float]
    iterations: np.ndarray
    evaluations: np.ndarray
    jacobians: np.ndarray | None = None


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def solve_batch(ps: ProblemSet, n: int, cfg: lm.LMConfig, log=None) -> SolverRun:
    """(a): the first ``n`` problems of ``ps`` in one ``lm.solve`` with the fast Jacobian,
    with the restarts from a lower order only when ``n`` is all of them (the hook's rows
    are those of ``ps``)."""
    device = ps.x0.device
    calls = {"r": torch.zeros(n, dtype=torch.long), "J": torch.zeros(n, dtype=torch.long)}

    def counted(kind: str, fn: Callable) -> Callable:
        def call(x: Tensor, index: Tensor):
            calls[kind][index.cpu()] += 1
            return fn(x, index)

        return call

    def progress(it: int, x: Tensor, cost: Tensor, running: Tensor) -> None:
        if log is not None and (it % 10 == 0 or not running.any()):
            log(
                f"[batch] iter {it}: {int(running.sum())}/{n} running, "
                f"cost {float(cost.sum()):.3f}, {time.perf_counter() - start:.1f} s"
            )

    # warm-up on two problems, so one-time costs stay out of the timing
    lm.solve(ps.residual, ps.x0[:2], jacobian=ps.jacobian, cfg=lm.LMConfig(max_iters=1))
    _sync(device)
    load = os.getloadavg()[0]
    cpu = time.process_time()
    start = time.perf_counter()
    x, info = lm.solve(
        counted("r", ps.residual),
        ps.x0[:n],
        jacobian=counted("J", ps.jacobian),
        lower=ps.lower[:n],
        upper=ps.upper[:n],
        active=ps.active[:n],
        cfg=cfg,
        callback=progress,
        restart=ps.restart if n == len(ps.x0) else None,  # its rows are all of ps
    )
    _sync(device)
    seconds = time.perf_counter() - start
    cpu = time.process_time() - cpu
    rows = row_problems(ps, n)
    return SolverRun(
        name="(a) torchcalli.lm, one batch, chain-rule J",
        us=[rp.active(x[b]) for b, rp in enumerate(rows)],
        seconds=seconds,
        cpu_seconds=cpu,
        load=(load, os.getloadavg()[0]),
        iterations=info.iterations.cpu().numpy(),
        evaluations=calls["r"].numpy(),
        jacobians=calls["J"].numpy(),
    )


def median_run(batches: Sequence[SolverRun]) -> SolverRun:
    """(a) timed several times (the same solve): the first run's solutions, the median
    wall and CPU s, the load at the start of the first and the end of the last."""
    return replace(
        batches[0],
        seconds=float(np.median([b.seconds for b in batches])),
        cpu_seconds=float(np.median([b.cpu_seconds for b in batches])),
        load=(batches[0].load[0], batches[-1].load[1]),
    )


def same_solutions(batches: Sequence[SolverRun]) -> bool:
    """Whether every timing of (a) returned the first one's solutions, bit for bit."""
    first = batches[0].us
    return all(
        all(np.array_equal(u, v) for u, v in zip(b.us, first, strict=True)) for b in batches[1:]
    )


def solve_sequential(
    name: str,
    problems: Sequence[RowProblem],
    solve_one: Callable[[RowProblem], BaselineResult],
    log=None,
) -> SolverRun:
    """A baseline, one problem after another, with a progress line and ETA per problem."""
    results = []
    load = os.getloadavg()[0]
    cpu = 0.0
    start = time.perf_counter()
    for i, rp in enumerate(problems, 1):
        cpu -= time.process_time()
        res = solve_one(rp)
        cpu += time.process_time()
        results.append(res)
        if log is not None:
            elapsed = time.perf_counter() - start
            eta = elapsed / i * (len(problems) - i)
            log(
                f"[{name} {i}/{len(problems)}] stroke {int(rp.ps.stroke[rp.row]) + 1} "
                f"order {int(rp.ps.order[rp.row])}: cost {res.final_cost:.3f}, "
                f"{res.iterations} it, {res.seconds:.1f} s; "
                f"elapsed {elapsed / 60:.1f} min, ETA {eta / 60:.1f} min"
            )
    return SolverRun(
        name=name,
        us=[r.x for r in results],
        seconds=sum(r.seconds for r in results),
        cpu_seconds=cpu,
        load=(load, os.getloadavg()[0]),
        iterations=np.array([r.iterations for r in results]),
        evaluations=np.array([r.evaluations for r in results]),
    )


def gtsam_one(cfg: lm.LMConfig, fd_step: float) -> Callable[[RowProblem], BaselineResult]:
    """(b): GTSAM's LM on one problem, the stopping rule mapped from ``cfg``."""

    def solve_one(rp: RowProblem) -> BaselineResult:
        return solve_gtsam_sequential(
            [(rp.residual, rp.x0)],
            lambda_init=PAPER_LAMBDA_INIT,
            max_iters=cfg.max_iters,
            rel_tol=cfg.cost_tol,
            abs_tol=0.0,
            fd_step=fd_step,
            lambda_max=cfg.lambda_max,
        )[0]

    return solve_one


def scipy_one(cfg: lm.LMConfig) -> Callable[[RowProblem], BaselineResult]:
    """(c): MINPACK's LM on one problem, the stopping rule mapped from ``cfg``."""

    def solve_one(rp: RowProblem) -> BaselineResult:
        return solve_scipy_sequential(
            [(rp.residual, rp.x0)],
            max_nfev=cfg.max_iters * (len(rp.x0) + 1),
            ftol=cfg.cost_tol,
            xtol=cfg.step_tol,
            gtol=cfg.grad_tol,
        )[0]

    return solve_one


# --------------------------------------------------------------------------- report


def comparison_table(
    runs: Sequence[SolverRun], scores: Sequence[Scores], start: Scores, stroke: np.ndarray
) -> list[str]:
    """Markdown rows of the solver comparison; the first run is the reference (a)."""
    lines = [
        "| solver | cost sum 0.5‖r‖² | best-order pixel error | wall s | wall / (a) "
        "| CPU s | CPU / (a) | load 1-min | iters / problem | residual evals / problem "
        "| J evals / problem | x projected |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
        f"| start (x0) | {start.cost.sum():.3f} | {best_order_error(start.pixel, stroke):.3f} "
        "| | | | | | | | | |",
    ]
    ref, ref_cpu = runs[0].seconds, runs[0].cpu_seconds
    for run, sc in zip(runs, scores, strict=True):
        jac = "—" if run.jacobians is None else f"{run.jacobians.mean():.1f}"
        lines.append(
            f"| {run.name} | {sc.cost.sum():.3f} | {best_order_error(sc.pixel, stroke):.3f} "
            f"| {run.seconds:.1f} | {run.seconds / ref:.1f} | {run.cpu_seconds:.1f} "
            f"| {run.cpu_seconds / ref_cpu:.1f} | {run.load[0]:.2f} → {run.load[1]:.2f} "
            f"| {run.iterations.mean():.1f} | {run.evaluations.mean():.1f} | {jac} "
            f"| {int(sc.outside.sum())} |"
        )
    return lines


#: The bars: (a) this many times faster than GTSAM, MINPACK, at equal or lower cost.
TARGET_GTSAM, TARGET_SCIPY = 100.0, 30.0


def target_line(a: tuple[SolverRun, Scores], b: tuple[SolverRun, Scores], times: float) -> str:
    """Whether (a) is at least ``times`` faster than (b) at equal (0.1 %) or lower cost."""
    ratio = b[0].seconds / a[0].seconds
    cost_a, cost_b = a[1].cost.sum(), b[1].cost.sum()
    ok = ratio >= times and cost_a <= cost_b * (1 + EQUAL_COST_RTOL)
    return (
        f"Target (a) >= {times:g}x faster than {b[0].name} at equal (within "
        f"{EQUAL_COST_RTOL:.1%}) or lower cost: {'MET' if ok else 'NOT MET'} "
        f"(speed ratio {ratio:.1f}x, "
        f"CPU ratio {b[0].cpu_seconds / a[0].cpu_seconds:.1f}x, "
        f"cost {cost_a:.3f} vs {cost_b:.3f}; (a) lower or equal on "
        f"{int((a[1].cost <= b[1].cost * (1 + 1e-6)).sum())}/{len(a[1].cost)} problems)"
    )


def throughput(chars: Sequence[str], cfg: AppConfig, log=None, repeats: int = 1) -> list[str]:
    """optimize_characters in one batch against one optimize_character run per character,
    the two alternated ``repeats`` times (the ratio: of their medians), and once the
    batch padded to its widest."""
    su = setup(cfg)
    loaded = [load_character(c, source=cfg.data.source) for c in chars]
    n_strokes = sum(len(ch) for ch in loaded)
    sets = [character_problems(ch, su).x0 for ch in loaded]  # rows: strokes x their orders
    n_prob = sum(len(x0) for x0 in sets)
    n1 = max(x0.shape[1] for x0 in sets) // 3
    h, w = su.canvas.shape
    j_gib = n_prob * (h * w + n1) * 3 * n1 * torch.finfo(getattr(torch, su.opt.dtype)).bits
    j_gib /= 8 * 2**30
    rss_before = peak_rss_mib() / 1024

    def timed(run):  # -> (what run() returns, wall s, CPU s, (load before, after))
        load = os.getloadavg()[0]
        cpu, t0 = time.process_time(), time.perf_counter()
        out = run()
        wall, cpu = time.perf_counter() - t0, time.process_time() - cpu
        return out, wall, cpu, (load, os.getloadavg()[0])

    def one_by_one() -> list:
        singles, t0 = [], time.perf_counter()
        for i, c in enumerate(chars, 1):
            singles.append(optimize_character(c, cfg))
            if log is not None:
                elapsed = time.perf_counter() - t0
                log(
                    f"[throughput single {i}/{len(chars)}] {c}: elapsed {elapsed:.1f} s, "
                    f"ETA {elapsed / i * (len(chars) - i) / 60:.1f} min"
                )
        return singles

    batches, singles = [], []
    for r in range(repeats):
        batches.append(timed(lambda: optimize_characters(list(chars), cfg)))
        if r == 0:
            rss_batch = peak_rss_mib() / 1024
        if log is not None:
            log(f"[throughput] batch of {len(chars)} characters: {batches[-1][1]:.1f} s")
        singles.append(timed(one_by_one))
    # the same batch padded to its widest problem (optimize.batch_by_width false)
    padded_cfg = replace(cfg, optimize=replace(cfg.optimize, batch_by_width=False))
    padded = timed(lambda: optimize_characters(list(chars), padded_cfg))
    if log is not None:
        log(f"[throughput] one batch padded to its widest: {padded[1]:.1f} s")

    def err(results) -> float:
        return sum(r.metrics["pixel_error"]["optimized"] for r in results)

    def row(label: str, run) -> str:
        results, wall, cpu, (load0, load1) = run
        return (
            f"| {label} | {wall:.2f} | {len(chars) / wall:.3f} | {cpu:.2f} "
            f"| {load0:.2f} → {load1:.2f} | {err(results):.3f} |"
        )

    t_batch = float(np.median([b[1] for b in batches]))
    t_single = float(np.median([s[1] for s in singles]))
    cpu_batch = float(np.median([b[2] for b in batches]))
    cpu_single = float(np.median([s[2] for s in singles]))
    same = sum(
        bool(torch.equal(a.orders.cpu(), b.orders.cpu()))
        for a, b in zip(batches[0][0], singles[0][0], strict=True)
    )
    rows = []
    for r, (b, s1) in enumerate(zip(batches, singles, strict=True), 1):
        tag = f" (run {r} of {repeats})" if repeats > 1 else ""
        rows += [
            row(f"optimize_characters, batched by width{tag}", b),
            row(f"optimize_character x {len(chars)}{tag}", s1),
        ]
    return [
        f"Throughput: {len(chars)} embedded characters {''.join(chars)} "
        f"({n_strokes} strokes, {n_prob} problems), same config, no TensorBoard; the "
        f"batch and the single runs alternated {repeats} time(s), then the padded batch.",
        "",
        "| run | wall s | characters / s | CPU s | load 1-min | pixel error sum (chosen orders) |",
        "|---|---:|---:|---:|---:|---:|",
        *rows,
        row("optimize_characters, one batch padded to its widest", padded),
        "",
        f"Batch speed-up {t_single / t_batch:.2f}x (wall), {cpu_single / cpu_batch:.2f}x (CPU) "
        f"against single runs (medians of {repeats}); {padded[1] / t_batch:.2f}x (wall) "
        f"against the padded batch; same chosen orders for {same}/{len(chars)} characters.",
        f"Memory: J of all {n_prob} problems at once is {j_gib:.2f} GiB; peak RSS "
        f"{rss_before:.2f} GiB before the batch, {rss_batch:.2f} GiB after it "
        f"({rss_batch / 24:.0%} of this machine's 24 GiB"
        + (")." if rss_batch < 12 else "; NOT well below it)."),
    ]


# --------------------------------------------------------------------------- main


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu", help="cpu or cuda")
    parser.add_argument("--char", default="思")
    parser.add_argument(
        "--problems",
        type=int,
        default=0,
        help="first N problems for (b), (c) and (a); (a) restarts only with all of them",
    )
    parser.add_argument("--fd-step", type=float, default=1e-2, help="GTSAM's central step, mm")
    parser.add_argument("--scipy-dtype", default="float64", choices=["float32", "float64"])
    parser.add_argument("--skip-gtsam", action="store_true")
    parser.add_argument("--skip-scipy", action="store_true")
    parser.add_argument("--skip-throughput", action="store_true")
    parser.add_argument("--chars", type=int, default=16, help="embedded characters (throughput)")
    parser.add_argument(
        "--repeats",
        type=int,
        default=3,
        help="times (a) is solved: once before the baselines, then after each of them "
        "(the rest back to back); its wall and CPU s are the median",
    )
    parser.add_argument(
        "--throughput-repeats",
        type=int,
        default=2,
        help="times the 16-character batch and the single runs are alternated",
    )
    parser.add_argument("--out", default=None, help="also write the tables to this file")
    args = parser.parse_args(argv)
    if args.repeats < 1 or args.throughput_repeats < 1:
        parser.error("--repeats and --throughput-repeats: use 1 or more")

    def log(msg: str) -> None:
        print(msg, file=sys.stderr, flush=True)

    app = AppConfig(device=args.device, tensorboard=False, data=DataConfig(source="embedded"))
    su: Setup = setup(app)
    cfg = su.solver
    character = load_character(args.char, source=app.data.source)
    ps = character_problems(character, su)
    n_all = len(ps.x0)
    n = args.problems or n_all
    if not 1 <= n <= n_all:
        parser.error(f"--problems {n}: use 1..{n_all} ({args.char} has {n_all} problems)")
    h, w = su.canvas.shape
    load_start = load_average()
    out = [
        f"# bench_optimize: {args.char}, {n} of {n_all} (stroke, order) problems",
        "",
        f"Machine: {machine(su.device)}; load average {load_start} at the start.",
        f"Problems: {app.brush.kind} brush, {su.opt.samples} samples, {h} x {w} px, "
        f"orders {list(su.opt.orders)}, {su.opt.dtype}; solver AppConfig().solver "
        f"(max_iters {cfg.max_iters}, cost/step/grad tol {cfg.cost_tol:g}/{cfg.step_tol:g}/"
        f"{cfg.grad_tol:g}, lambda_init {cfg.lambda_init:g}, lambda_max {cfg.lambda_max:g}).",
        f"GTSAM: lambda_init {PAPER_LAMBDA_INIT:g}, lambda * I damping, relativeErrorTol "
        f"{cfg.cost_tol:g}, absoluteErrorTol 0, {cfg.max_iters} outer iterations, central "
        f"difference step {args.fd_step:g} mm. scipy: MINPACK lm, forward differences at its "
        f"default step on the {args.scipy_dtype} problems, max_nfev {cfg.max_iters} x (P+1).",
        f"GTSAM and MINPACK have no bounds: their residual clamps z onto [0, {su.opt.z_max:g}] "
        "mm; every final x is projected onto the box and scored by the same float32 residual.",
        "",
    ]
    scorers = row_problems(ps, n)
    stroke = ps.stroke[:n].cpu().numpy()
    start = score(scorers, [rp.x0 for rp in scorers], h * w)

    batches = []  # (a), timed again after each baseline

    def time_a() -> None:
        batches.append(solve_batch(ps, n, cfg, log))
        log(f"(a) {batches[-1].seconds:.1f} s")

    time_a()
    runs = [batches[0]]
    targets = [None]  # per run, the bar of (a) against it
    if not args.skip_gtsam:
        runs.append(
            solve_sequential(
                "(b) GTSAM LM, sequential (paper)", scorers, gtsam_one(cfg, args.fd_step), log
            )
        )
        targets.append(TARGET_GTSAM)
        if len(batches) < args.repeats:
            time_a()
    if not args.skip_scipy:
        if args.scipy_dtype == su.opt.dtype:
            problems = scorers
        else:
            su_scipy = setup(replace(app, optimize=replace(app.optimize, dtype=args.scipy_dtype)))
            problems = row_problems(character_problems(character, su_scipy), n)
        runs.append(
            solve_sequential(
                f"(c) scipy MINPACK LM, sequential ({args.scipy_dtype})",
                problems,
                scipy_one(cfg),
                log,
            )
        )
        targets.append(TARGET_SCIPY)
    while len(batches) < args.repeats:
        time_a()
    runs[0] = median_run(batches)
    scores = [score(scorers, run.us, h * w) for run in runs]
    out += comparison_table(runs, scores, start, stroke)
    out += [
        "",
        "cost: sum over the problems of 0.5‖r‖² (pixels and sqrt(beta) z) at each solver's "
        "projected final x; best-order pixel error: sum over strokes of the smallest sum of "
        "squared pixel differences among the stroke's orders (the package's order choice); "
        "iters: torchcalli.lm trial steps, GTSAM outer iterations, MINPACK nfev; residual "
        "evals include finite differences; x projected: problems whose final x left the box; "
        "CPU s: this process's CPU time over the solve (all threads), less sensitive than wall "
        "time to other work on the machine; load 1-min: load average at the start and end.",
    ]
    out += [
        "",
        f"(a) solved {len(batches)} times (the first before the baselines, one after each "
        "of them, the rest back to back): wall s "
        + ", ".join(f"{b.seconds:.2f}" for b in batches)
        + "; CPU s "
        + ", ".join(f"{b.cpu_seconds:.2f}" for b in batches)
        + "; the table and the ratios give the median of each"
        + (
            "; the same solutions each time."
            if same_solutions(batches)
            else "; NOT the same solutions each time (the table scores the first)."
        ),
    ]
    for run, sc, times in zip(runs[1:], scores[1:], targets[1:], strict=True):
        out.append(target_line((runs[0], scores[0]), (run, sc), times))
    if not args.skip_throughput:
        chars = embedded_characters()[: args.chars]
        out += [""] + throughput(chars, app, log, args.throughput_repeats)
    out += ["", f"Load average {load_average()} at the end (start {load_start})."]
    text = "\n".join(out) + "\n"
    print(text, end="")
    if args.out:
        atomic_write_text(args.out, text)


if __name__ == "__main__":
    main()
