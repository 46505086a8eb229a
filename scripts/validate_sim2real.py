#!/usr/bin/env python
"""Blind validation of the sim-to-real diagnosis.

    python scripts/validate_sim2real.py trials=30 [seed=0] [source=twin] [out=FILE.json]

``source=twin`` (the default) draws each trial's world from the writing twin: one
twin effect (arm, placement, ink, paper, scan; none; or bristles, outside the
catalog). ``source=families`` draws one form of an effect family written apart
from the twin and the catalog (lag, ink, bleed, placement, registration, brush;
none; or wobble, splatter, a stroke twice, a missing stroke, outside the catalog;
``torchcalli/sim2real/families.py``). ``source=both`` runs ``trials`` of each.
Each trial draws a character outside the ones the diagnosis was tuned on and its
world at a random strength, writes the optimised character in that world,
diagnoses the scan blind (the twin's truth is never read), re-plans with the
fitted effects and writes again. Prints one row per trial, the confusion matrix,
the identification accuracy, the confident misattributions outside the catalog,
the median held-out shrink when the effect is identified, and how often the
re-planned writing is closer to the reference, per source. ``out`` keeps the rows
as JSON.
"""

from __future__ import annotations

from pathlib import Path

from torchcalli.cli import prepare_argv, quiet_hydra, run_hydra, user_errors
from torchcalli.jobs import ValidateJobConfig, read_job, store_configs

prepare_argv(("out", "validate.chars"), schema=ValidateJobConfig)
quiet_hydra()  # this job writes only its own outputs: no Hydra run folder, no log file

import hydra
from omegaconf import DictConfig

store_configs()


def _row(r: dict) -> str:
    shrink = "-" if r.get("shrink") is None else f"{100 * r['shrink']:.0f}%"
    ref = r.get("iou_reference")
    replan = "-" if ref is None else f"{ref['unadapted']:.3f}->{ref['adapted']:.3f}"
    expected = r["expected"]
    ok = "ok" if expected is not None and r["primary"] in expected else "  "
    named = "outside" if expected is None else "/".join(expected)
    return (
        f"{r['trial']:>3} {r['char']} {r['effect']:<34} {named:<24} "
        f"{r['primary']:<14} {ok} {shrink:>6} {replan:>13} {r['time_s']:6.1f}"
    )


def _tables(rows: list[dict], source: str) -> dict:
    from torchcalli.sim2real.validate import summarise

    s = summarise(rows)
    print(f"confusion ({source}; rows: the world's effect, columns: the verdict):")
    labels = sorted({lab for row in s["confusion"].values() for lab in row})
    print("  " + " " * 34 + " ".join(f"{lab[:12]:>12}" for lab in labels))
    for effect, row in s["confusion"].items():
        print(f"  {effect:<34}" + " ".join(f"{row.get(lab, 0):>12}" for lab in labels))

    def pct(v):
        return "-" if v is None else f"{100 * v:.0f} %"

    print(
        f"{source}: identified (catalog effects, {s['covered']} trials): "
        f"{pct(s['accuracy_covered'])}; 'none' when no effect: {pct(s['none_correct'])}; "
        f"confident misattribution outside the catalog ({s['outside']} trials): "
        f"{pct(s['confident_misattribution_outside'])}; median held-out shrink when "
        f"identified: {pct(s['median_shrink_correct'])}; re-planned closer to the "
        f"reference: {pct(s['replanned_closer'])} of {s['replanned']} "
        f"({s['nothing_to_plan']} with nothing to plan for); {s['time_s'] / 60:.1f} min"
    )
    return s


@hydra.main(version_base="1.3", config_path="../conf", config_name="validate")
@user_errors
def main(cfg: DictConfig) -> None:
    import json
    import tempfile

    import torch

    from torchcalli.io import atomic_write_text
    from torchcalli.sim2real.validate import pool_of, trial

    data = read_job("validate", cfg)
    vcfg = data.validate
    torch.set_num_threads(1)
    pool = pool_of(vcfg)
    sources = ["twin", "families"] if vcfg.source == "both" else [vcfg.source]
    print(
        f"{vcfg.trials} trials a source ({', '.join(sources)}), seed {vcfg.seed}, "
        f"characters from: {''.join(pool)}"
    )
    rows, summaries = [], {}
    with tempfile.TemporaryDirectory() as tmp:
        for source in sources:
            print(
                f"  # ch {'world':<34} {'expected':<24} verdict           shrink  replan "
                "IoU ref  time s"
            )
            mine = []
            for i in range(vcfg.trials):
                mine.append(trial(i, vcfg, pool, Path(tmp), source))
                print(_row(mine[-1]), flush=True)
            rows += mine
            summaries[source] = _tables(mine, source)
    if data.out:
        doc = {"summary": summaries, "rows": rows}
        atomic_write_text(data.out, json.dumps(doc, indent=1, ensure_ascii=False))


if __name__ == "__main__":
    run_hydra(main)
