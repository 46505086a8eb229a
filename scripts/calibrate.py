#!/usr/bin/env python
"""Fit the dynamic brush to measured marks: ``python scripts/calibrate.py measurements=FILE``.

Reads a table of z (m), width, drag, offset (mm), fits Width, Drag (lines) and
Offset (parabola) by least squares (paper section IV-B, System Identification),
prints the coefficients and residuals and writes a brush config (``out``, default
``conf/brush/calibrated.yaml``) with every key of the dynamic brush's schema, so
that ``brush=calibrated`` selects it. Bad input: one line on stderr, exit code 2.
"""

from __future__ import annotations

from dataclasses import asdict

from torchcalli.cli import prepare_argv, quiet_hydra, run_hydra, user_errors

prepare_argv(("measurements", "out"))  # paths as typed
quiet_hydra()  # this job writes only its brush config: no Hydra run folder, no log file

import hydra
from hydra.utils import to_absolute_path
from omegaconf import DictConfig, OmegaConf

from torchcalli.brush.calibration import fit_brush, load_measurements
from torchcalli.errors import TorchcalliError
from torchcalli.io import atomic_write_text
from torchcalli.jobs import read_job, store_configs

store_configs()


@hydra.main(version_base="1.3", config_path="../conf", config_name="calibrate")
@user_errors
def main(cfg: DictConfig) -> None:
    job = read_job("calibrate", cfg)
    source = to_absolute_path(job.measurements)
    out = to_absolute_path(job.out)
    calibration = fit_brush(load_measurements(source))
    # the same defaults list as conf/brush/dynamic.yaml: validated by the schema
    brush = "defaults:\n  - dynamic_schema\n\n" + OmegaConf.to_yaml(
        OmegaConf.create(asdict(calibration.to_config()))
    )
    header = f"# Dynamic brush calibrated by scripts/calibrate.py from {source}\n" + "".join(
        f"# {line}\n" for line in calibration.summary().splitlines()
    )
    try:
        atomic_write_text(out, header + brush)
    except OSError as exc:
        raise TorchcalliError(f"cannot write the brush config {out}: {exc.strerror}") from None
    print(calibration.summary())
    print(f"wrote {out}")


if __name__ == "__main__":
    run_hydra(main)
