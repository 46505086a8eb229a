#!/usr/bin/env python
"""Diagnose the sim-to-real gap of a written character.

    python scripts/diagnose.py run_dir=DIR observed=SCAN [out_dir=...]
    python scripts/diagnose.py char=思 simulated=SIM observed=SCAN [out_dir=...]

SCAN is a PNG or JPEG of the written character (white paper, dark ink, the
character box's framing; a small misalignment and another resolution are
allowed). The first form diagnoses against the simulation of the run in DIR
(``scripts/optimize.py``'s run directory) and writes ``DIR/diagnosis/``. The
second recovers a trajectory that paints SIM (another simulation of the same
writing, e.g. the paper authors') under this project's model, then diagnoses
against it, writing into ``out_dir`` (default ``outputs/diagnose/<char>-<scan>``)
the recovered run and its ``diagnosis/``. The diagnosis folder holds
``diagnosis.json``, ``report.md`` with its maps, ``effects.yaml`` (for
``optimize.py sim2real.effects=...``) and TensorBoard events. A user error
prints one line and exits 2, with nothing written.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from torchcalli.cli import prepare_argv, quiet_hydra, run_hydra, user_errors
from torchcalli.sim2real.diagnose import DiagnoseConfig


@dataclass
class DiagnoseJobConfig:
    """``scripts/diagnose.py``: what to diagnose and how (``diagnose:``)."""

    defaults: list[Any] = field(default_factory=lambda: ["_self_"])
    run_dir: str | None = None
    observed: str | None = None
    out_dir: str | None = None
    char: str | None = None
    simulated: str | None = None
    tensorboard: bool = True
    diagnose: DiagnoseConfig = field(default_factory=DiagnoseConfig)


KEYS = ("char", "run_dir", "observed", "out_dir", "simulated")
prepare_argv(KEYS, schema=DiagnoseJobConfig)  # char=思 and paths as typed
quiet_hydra()  # this job writes only its own outputs: no Hydra run folder, no log file

import hydra
from hydra.core.config_store import ConfigStore
from hydra.utils import to_absolute_path
from omegaconf import DictConfig, OmegaConf

from torchcalli.errors import TorchcalliError
from torchcalli.io import check_output_dir
from torchcalli.sim2real.report import DIAGNOSIS

#: The output kind of the second form's folder: a recovered run and its diagnosis.
RECOVERED = "diagnose"

ConfigStore.instance().store(name="diagnose_job", node=DiagnoseJobConfig)


def _path(value: str | None, key: str) -> Path:
    if not value:
        raise TorchcalliError(f"{key}=... is missing: {__doc__.splitlines()[2].strip()}")
    return Path(to_absolute_path(str(value)))


@hydra.main(version_base="1.3", config_path=None, config_name="diagnose_job")
@user_errors
def main(cfg: DictConfig) -> None:
    from torchcalli.sim2real.report import write_diagnosis
    from torchcalli.sim2real.run import diagnose
    from torchcalli.sim2real.where import load_scan

    settings = DiagnoseConfig(**OmegaConf.to_container(cfg.diagnose, resolve=True))
    settings.check()
    if cfg.run_dir and (cfg.char or cfg.simulated):
        raise TorchcalliError("give either run_dir=DIR or char=... simulated=SIM, not both")
    if not cfg.run_dir and not cfg.char:
        raise TorchcalliError("give run_dir=DIR, or char=... simulated=SIM for a real scan")
    scan = _path(cfg.observed, "observed")
    key = "out_dir" if cfg.out_dir else "the default out_dir"
    if cfg.run_dir:  # DIR/diagnosis, or out_dir: a diagnosis folder
        run_dir = _path(cfg.run_dir, "run_dir")
        out = Path(to_absolute_path(cfg.out_dir)) if cfg.out_dir else run_dir / "diagnosis"
        check_output_dir(out, DIAGNOSIS, key)
    else:  # out_dir: the recovered run with its diagnosis
        from torchcalli.chars import load_character

        character = load_character(str(cfg.char))
        default = Path("outputs") / "diagnose" / f"{character.char}-{scan.stem}"
        out = Path(to_absolute_path(cfg.out_dir or str(default)))
        check_output_dir(out, RECOVERED, key)
    observed = load_scan(scan)
    if cfg.run_dir:
        from torchcalli.pipeline import load_run

        result, app = load_run(run_dir)
        recovered = None
    else:
        from torchcalli.config import AppConfig
        from torchcalli.sim2real.run import recover_trajectory

        simulated = load_scan(_path(cfg.simulated, "simulated"))
        app = AppConfig(char=character.char, tensorboard=False)
        result, reg = recover_trajectory(character, simulated, app)
        recovered = (character, reg)
    diagnosis = diagnose(result, app, observed, settings)
    if recovered is None:
        write_diagnosis(out, diagnosis, tensorboard=bool(cfg.tensorboard), key=key)
        where = out
    else:
        from torchcalli.io import atomic_dir
        from torchcalli.optimize import render_result, setup
        from torchcalli.pipeline import write_metrics, write_outputs

        character, reg = recovered
        su = setup(app)
        images = render_result(result, character, su)

        def fill(tmp: Path) -> None:
            write_outputs(tmp, result, images)
            write_metrics(tmp, result.metrics)
            write_diagnosis(tmp / "diagnosis", diagnosis, tensorboard=bool(cfg.tensorboard))

        atomic_dir(out, fill, RECOVERED, key)
        where = out / "diagnosis"
    v = diagnosis.report["verdict"]
    g = diagnosis.report["gap"]
    effects = f" ({', '.join(v['effects'])})" if v["effects"] else ""
    print(
        f"{result.char}: {v['primary']}{effects}; IoU {g['iou']:.3f}, contour "
        f"{g['contour_mm']['mean']:.2f} mm, {diagnosis.report['time_s']['total']:.1f} s"
    )
    print(f"outputs: {where}")


if __name__ == "__main__":
    run_hydra(main)
