#!/usr/bin/env python
"""Simulator timings: forward image and full Jacobian of a character's LM batch.

The batch is the optimiser's: every stroke of 思 times the polynomial orders
3..8 (9 strokes x 6 = 54 problems), 50 samples per stroke, 128 x 128 px, the
dynamic brush, initial nodes from the stroke medians at a constant press depth
(z0 = 2.25 mm as the paper's code, and 5 mm where the marks are wider).

Measured: ``render_points`` (forward), ``render_jacobian`` (images and the
Jacobian of all 54 x 16384 residuals with respect to all 54 x 27 node values,
built through the footprint parameters and per-splat windows), and the naive
reference: torch.func.jacfwd of the whole composition (brush loop + every
splat against every pixel), one problem at a time, on a smaller case, beside
the fast path on the same case. Times are the minimum and median of
``--repeats`` runs after a warm-up. Peak memory: on CPU the process's peak
resident set (resource.getrusage ru_maxrss), on CUDA
torch.cuda.max_memory_allocated.

    python benchmarks/bench_simulator.py [--device cuda] [--repeats 5]
"""

from __future__ import annotations

import argparse
import resource
import statistics
import sys
import time
from pathlib import Path

import torch
from torch.func import jacfwd, vmap

from torchcalli.brush import DynamicBrushConfig, build_brush
from torchcalli.canvas import Canvas
from torchcalli.chars import load_character
from torchcalli.render import SplatConfig, footprint_splats
from torchcalli.simulate import render_jacobian, render_points
from torchcalli.traj import MAX_ORDER, MIN_ORDER, OrderBatch, nodes_from_median

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repository root
from tests.reference import rasterize_dense  # noqa: E402  the dense baseline, beside the tests

ORDERS = list(range(MIN_ORDER, MAX_ORDER + 1))


def problems(char: str, z0: float, samples: int, canvas: Canvas, device, strokes=None):
    """Nodes (B, 3, Nmax+1) and OrderBatch of every stroke x order of a character."""
    medians = load_character(char).medians_mm(canvas)
    if strokes is not None:
        medians = medians[:strokes]
    rows = [(s, n) for s in range(len(medians)) for n in ORDERS]
    batch = OrderBatch.build([n for _, n in rows], samples, device=device)
    nodes = torch.zeros(len(rows), 3, MAX_ORDER + 1)
    for b, (s, n) in enumerate(rows):
        nodes[b, :, : n + 1] = nodes_from_median(medians[s].double(), n, z0).float()
    return nodes.to(device), batch


def timed(fn, device, repeats: int) -> tuple[float, float]:
    """(min, median) seconds of ``fn()`` over ``repeats`` runs after one warm-up."""
    fn()
    times = []
    for _ in range(repeats):
        if device.type == "cuda":
            torch.cuda.synchronize()
        t0 = time.perf_counter()
        fn()
        if device.type == "cuda":
            torch.cuda.synchronize()
        times.append(time.perf_counter() - t0)
    return min(times), statistics.median(times)


def naive_jacobian(nodes, batch, brush, canvas, cfg):
    """vmap over problems (one at a time) of jacfwd of brush + dense rasteriser."""

    def one(x, matrix):  # (3, N+1), (M, N+1) -> (H*W,)
        fp, _ = brush.footprints((matrix @ x.T)[None])
        ink = rasterize_dense(footprint_splats(fp, cfg), canvas, cfg, truncate=False)
        return ink.reshape(-1)

    return vmap(jacfwd(one), chunk_size=1)(nodes, batch.matrix)


def peak_memory_mib(device) -> float:
    if device.type == "cuda":
        return torch.cuda.max_memory_allocated(device) / 2**20
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu", help="cpu or cuda")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--char", default="思")
    parser.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: default)")
    args = parser.parse_args()
    device = torch.device(args.device)
    if args.threads:
        torch.set_num_threads(args.threads)
    brush = build_brush(DynamicBrushConfig())
    cfg = SplatConfig()
    canvas = Canvas(size_mm=120.0, pixels=128)
    if device.type == "cuda":
        name = torch.cuda.get_device_name(device)
    else:
        name = f"CPU, {torch.get_num_threads()} torch threads"
    print(f"device: {name}; torch {torch.__version__}; brush dynamic; float32")
    print(f"peak memory before the cases: {peak_memory_mib(device):.0f} MiB")
    print()
    head = f"{'case':<34} {'B':>4} {'px':>4} {'forward s':>16} {'Jacobian s':>16} {'J shape':>18}"
    print(head)
    print("-" * len(head))
    full_jacobian = {}
    for z0 in (2.25, 5.0):
        nodes, batch = problems(args.char, z0, 50, canvas, device)
        if device.type == "cuda":
            torch.cuda.reset_peak_memory_stats(device)

        def forward(nodes=nodes, batch=batch):
            with torch.no_grad():
                return render_points(batch.dense(nodes), brush, canvas, splat=cfg)

        def jacobian(nodes=nodes, batch=batch):
            return render_jacobian(nodes, batch, brush, canvas, splat=cfg)

        f_min, f_med = timed(forward, device, args.repeats)
        j_min, j_med = timed(jacobian, device, args.repeats)
        full_jacobian[z0] = j_min
        shape = "x".join(str(s) for s in jacobian()[1].shape)
        print(
            f"{args.char} all strokes x orders, z0={z0:<4} mm {len(nodes):>4} {canvas.pixels:>4} "
            f"{f_min:7.3f} ({f_med:6.3f}) {j_min:7.3f} ({j_med:6.3f}) {shape:>18}"
        )
    print(f"peak memory after the full-size cases: {peak_memory_mib(device):.0f} MiB")
    print()
    # the naive reference on a case it can afford: one stroke x 6 orders at 64 px
    small = Canvas(size_mm=120.0, pixels=64)
    nodes, batch = problems(args.char, 5.0, 50, small, device, strokes=1)
    reps = max(1, min(args.repeats, 2))
    fast_min, _ = timed(
        lambda: render_jacobian(nodes, batch, brush, small, splat=cfg), device, reps
    )
    naive_min, _ = timed(lambda: naive_jacobian(nodes, batch, brush, small, cfg), device, reps)
    fast_j = render_jacobian(nodes, batch, brush, small, splat=cfg)[1]
    naive_j = naive_jacobian(nodes, batch, brush, small, cfg).reshape(fast_j.shape)
    err = (fast_j - naive_j).abs().max().item() / naive_j.abs().max().item()
    print(f"{'Jacobian, 1 stroke x 6 orders, 64 px':<40} {'seconds':>10}")
    print(f"{'  naive jacfwd (brush + dense splats)':<40} {naive_min:10.3f}")
    print(f"{'  fast (footprint chain rule, windows)':<40} {fast_min:10.4f}")
    print(f"  ratio naive / fast: {naive_min / fast_min:.0f}x; max |J_fast - J_naive| / max |J|")
    print(f"  = {err:.1e} (the fast path drops tails below cutoff {cfg.cutoff:g})")
    scale = (54 / len(nodes)) * (128 / 64) ** 2
    full = naive_min * scale
    print(f"  naive extrapolated to the full batch at 128 px (x{scale:.0f}): {full:.0f} s,")
    print(f"  {full / full_jacobian[5.0]:.0f}x the fast full-batch Jacobian at z0 = 5 mm")
    print(f"peak memory at the end: {peak_memory_mib(device):.0f} MiB")


if __name__ == "__main__":
    main()
