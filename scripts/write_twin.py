#!/usr/bin/env python
"""Write a run's character in the twin world: ``scripts/write_twin.py run_dir=DIR twin=PRESET``.

Reads ``DIR/result.pt`` and the run's configuration (``DIR/.hydra``), executes its
robot program (``DIR/robot/program.npz``, planned here when absent) in the world
of the preset (``conf/twin/<preset>.yaml``: ideal, arm, placement, bristles,
ink, paper, scan, contact, realistic, wang2020; override any effect parameter, e.g.
``twin.placement.height_mm=-1``) and writes ``DIR/twin/<preset>/``:
``observed.png`` (the scan: white paper, dark ink, the character box at
``canvas.eval_pixels``), ``captures/NN.png`` (the page after each stroke) and
``truth.json`` (the effects, their parameters, the seed). Same seed, same scan.
A user error prints one line and exits 2, with nothing written.
"""

from __future__ import annotations

import json
from pathlib import Path

from torchcalli.cli import prepare_argv, quiet_hydra, run_hydra, user_errors
from torchcalli.jobs import TwinJobConfig

CONF = Path(__file__).resolve().parents[1] / "conf"
prepare_argv(("run_dir",), conf_dir=CONF, schema=TwinJobConfig)
quiet_hydra()  # this job writes only its own outputs: no Hydra run folder, no log file

import hydra
from hydra.utils import to_absolute_path
from omegaconf import DictConfig

from torchcalli.errors import TorchcalliError
from torchcalli.jobs import read_job, store_configs

store_configs()

#: The output kind of ``DIR/twin/<preset>/`` (its marker).
TWIN = "twin"


def write_outputs(out: Path, scan) -> None:
    """observed.png, captures/NN.png and truth.json into the folder ``out``."""
    import cv2

    def png(path: Path, image) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        if not cv2.imwrite(str(path), image.numpy()):
            raise OSError(f"could not write {path}")

    png(out / "observed.png", scan.observed)
    for s, capture in enumerate(scan.captures):
        png(out / "captures" / f"{s + 1:02d}.png", capture)
    truth = dict(scan.truth, timings_s=scan.timings)
    (out / "truth.json").write_text(json.dumps(truth, indent=1, ensure_ascii=False), "utf-8")


@hydra.main(version_base="1.3", config_path="../conf", config_name="write_twin")
@user_errors
def main(cfg: DictConfig) -> None:
    from torchcalli.io import atomic_dir, check_name, check_output_dir
    from torchcalli.pipeline import load_run
    from torchcalli.robot.export import load_joint_trajectory
    from torchcalli.robot.urdf import load_robot
    from torchcalli.twin import write_twin

    job = read_job("write_twin", cfg)  # before the run is read; the scan's shift again later
    run_dir = Path(to_absolute_path(job.run_dir))
    twin = job.twin
    out = run_dir / "twin" / check_name(twin.name, "twin.name")
    check_output_dir(out, TWIN, "the twin's output folder")
    result, app = load_run(run_dir)
    plan = None
    program = run_dir / "robot" / "program.npz"
    if program.is_file():  # the run's own robot program
        model = load_robot(app.robot)
        plan = (model, load_joint_trajectory(program, model.joint_names))
    scan = write_twin(result, twin, app, plan, seed=job.seed)
    try:
        atomic_dir(out, lambda tmp: write_outputs(tmp, scan), TWIN)
    except OSError as exc:
        raise TorchcalliError(f"cannot write {out}: {exc.strerror or exc}") from None
    on = ", ".join(twin.enabled) or "none"
    times = ", ".join(f"{k} {v:.1f} s" for k, v in scan.timings.items())
    print(f"{result.char}: twin '{twin.name}' (effects: {on}), seed {job.seed}: {times}")
    print(f"outputs: {out}")


if __name__ == "__main__":
    run_hydra(main)
