"""Quality of the main job over the embedded characters (not a test: minutes of CPU).

    python benchmarks/bench_quality.py [--chars 思我空鸟永] [--brush dynamic|simple]
        [--refine-pixels 256] [--out FILE]

Prints one row per character: IoU (ink > 0.5 against reference > 0.5) of the
whole character before and after optimisation at 128 px (the optimisation
canvas) and 512 px, the worst stroke, and the solve time; then the issue's
bars: IoU >= 0.90 at 128 px on 思 我 空 鸟 永, and above the initial IoU for
every character; and the 512 px bars: mean >= 0.93, 思 >= 0.93, 我 >= 0.92, none
below 0.85.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch
from common import load_average, machine  # benchmarks/ is on sys.path as a script

from torchcalli.chars import embedded_characters
from torchcalli.config import AppConfig, SimpleBrushConfig
from torchcalli.optimize import optimize_character

BAR = "思我空鸟永"
#: The 512 px bars on the optimised IoU, besides the mean >= 0.93 and none < 0.85.
BAR_512 = {"思": 0.93, "我": 0.92}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--chars", default="".join(embedded_characters()))
    parser.add_argument("--brush", default="dynamic", choices=["dynamic", "simple"])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--out", type=Path)
    parser.add_argument(
        "--refine-pixels", type=int, default=0, help="optimize.refine_pixels (0: one resolution)"
    )
    parser.add_argument("--threads", type=int, help="torch threads (default: torch's)")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    cfg = AppConfig(device=args.device, tensorboard=False)
    cfg.optimize.refine_pixels = args.refine_pixels
    if args.brush == "simple":
        cfg.brush = SimpleBrushConfig()
    lines = [
        f"machine: {machine(args.device)}; load average {load_average()}",
        f"brush {args.brush}; refine_pixels {args.refine_pixels}; {AppConfig().solver}",
        "",
        "| char | strokes | IoU init | IoU opt | IoU 512 init | IoU 512 opt | worst stroke "
        "| solve s |",
        "|---|---|---|---|---|---|---|---|",
    ]
    print("\n".join(lines), flush=True)
    rows, t0 = [], time.perf_counter()
    for ch in args.chars:
        m = optimize_character(ch, cfg).metrics
        worst = min(st["iou"] for st in m["strokes"])
        iou, iou5 = m["iou"], m["iou_512"]
        row = (
            f"| {ch} | {len(m['strokes'])} | {iou['initial']:.3f} | {iou['optimized']:.3f} "
            f"| {iou5['initial']:.3f} | {iou5['optimized']:.3f} | {worst:.3f} "
            f"| {m['time_s']['solve']:.1f} |"
        )
        rows.append((ch, m))
        lines.append(row)
        print(row, flush=True)
    bar = [(ch, m["iou"]["optimized"]) for ch, m in rows if ch in BAR]
    better = [ch for ch, m in rows if m["iou"]["optimized"] > m["iou"]["initial"]]
    mean = sum(m["iou"]["optimized"] for _, m in rows) / len(rows)
    at512 = {ch: m["iou_512"]["optimized"] for ch, m in rows}
    mean512 = sum(at512.values()) / len(at512)
    worst512 = min(at512, key=at512.get)
    bars512 = [f"mean {mean512:.3f} >= 0.93 {'yes' if mean512 >= 0.93 else 'NO'}"]
    bars512 += [
        f"{ch} {at512[ch]:.3f} >= {bar} {'yes' if at512[ch] >= bar else 'NO'}"
        for ch, bar in BAR_512.items()
        if ch in at512
    ]
    bars512.append(
        f"lowest {worst512} {at512[worst512]:.3f} >= 0.85 "
        f"{'yes' if at512[worst512] >= 0.85 else 'NO'}"
    )
    summary = [
        "",
        f"mean optimised IoU at 128 px over {len(rows)} characters: {mean:.3f}",
        "at 512 px: " + ", ".join(bars512),
        "IoU >= 0.90 at 128 px: "
        + ", ".join(f"{ch} {v:.3f} {'yes' if v >= 0.90 else 'NO'}" for ch, v in bar),
        f"optimised IoU above initial: {len(better)}/{len(rows)}",
        f"wall time {time.perf_counter() - t0:.0f} s",
    ]
    lines += summary
    print("\n".join(summary))
    if args.out:
        args.out.write_text("\n".join(lines) + "\n", encoding="utf-8")


if __name__ == "__main__":
    torch.manual_seed(0)
    main()
