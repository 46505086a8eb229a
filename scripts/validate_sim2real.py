#!/usr/bin/env python
"""Blind validation of the sim-to-real diagnosis on the writing twin.

    python scripts/validate_sim2real.py trials=30 [seed=0] [out=FILE.json]

Each trial draws a character outside the ones the diagnosis was tuned on, one
twin effect (arm, calibration, ink, paper, scan; none; or bristles, outside the
catalog) at a random strength, writes the optimised character in that world,
diagnoses the scan blind (the twin's truth is never read), re-plans with the
fitted effects and writes again. Prints one row per trial, the confusion matrix,
the identification accuracy, the confident misattributions outside the catalog,
the median held-out shrink when the effect is identified, and how often the
re-planned writing is closer to the reference. ``out`` keeps the rows as JSON.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from torchcalli.cli import prepare_argv, quiet_hydra, run_hydra, user_errors
from torchcalli.sim2real.validate import ValidateConfig


@dataclass
class ValidateJobConfig:
    defaults: list[Any] = field(default_factory=lambda: ["_self_"])
    validate: ValidateConfig = field(default_factory=ValidateConfig)
    trials: int | None = None  # shorthands for validate.trials, validate.seed
    seed: int | None = None
    out: str | None = None


prepare_argv(("out", "validate.chars"), schema=ValidateJobConfig)
quiet_hydra()  # this job writes only its own outputs: no Hydra run folder, no log file

import hydra
from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig, OmegaConf

ConfigStore.instance().store(name="validate_job", node=ValidateJobConfig)


def _row(r: dict) -> str:
    shrink = "-" if r.get("shrink") is None else f"{100 * r['shrink']:.0f}%"
    ref = r.get("iou_reference")
    replan = "-" if ref is None else f"{ref['unadapted']:.3f}->{ref['adapted']:.3f}"
    ok = "ok" if r["primary"] == r["expected"] else "  "
    return (
        f"{r['trial']:>3} {r['char']} {r['effect']:<11} {str(r['expected']):<14} "
        f"{r['primary']:<14} {ok} {shrink:>6} {replan:>13} {r['time_s']:6.1f}"
    )


@hydra.main(version_base="1.3", config_path=None, config_name="validate_job")
@user_errors
def main(cfg: DictConfig) -> None:
    import json
    import tempfile

    import torch

    from torchcalli.io import atomic_write_text
    from torchcalli.sim2real.validate import pool_of, summarise, trial

    data = OmegaConf.to_object(cfg)
    vcfg: ValidateConfig = data.validate
    if data.trials is not None:
        vcfg.trials = int(data.trials)
    if data.seed is not None:
        vcfg.seed = int(data.seed)
    vcfg.check()
    torch.set_num_threads(1)
    pool = pool_of(vcfg)
    print(f"{vcfg.trials} trials, seed {vcfg.seed}, characters from: {''.join(pool)}")
    print("  # ch effect      expected       verdict           shrink  replan IoU ref  time s")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(vcfg.trials):
            rows.append(trial(i, vcfg, pool, Path(tmp)))
            print(_row(rows[-1]), flush=True)
    s = summarise(rows)
    print("confusion (rows: the twin's effect, columns: the verdict):")
    labels = sorted({lab for row in s["confusion"].values() for lab in row})
    print("  " + " " * 12 + " ".join(f"{lab[:12]:>12}" for lab in labels))
    for effect, row in s["confusion"].items():
        print(f"  {effect:<12}" + " ".join(f"{row.get(lab, 0):>12}" for lab in labels))

    def pct(v):
        return "-" if v is None else f"{100 * v:.0f} %"

    print(
        f"identified (catalog effects, {s['covered']} trials): {pct(s['accuracy_covered'])}; "
        f"'none' when no effect: {pct(s['none_correct'])}; confident misattribution outside "
        f"the catalog ({s['outside']} trials): {pct(s['confident_misattribution_outside'])}; "
        f"median held-out shrink when identified: {pct(s['median_shrink_correct'])}; "
        f"re-planned closer to the reference: {pct(s['replanned_closer'])} of "
        f"{s['replanned']} ({s['nothing_to_plan']} with nothing to plan for); "
        f"{s['time_s'] / 60:.1f} min"
    )
    if data.out:
        atomic_write_text(data.out, json.dumps({"summary": s, "rows": rows}, indent=1))


if __name__ == "__main__":
    run_hydra(main)
