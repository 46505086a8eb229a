"""The time of one diagnosis, on a twin scan whose effect is known.

    python benchmarks/bench_diagnose.py [--run DIR] [--char 思] [--height -0.8] [--threads 1]

Optimises the character (or reads a run directory), writes it with the twin's
sheet ``--height`` mm off (the ``placement`` effect), and diagnoses the scan:
prints the wall time of the registration and gap ("where"), of the fits of all
hypotheses ("fit") and in all, with the verdict and the fitted height. The
bar: one character in <= 60 s on this project's 2-core CPU.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch
from common import load_average, machine, peak_rss_mib  # benchmarks/ is on sys.path

from torchcalli.config import AppConfig
from torchcalli.optimize import optimize_character
from torchcalli.pipeline import load_run
from torchcalli.sim2real.diagnose import diagnose, observed_ink
from torchcalli.twin import TwinConfig, write_twin


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", type=Path)
    parser.add_argument("--char", default="思")
    parser.add_argument("--height", type=float, default=-0.8)
    parser.add_argument("--threads", type=int, help="torch threads (default: torch's)")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    print(f"machine: {machine()}; load {load_average()}")
    if args.run:
        result, app = load_run(args.run)
    else:
        app = AppConfig(tensorboard=False)
        result = optimize_character(args.char, app)
    world = TwinConfig(name="placement")
    world.placement.enabled = True
    world.placement.height_mm = args.height
    scan = write_twin(result, world, app)
    t0 = time.perf_counter()
    d = diagnose(result, app, observed_ink(scan.observed))
    wall = time.perf_counter() - t0
    t = d.report["time_s"]
    chosen = d.report["chosen"] or {}
    height = chosen.get("params", {}).get("height_offset", {}).get("height_mm")
    print(
        f"{result.char}: {len(result.orders)} strokes; where {t['where']:.1f} s, fit "
        f"{t['fit']:.1f} s, diagnosis {wall:.1f} s wall (bar <= 60 s); peak RSS "
        f"{peak_rss_mib():.0f} MiB"
    )
    print(
        f"verdict {d.report['verdict']}; true height {args.height} mm, fitted "
        f"{'-' if height is None else f'{height:.2f} mm'}"
    )


if __name__ == "__main__":
    main()
