#!/usr/bin/env python
"""Write an optimised character with the Franka Panda: ``python scripts/robot.py run_dir=DIR``.

Reads the run in ``DIR`` (:func:`torchcalli.pipeline.load_run`: ``result.pt`` of
``scripts/optimize.py``, whose ``trajectory`` is the dense paper-frame path of every
stroke in mm, and its writing schedule) and writes ``DIR/robot/``:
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
from hydra.utils import to_absolute_path
from omegaconf import DictConfig

from torchcalli.jobs import read_job, store_configs
from torchcalli.pipeline import load_run
from torchcalli.robot.export import format_summary, write_robot_outputs

store_configs()


@hydra.main(version_base="1.3", config_path="../conf", config_name="robot_job")
@user_errors
def main(cfg: DictConfig) -> None:
    job = read_job("robot", cfg)  # every setting before the run is read
    run_dir = Path(to_absolute_path(job.run_dir))
    result, _ = load_run(run_dir)
    # the schedule the strokes were optimised for: dips and writing speed
    summary = write_robot_outputs(
        list(result.trajectory), job.robot, run_dir / "robot", result.schedule
    )
    print(format_summary(summary, title=result.char))


if __name__ == "__main__":
    run_hydra(main)
