"""One batched torchcalli.lm.solve against the sequential baselines.

A synthetic batch of curve fits: each problem fits three Gaussian bumps and an
offset (P = 10) to R noisy samples, from a perturbed start. The batch is solved
by torchcalli.lm in one call (forward-mode autograd Jacobian, and central
differences for a like-for-like comparison with the baselines), and one problem
after another by GTSAM's LM (the paper's way) and scipy's MINPACK LM.

    python benchmarks/bench_lm.py [--problems 64] [--residuals 2000] [--device cpu] [--threads 1]

Cost convention everywhere: 0.5 * ||r||^2, recomputed from each solver's x.
The stopping rules match as far as the APIs allow: a relative cost decrease
``--tol`` (GTSAM's relativeErrorTol, MINPACK's ftol, LMConfig.cost_tol), step
and gradient tolerances where the solver has them, at most ``--iters``
iterations (GTSAM counts outer iterations, torchcalli.lm every trial step).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from baselines import solve_gtsam_sequential, solve_scipy_sequential  # noqa: E402

from torchcalli.lm import (  # noqa: E402
    LMConfig,
    autograd_jacobian,
    finite_difference_jacobian,
    solve,
)

N_BUMPS = 3


def make_batch(n_problems: int, n_residuals: int, seed: int = 0):
    """Returns t (R,), y (B, R), truth (B, P) and x0 (B, P) of the synthetic fits."""
    gen = np.random.default_rng(seed)
    t = np.linspace(0.0, 10.0, n_residuals)
    amp = gen.uniform(0.5, 2.0, (n_problems, N_BUMPS))
    mean = np.array([2.0, 5.0, 8.0]) + gen.uniform(-0.5, 0.5, (n_problems, N_BUMPS))
    width = gen.uniform(0.4, 1.2, (n_problems, N_BUMPS))
    offset = gen.uniform(-0.2, 0.2, (n_problems, 1))
    truth = np.concatenate([np.stack([amp, mean, width], -1).reshape(n_problems, -1), offset], 1)
    y = model_np(truth, t) + 0.05 * gen.standard_normal((n_problems, n_residuals))
    x0 = truth.copy()
    x0[:, 0:9:3] *= 1 + 0.2 * gen.standard_normal((n_problems, N_BUMPS))  # amplitudes
    x0[:, 1:9:3] += 0.4 * gen.standard_normal((n_problems, N_BUMPS))  # means
    x0[:, 2:9:3] *= 1 + 0.2 * gen.standard_normal((n_problems, N_BUMPS))  # widths
    x0[:, 9] = 0.0
    return t, y, truth, x0


def model_np(x: np.ndarray, t: np.ndarray) -> np.ndarray:
    """y (B, R) of parameters x (B, P) at times t (R,)."""
    bumps = x[:, :9].reshape(-1, N_BUMPS, 3)
    a, m, s = bumps[..., 0:1], bumps[..., 1:2], bumps[..., 2:3]
    return (a * np.exp(-0.5 * ((t - m) / s) ** 2)).sum(1) + x[:, 9:10]


def model_torch(x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """y (B, R) of parameters x (B, P) at times t (R,)."""
    bumps = x[:, :9].reshape(-1, N_BUMPS, 3)
    a, m, s = bumps[..., 0:1], bumps[..., 1:2], bumps[..., 2:3]
    return (a * torch.exp(-0.5 * ((t - m) / s) ** 2)).sum(1) + x[:, 9:10]


def run_torch(t, y, x0, cfg, device, fd_step=None):
    """Solves the whole batch in one call.

    Returns:
        x (B, P) numpy, info, wall seconds, seconds inside the residual and
        Jacobian calls (the rest is the solver's own overhead).
    """
    tt = torch.as_tensor(t, device=device)
    yy = torch.as_tensor(y, device=device)

    def residual(x, index):
        return model_torch(x, tt) - yy[index]

    if fd_step is None:
        jacobian = autograd_jacobian(residual)
    else:

        def jacobian(x, index):
            return finite_difference_jacobian(residual, x, index, fd_step)

    inside = [0.0]

    def timed(fn):
        def call(x, index):
            start = time.perf_counter()
            out = fn(x, index)
            if device.type == "cuda":
                torch.cuda.synchronize()
            inside[0] += time.perf_counter() - start
            return out

        return call

    xx0 = torch.as_tensor(x0, device=device)
    solve(residual, xx0[:2], jacobian=jacobian, cfg=LMConfig(max_iters=2))  # warm-up
    if device.type == "cuda":
        torch.cuda.synchronize()
    start = time.perf_counter()
    x, info = solve(timed(residual), xx0, jacobian=timed(jacobian), cfg=cfg)
    if device.type == "cuda":
        torch.cuda.synchronize()
    return x.cpu().numpy(), info, time.perf_counter() - start, inside[0]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--problems", type=int, default=64)
    parser.add_argument("--residuals", type=int, default=2000)
    parser.add_argument("--iters", type=int, default=100)
    parser.add_argument("--tol", type=float, default=1e-8)
    parser.add_argument("--lambda-init", type=float, default=1e3, help="the paper's code: 1e3")
    parser.add_argument("--fd-step", type=float, default=1e-6)
    parser.add_argument("--device", default="cpu")
    parser.add_argument(
        "--threads", type=int, default=1, help="torch CPU threads (1: like the baselines)"
    )
    parser.add_argument("--skip-gtsam", action="store_true")
    args = parser.parse_args()
    device = torch.device(args.device)
    torch.set_num_threads(args.threads)

    t, y, _, x0 = make_batch(args.problems, args.residuals)
    problems = [(lambda x, b=b: model_np(x[None], t)[0] - y[b], x0[b]) for b in range(len(y))]
    cfg = LMConfig(
        max_iters=args.iters,
        lambda_init=args.lambda_init,
        cost_tol=args.tol,
        step_tol=args.tol,
        grad_tol=args.tol,
    )

    def cost_of(x):
        r = model_np(x, t) - y
        return 0.5 * (r * r).sum(1)

    rows = []  # name, costs (B,), mean iterations, seconds
    overhead = {}
    for name, fd in (("torchcalli.lm, autograd J", None), ("torchcalli.lm, central-diff J", 1)):
        x, info, sec, inside = run_torch(
            t, y, x0, cfg, device, fd_step=None if fd is None else args.fd_step
        )
        rows.append((name, cost_of(x), info.iterations.float().mean(), sec))
        overhead[name] = sec - inside
    if not args.skip_gtsam:
        res = solve_gtsam_sequential(
            problems,
            lambda_init=args.lambda_init,
            max_iters=args.iters,
            rel_tol=args.tol,
            abs_tol=0.0,
            fd_step=args.fd_step,
        )
        rows.append(
            (
                "GTSAM LM, sequential (paper)",
                np.array([r.final_cost for r in res]),
                np.mean([r.iterations for r in res]),
                sum(r.seconds for r in res),
            )
        )
    res = solve_scipy_sequential(
        problems, max_nfev=100 * x0.shape[1], ftol=args.tol, xtol=args.tol, gtol=args.tol
    )
    rows.append(
        (
            "scipy MINPACK LM, sequential",
            np.array([r.final_cost for r in res]),
            np.mean([r.iterations for r in res]),
            sum(r.seconds for r in res),
        )
    )

    best = np.min(np.stack([r[1] for r in rows]), axis=0)
    device_name = torch.cuda.get_device_name(device) if device.type == "cuda" else "CPU"
    print(
        f"{args.problems} problems x {args.residuals} residuals x {x0.shape[1]} variables, "
        f"float64, {device_name}, torch threads {torch.get_num_threads()}, "
        f"lambda_init {args.lambda_init:g}, tol {args.tol:g}"
    )
    print(f"start cost (sum) {cost_of(x0).sum():.6f}")
    header = (
        f"{'solver':32s} {'cost (sum)':>12s} {'at best':>8s} {'iters':>7s} "
        f"{'wall s':>8s} {'x torch':>8s}"
    )
    print(header)
    print("-" * len(header))
    ref = rows[0][3]
    for name, costs, iters, sec in rows:
        at_best = np.mean(costs <= best * (1 + 1e-6) + 1e-12)
        print(
            f"{name:32s} {costs.sum():12.6f} {at_best:8.0%} {float(iters):7.1f} "
            f"{sec:8.3f} {sec / ref:8.1f}"
        )
    print(
        "at best: share of problems within 1e-6 (relative) of the lowest cost any solver "
        "found; iters: mean per problem (torchcalli.lm: trial steps, GTSAM: outer "
        "iterations, scipy: nfev); x torch: wall time / torchcalli.lm autograd."
    )
    for name, sec in overhead.items():
        print(f"{name}: {sec:.3f} s of the wall time spent outside residual/Jacobian calls")


if __name__ == "__main__":
    main()
