#!/usr/bin/env python
"""The Jacobian of 思's LM batch with diagnosed effects: EffectBrush's own tangents
against forward mode through the whole brush (the path it took before).

The batch of bench_simulator (9 strokes x orders 3..8, 80 samples, 128 px, the
dynamic brush) under footprint effects (width_scale, touch_down) and under points
and footprint effects (height_offset, width_scale); the two paths alternate in one
process. ``python benchmarks/bench_effect_jacobian.py [--repeats 5]``
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch
from bench_simulator import problems  # benchmarks/ is on sys.path as a script
from common import load_average, machine

from torchcalli.brush import DynamicBrushConfig, build_brush
from torchcalli.canvas import Canvas
from torchcalli.effects import EffectBrush, get
from torchcalli.simulate import render_jacobian

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repository root
from tests.reference import ForwardMode  # noqa: E402  the forward-mode baseline, beside the tests

SETS = {
    "footprint effects": {"width_scale": [1.1, 0.4], "touch_down": [2.0, 3.0]},
    "points and footprint effects": {"height_offset": [0.3], "width_scale": [1.1]},
}


def effect_values(name: str, first: list[float]) -> torch.Tensor:
    out = get(name).identity.clone()
    out[: len(first)] = torch.tensor(first, dtype=out.dtype)
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    canvas = Canvas(size_mm=120.0, pixels=128)
    nodes, batch = problems("思", 2.25, 80, canvas, "cpu")
    brush = build_brush(DynamicBrushConfig())
    print(f"# {machine()}; load {load_average()}; {nodes.shape[0]} problems, 80 samples, 128 px")
    print("| effects | EffectBrush tangents | forward mode | ratio | max abs difference |")
    print("|---|---:|---:|---:|---:|")
    for label, chosen in SETS.items():
        eb = EffectBrush(brush, [(get(k), effect_values(k, v)) for k, v in chosen.items()], 20, 120)
        times = {"fast": [], "jvp": []}
        out = {}
        for _ in range(args.repeats + 1):  # the first is a warm-up
            for key, b in (("fast", eb), ("jvp", ForwardMode(eb))):
                t0 = time.perf_counter()
                out[key] = render_jacobian(nodes, batch, b, canvas, compact=True)
                times[key].append(time.perf_counter() - t0)
        fast, jvp = (statistics.median(times[k][1:]) for k in ("fast", "jvp"))
        diff = float((out["fast"][1] - out["jvp"][1]).abs().max())
        print(f"| {label} | {fast:.3f} s | {jvp:.3f} s | {jvp / fast:.2f}x | {diff:.1e} |")


if __name__ == "__main__":
    main()
