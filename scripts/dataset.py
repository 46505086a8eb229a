#!/usr/bin/env python
"""Optimise many characters into a dataset: ``python scripts/dataset.py out=DIR chars=...``.

``chars`` is ``all`` (the full database, fetched with npm when missing),
``embedded``, the characters themselves (``chars=思我空``) or a file of them. The
tasks run on Ray: a local one started inside the job (every core, the GPU where
there is one), or a cluster with ``ray.address=auto`` (or ``ray://host:10001``).
Writes ``DIR/shard-NNNNN.safetensors`` (whole, atomically), ``DIR/index.jsonl``
(a row a character: strokes, IoU at 128 and 512 px, time, status, shard) and
``DIR/settings.json``. Run again with the same settings, it resumes: finished
characters are not redone, but a shard that is missing or damaged (its sha256 is in
the index) is. While it runs it holds ``DIR/job.lock``: a second job on DIR is
refused. Every solve setting of ``conf/config.yaml`` applies
(``solver.max_iters=20``, ``brush=simple``). Read it with
:class:`torchcalli.data.TrajectoryDataset`. A user error prints one line, exit 2.
"""

from __future__ import annotations

from pathlib import Path

from torchcalli.cli import prepare_argv, quiet_hydra, run_hydra, user_errors
from torchcalli.jobs import DatasetJobConfig

CONF = Path(__file__).resolve().parents[1] / "conf"
ELSEWHERE = {"char": "a setting of scripts/optimize.py: the characters are chars=..."}
prepare_argv(("out", "chars", "data.source"), CONF, DatasetJobConfig, ELSEWHERE)
quiet_hydra()  # this job writes only into out: no Hydra run folder, no log file

import hydra
from hydra.utils import to_absolute_path
from omegaconf import DictConfig

from torchcalli.jobs import read_job, store_configs

store_configs()


@hydra.main(version_base="1.3", config_path="../conf", config_name="dataset")
@user_errors
def main(cfg: DictConfig) -> None:
    from torchcalli.data.build import build

    job = read_job("dataset", cfg)
    job.out = to_absolute_path(job.out)
    s = build(job)
    print(
        f"{job.out}: {s['ok']} characters optimised, {s['failed']} failed, in {s['shards']} "
        f"shards ({s['resumed']} already written) in {s['time_s']:.1f} s"
    )


if __name__ == "__main__":
    run_hydra(main)
