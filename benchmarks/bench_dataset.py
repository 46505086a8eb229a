"""The dataset job on a local Ray against the same characters in one process.

    python benchmarks/bench_dataset.py [--chars 8] [--batch-size 2] [--workers 2]

Baseline: this process optimises the first N embedded characters batch by batch
(``optimize_characters``, torch on every core). Project: ``scripts/dataset.py``'s
job (:func:`torchcalli.data.build.build`) on a local Ray of ``--workers`` cores,
one task a batch, Ray's start included. Both with the same settings and batches,
one after the other in this run. Printed: characters per hour of each and their
ratio, the time for all 9,574 characters projected from the project's time per
stroke (the fetched database's stroke count, when it is there), disk per
character and the peak resident memory of a Ray worker.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from common import load_average, machine  # benchmarks/ is on sys.path as a script

from torchcalli.chars import FETCHED_NAME, FULL_COUNT, cache_dir, embedded_characters
from torchcalli.data.build import RayConfig, build, read_index
from torchcalli.jobs import DatasetJobConfig
from torchcalli.optimize import optimize_characters


def database_strokes() -> int | None:
    """Strokes of the whole fetched database, or None when it is not fetched."""
    folder = cache_dir() / FETCHED_NAME
    if not folder.is_dir():
        return None
    return sum(len(json.loads(p.read_text("utf-8"))["medians"]) for p in folder.glob("*.json"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--chars", type=int, default=8)
    ap.add_argument("--batch-size", type=int, default=2)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    chars = embedded_characters()[: args.chars]
    print(f"machine: {machine()}; load {load_average()}")
    print(f"{len(chars)} characters ({''.join(chars)}), batches of {args.batch_size}")

    t0 = time.perf_counter()
    for i in range(0, len(chars), args.batch_size):
        optimize_characters(chars[i : i + args.batch_size], {"device": "cpu"})
    base = time.perf_counter() - t0

    with tempfile.TemporaryDirectory() as tmp:
        job = DatasetJobConfig(
            out=str(Path(tmp) / "ds"),
            chars="".join(chars),
            batch_size=args.batch_size,
            progress=False,
            device="cpu",
            ray=RayConfig(num_cpus=args.workers),
        )
        t0 = time.perf_counter()
        summary = build(job)
        wall = time.perf_counter() - t0
        rows = [r for r in read_index(job.out) if r["status"] == "ok"]
        disk = sum(p.stat().st_size for p in Path(job.out).iterdir())
    strokes = sum(r["strokes"] for r in rows)
    peak = max(r["peak_rss_mib"] for r in rows)
    rate_base, rate = 3600 * len(chars) / base, 3600 * len(rows) / wall
    print(f"{'':28} {'wall s':>8} {'chars/hour':>11}")
    print(f"{'one process (baseline)':28} {base:8.1f} {rate_base:11.0f}")
    print(f"{f'local Ray, {args.workers} workers':28} {wall:8.1f} {rate:11.0f}")
    print(f"ratio (Ray / one process): {rate / rate_base:.2f}x; {summary['failed']} failed")
    total = database_strokes()
    if total is None:
        est, how = FULL_COUNT * wall / len(rows), "characters like these (database not fetched)"
    else:
        est, how = total * wall / strokes, f"{total:,} strokes of the fetched database"
    print(
        f"all {FULL_COUNT:,} characters: {est / 3600:.1f} h projected ({how}; "
        f"{wall / strokes:.2f} s a stroke here)"
    )
    print(f"disk: {disk / len(rows) / 1024:.0f} KiB a character; peak worker RSS {peak:.0f} MiB")


if __name__ == "__main__":
    main()
