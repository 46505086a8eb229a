#!/usr/bin/env python
"""Draw a trajectory with a virtual brush: ``python scripts/simulate.py trajectory=FILE out=PNG``.

The trajectory is a JSON file ``{"strokes": [[[x, y, z], ...], ...]}`` in mm
(paper frame: x right, y down, z press depth), or a ``.pt`` file holding a
(S, M, 3) tensor, a list of (M_s, 3) tensors, or a dict with key ``trajectory``
holding either. All strokes are drawn (``brush=dynamic`` or ``brush=simple``),
composited as ink = 1 - prod(1 - ink_s) and written as a PNG with white paper
and dark ink. Bad input: one line on stderr, exit code 2, nothing written.
"""

from __future__ import annotations

from pathlib import Path

from torchcalli.cli import prepare_argv, quiet_hydra, run_hydra, user_errors

prepare_argv(keys=(), conf_dir=Path(__file__).resolve().parents[1] / "conf")  # brush=foo refused
quiet_hydra()  # this job writes only its PNG: no Hydra run folder, no log file

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.utils import to_absolute_path
from omegaconf import DictConfig

from torchcalli.config import resolve_device
from torchcalli.errors import TorchcalliError
from torchcalli.imaging import composite, ink_to_gray
from torchcalli.io import atomic_write_bytes, load_trajectory
from torchcalli.jobs import read_job, store_configs
from torchcalli.schedule import Schedule
from torchcalli.simulate import as_brush, simulate

store_configs()


def _png(ink: torch.Tensor) -> bytes:
    """(H, W) ink in [0, 1] -> PNG bytes, white paper and dark ink."""
    import cv2

    ok, buf = cv2.imencode(".png", ink_to_gray(ink))
    if not ok:
        raise TorchcalliError("could not encode the PNG image")
    return buf.tobytes()


@hydra.main(version_base="1.3", config_path="../conf", config_name="simulate")
@user_errors
def main(cfg: DictConfig) -> None:
    job = read_job("simulate", cfg)  # every setting before the trajectory is read
    source = Path(to_absolute_path(job.trajectory))
    out = Path(to_absolute_path(job.out))
    if out.suffix.lower() != ".png":
        raise TorchcalliError(f"out must be a .png file, got {out.name}")
    if out.is_dir():
        raise TorchcalliError(f"out is a directory: {out}")
    device = resolve_device(job.device)
    canvas = job.canvas.canvas()
    brush = as_brush(job.brush)
    traj, schedule = load_trajectory(source)
    traj = traj.to(device) if isinstance(traj, torch.Tensor) else [t.to(device) for t in traj]
    overridden = any(
        o.lstrip("+~").startswith("schedule") for o in HydraConfig.get().overrides.task
    )
    if schedule is None or overridden:
        schedule = Schedule.build(len(traj), job.schedule)
    schedule.check_strokes(len(traj))
    with torch.no_grad():
        ink = simulate(traj, brush, canvas, splat=job.splat, schedule=schedule)
        character = composite(ink)
    data = _png(character)
    try:
        atomic_write_bytes(out, data)
    except OSError as exc:
        raise TorchcalliError(f"cannot write {out}: {exc.strerror or exc}") from None
    print(f"wrote {out} ({len(ink)} strokes, {canvas.pixels} x {canvas.pixels} px)")


if __name__ == "__main__":
    run_hydra(main)
