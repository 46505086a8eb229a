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

from torchcalli.cli import prepare_argv, run_hydra, user_errors

prepare_argv(keys=(), conf_dir=Path(__file__).resolve().parents[1] / "conf")  # brush=foo refused

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.utils import to_absolute_path
from omegaconf import DictConfig, OmegaConf

from torchcalli.config import CanvasConfig, register_configs, resolve_device
from torchcalli.errors import TorchcalliError
from torchcalli.imaging import composite, ink_to_gray
from torchcalli.io import atomic_write_bytes, load_trajectory
from torchcalli.render import as_splat_config
from torchcalli.schedule import Schedule, ScheduleConfig
from torchcalli.simulate import as_brush, simulate

register_configs()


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
    for key in ("trajectory", "out"):
        if OmegaConf.is_missing(cfg, key):
            raise TorchcalliError(
                f"give {key}=FILE (python scripts/simulate.py trajectory=X out=Y)"
            )
    source = Path(to_absolute_path(str(cfg.trajectory)))
    out = Path(to_absolute_path(str(cfg.out)))
    if out.suffix.lower() != ".png":
        raise TorchcalliError(f"out must be a .png file, got {out.name}")
    if out.is_dir():
        raise TorchcalliError(f"out is a directory: {out}")
    device = resolve_device(str(cfg.device))
    canvas_cfg = CanvasConfig(**OmegaConf.to_container(cfg.canvas, resolve=True))
    canvas_cfg.check()
    canvas = canvas_cfg.canvas()
    splat = as_splat_config(OmegaConf.to_container(cfg.splat, resolve=True))
    brush = as_brush(cfg.brush)
    schedule_cfg = ScheduleConfig(**OmegaConf.to_container(cfg.schedule, resolve=True))
    schedule_cfg.check()  # every setting before the trajectory is read
    traj, schedule = load_trajectory(source)
    traj = traj.to(device) if isinstance(traj, torch.Tensor) else [t.to(device) for t in traj]
    overridden = any(
        o.lstrip("+~").startswith("schedule") for o in HydraConfig.get().overrides.task
    )
    if schedule is None or overridden:
        schedule = Schedule.build(len(traj), schedule_cfg)
    schedule.check_strokes(len(traj))
    with torch.no_grad():
        ink = simulate(traj, brush, canvas, splat=splat, schedule=schedule)
        character = composite(ink)
    data = _png(character)
    try:
        atomic_write_bytes(out, data)
    except OSError as exc:
        raise TorchcalliError(f"cannot write {out}: {exc.strerror or exc}") from None
    print(f"wrote {out} ({len(ink)} strokes, {canvas.pixels} x {canvas.pixels} px)")


if __name__ == "__main__":
    run_hydra(main)
