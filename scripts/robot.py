#!/usr/bin/env python
"""Write an optimised character with the Franka Panda: ``python scripts/robot.py run_dir=DIR``.

Reads ``DIR/result.pt`` (written by ``scripts/optimize.py``: its ``trajectory`` is
the dense paper-frame path of every stroke in mm, an (S, M, 3) tensor or a list of
(M_s, 3) tensors) and writes ``DIR/robot/``:
``joint_trajectory.csv`` (``t,q1,...,q7``, s and rad), ``joint_trajectory.json``,
``program.npz``, ``scene.glb`` and the 1 kHz stream a Panda plays: ``stream.csv``
(``t,q1..q7,dq1..dq7``), ``stream.npz`` and ``joint_trajectory_ros.yaml``. The
workcell is the ``robot`` config group (``conf/robot/panda.yaml``): override any key,
e.g. ``robot.paper.xyz_mm=[500,50,0]`` or ``robot.urdf=/path/to/panda.urdf``. A user
error prints one line and exits 2.
"""

from __future__ import annotations

from pathlib import Path

from torchcalli.cli import prepare_argv, quiet_hydra, run_hydra, user_errors

prepare_argv(("run_dir",), conf_dir=Path(__file__).resolve().parents[1] / "conf")  # quote the path
quiet_hydra()  # this job writes only into DIR/robot: no Hydra run folder, no log file

import hydra
import torch
from hydra.utils import to_absolute_path
from omegaconf import DictConfig

from torchcalli.config import register_configs
from torchcalli.errors import TorchcalliError
from torchcalli.io import check_complete, load_torch
from torchcalli.robot.config import as_robot_config
from torchcalli.robot.export import format_summary, write_robot_outputs
from torchcalli.schedule import Schedule

register_configs()


def load_result(run_dir: Path) -> dict:
    """``run_dir/result.pt`` as a dict whose ``trajectory`` is a list of (M_s, 3) mm tensors."""
    if not run_dir.is_dir():
        raise TorchcalliError(
            f"run_dir {run_dir} is not a folder; pass the run directory of scripts/optimize.py"
        )
    check_complete(run_dir)
    path = run_dir / "result.pt"
    if not path.is_file():
        raise TorchcalliError(f"{path} not found; run scripts/optimize.py first")
    result = load_torch(path)
    trajectory = result.get("trajectory") if isinstance(result, dict) else None
    if isinstance(trajectory, torch.Tensor) and trajectory.ndim == 3:
        result["trajectory"] = list(trajectory.unbind(0))  # (S, M, 3) -> S strokes
    elif not isinstance(trajectory, (list, tuple)):
        raise TorchcalliError(
            f"{path} holds no 'trajectory': an (S, M, 3) tensor or a list of (M_s, 3) tensors"
        )
    return result


@hydra.main(version_base="1.3", config_path="../conf", config_name="robot_job")
@user_errors
def main(cfg: DictConfig) -> None:
    if not cfg.run_dir:
        raise TorchcalliError("run_dir is missing: python scripts/robot.py run_dir=DIR")
    as_robot_config(cfg.robot).check()  # every setting before the run is read
    run_dir = Path(to_absolute_path(str(cfg.run_dir)))
    result = load_result(run_dir)
    metrics = result.get("metrics") if isinstance(result.get("metrics"), dict) else {}
    # the schedule the strokes were optimised for: dips and writing speed
    schedule = Schedule.from_dict(metrics["schedule"]) if "schedule" in metrics else None
    summary = write_robot_outputs(
        list(result["trajectory"]), cfg.robot, run_dir / "robot", schedule
    )
    print(format_summary(summary, title=str(result.get("char", run_dir.name))))


if __name__ == "__main__":
    run_hydra(main)
