"""The writing twin: its time per effect, and the size of its gap against the real one.

    python benchmarks/bench_twin.py [--runs DIR ...] [--chars 思我] [--preset realistic]
                                    [--zero-gap N]

For each character (a run directory of ``scripts/optimize.py`` with ``--runs``,
else optimised here) the twin writes it with the preset (``realistic``: every
effect on) and the row gives the seconds of each stage, the arm simulation's
real-time factor, and the gap of the scan against ``torchcalli.simulate`` of the
same trajectory at 512 px (ink = gray < 128, no registration): IoU and the
fraction of the simulated ink the scan holds. The real gap, measured the same
way on the paper authors' scans against their own simulations
(``../shared/realdata/wang2020``, when present), is printed beside it.
``--zero-gap N``: the ideal twin against ``simulate`` on the first N embedded
characters (their initial trajectories).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import cv2
import numpy as np
import torch
from common import load_average, machine  # benchmarks/ is on sys.path as a script

from torchcalli.canvas import Canvas
from torchcalli.chars import embedded_characters, load_character
from torchcalli.config import AppConfig
from torchcalli.optimize import composite, initial_result, optimize_character, setup
from torchcalli.pipeline import load_run
from torchcalli.simulate import as_brush, simulate
from torchcalli.twin import TwinConfig, as_twin_config, write_twin

REALDATA = Path(__file__).resolve().parents[2] / "shared" / "realdata" / "wang2020"
#: The authors' scans and the simulation of the same trajectory.
REAL_PAIRS = {
    "思": [
        (f"scans/Si-opt-dynamic{k}.png", "si_simulation/simu_opt_dynamicBrush.png")
        for k in (1, 2, 3)
    ],
    "我": [("scans/Wo-opt-dynamic.png", "wo_simulation/wo_opt_deg4_simu.png")],
}


def gray(path: Path, pixels: int = 512) -> np.ndarray:
    """A scan read by content (some .png files are JPEG inside), gray, at ``pixels``."""
    img = cv2.imdecode(np.frombuffer(path.read_bytes(), np.uint8), cv2.IMREAD_GRAYSCALE)
    return cv2.resize(img, (pixels, pixels), interpolation=cv2.INTER_AREA)


def gap(scan: np.ndarray, sim: np.ndarray) -> tuple[float, float]:
    """IoU and ink ratio of two gray images, ink = gray < 128."""
    a, b = scan < 128, sim < 128
    return float((a & b).sum() / max((a | b).sum(), 1)), float(a.sum() / max(b.sum(), 1))


def preset(name: str) -> TwinConfig:
    from omegaconf import OmegaConf

    path = Path(__file__).resolve().parents[1] / "conf" / "twin" / f"{name}.yaml"
    data = OmegaConf.load(path)
    data.pop("defaults", None)
    return as_twin_config(data)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", nargs="*", type=Path, default=[])
    parser.add_argument("--chars", default="思我")
    parser.add_argument("--preset", default="realistic")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--zero-gap", type=int, default=0)
    parser.add_argument("--threads", type=int, help="torch threads (default: torch's)")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    print(f"machine: {machine()}; load {load_average()}")
    runs = [load_run(d) for d in args.runs]
    if not runs:
        for c in args.chars:
            app = AppConfig(tensorboard=False)
            runs.append((optimize_character(c, app), app))
    world = preset(args.preset)
    print(f"twin preset {args.preset}: effects {', '.join(world.enabled) or 'none'}")
    print(
        f"{'char':<4} {'plan':>6} {'arm':>6} {'brush':>6} {'paper':>6} {'scan':>6} "
        f"{'total s':>8} {'arm RTF':>8} {'IoU':>6} {'ink':>6}"
    )
    for result, app in runs:
        t0 = time.perf_counter()
        scan = write_twin(result, world, app, seed=args.seed)
        total = time.perf_counter() - t0
        canvas = Canvas(size_mm=app.canvas.size_mm, pixels=app.canvas.eval_pixels)
        with torch.no_grad():
            ink = simulate(result.trajectory, as_brush(app.brush), canvas, schedule=result.schedule)
        sim = np.round((1 - composite(ink).numpy()) * 255).astype(np.uint8)
        iou, ratio = gap(scan.observed.numpy(), sim)
        t = scan.timings
        rtf = scan.truth.get("arm", {}).get("real_time_factor", float("nan"))
        print(
            f"{result.char:<4} {t['plan']:6.1f} {t['arm']:6.1f} {t['brush']:6.1f} "
            f"{t['paper']:6.1f} {t['scan']:6.1f} {total:8.1f} {rtf:8.1f} {iou:6.3f} {ratio:6.3f}"
        )
    if REALDATA.is_dir():
        print("the real gap (the authors' scans against their simulation, 512 px):")
        for char, pairs in REAL_PAIRS.items():
            for scan_name, sim_name in pairs:
                iou, ratio = gap(gray(REALDATA / scan_name), gray(REALDATA / sim_name))
                print(f"  {char} {scan_name:<28} IoU {iou:.3f}  ink {ratio:.3f}")
    if args.zero_gap:
        print("zero gap: the ideal twin against simulate, initial trajectories, 512 px")
        worst = 1.0
        for c in embedded_characters()[: args.zero_gap]:
            app = AppConfig(tensorboard=False)
            result = initial_result(load_character(c), setup(app))
            scan = write_twin(result, TwinConfig(), app)
            canvas = Canvas(size_mm=app.canvas.size_mm, pixels=app.canvas.eval_pixels)
            ink = simulate(result.trajectory, as_brush(app.brush), canvas, schedule=result.schedule)
            sim = np.round((1 - composite(ink).numpy()) * 255).astype(np.uint8)
            iou, _ = gap(scan.observed.numpy(), sim)
            worst = min(worst, iou)
            print(f"  {c} IoU {iou:.4f}")
        print(f"  worst IoU {worst:.4f} over {args.zero_gap} characters (target >= 0.98)")


if __name__ == "__main__":
    main()
