#!/usr/bin/env python
"""Optimise a character's brush trajectories: ``python scripts/optimize.py char=思``.

Writes into the Hydra run directory (``outputs/<date>/<time>/``): reference,
initial and optimised images, overlays, ``result.pt``, ``trajectory.json``,
``metrics.json`` and TensorBoard events. ``-m char=思,我,空`` runs several.
"""

from __future__ import annotations

from pathlib import Path

from torchcalli.cli import prepare_argv, run_hydra, user_errors
from torchcalli.config import AppConfig

CONF = Path(__file__).resolve().parents[1] / "conf"
# before Hydra parses: char=思 -> char='思'; brush=foo and unknown keys (+foo=1) refused
prepare_argv(conf_dir=CONF, schema=AppConfig)


def _check_given_run_dir() -> None:
    """``hydra.run.dir=DIR`` checked before Hydra writes its files into DIR."""
    import sys

    from torchcalli.errors import TorchcalliError
    from torchcalli.io import check_run_dir

    for arg in sys.argv[1:]:
        key, _, value = arg.lstrip("+").partition("=")
        if key == "hydra.run.dir" and value and "${" not in value:
            try:
                check_run_dir(value.strip("'\""))
            except TorchcalliError as exc:
                print(f"error: {exc}", file=sys.stderr)
                sys.exit(2)


_check_given_run_dir()

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from torchcalli.jobs import store_configs

store_configs()


@hydra.main(version_base="1.3", config_path="../conf", config_name="config")
@user_errors
def main(cfg: DictConfig) -> None:
    from torchcalli.pipeline import run

    run(cfg, Path(HydraConfig.get().runtime.output_dir))


if __name__ == "__main__":
    run_hydra(main)
