"""The main job behind ``scripts/optimize.py``: one character into a run directory."""

from __future__ import annotations

import copy
import json
import logging
import shutil
from pathlib import Path

import cv2
import numpy as np
from torch import Tensor

from torchcalli.config import AppConfig, to_app_config
from torchcalli.errors import Interrupted, TorchcalliError, first_line
from torchcalli.imaging import ink_to_gray, overlay  # re-exported: pipeline.ink_to_gray
from torchcalli.io import (
    atomic_write,
    atomic_write_text,
    check_complete,
    check_run_dir,
    mark_complete,
    mark_incomplete,
    start_run_dir,
)

__all__ = [
    "run",
    "load_run",
    "write_outputs",
    "write_metrics",
    "write_png",
    "ink_to_gray",
    "overlay",
    "summary_panel",
    "discard_run_dir",
]

log = logging.getLogger("torchcalli")


def write_png(path: Path, image: np.ndarray) -> None:
    """Write an (H, W) or (H, W, 3) uint8 image (BGR) atomically."""

    def _write(p: Path) -> None:
        if not cv2.imwrite(str(p), image):
            raise OSError(f"could not write {p}")

    atomic_write(path, _write)


def summary_panel(reference: Tensor, initial: Tensor, optimized: Tensor, size: int = 256):
    """Reference, initial, optimised and overlay side by side, (size, 4 size + 24, 3) uint8."""
    images = (reference, initial, optimized)
    gray = [cv2.cvtColor(ink_to_gray(x), cv2.COLOR_GRAY2BGR) for x in images]
    panels = [*gray, overlay(optimized, reference)]
    panels = [cv2.resize(p, (size, size), interpolation=cv2.INTER_AREA) for p in panels]
    gap = np.full((size, 8, 3), 255, dtype=np.uint8)
    return np.hstack([panels[0], gap, panels[1], gap, panels[2], gap, panels[3]])


def discard_run_dir(out_dir: Path) -> None:
    """Remove a run directory that holds nothing but Hydra's own files.

    Hydra creates the run directory (``.hydra/`` and the log) before the job
    starts; a job refused for bad input leaves no directory behind.
    """
    out_dir = Path(out_dir)
    cwd = Path.cwd().resolve()
    if not out_dir.is_dir() or out_dir.resolve() in (cwd, *cwd.parents):
        return
    if all(p.name == ".hydra" or p.suffix == ".log" for p in out_dir.iterdir()):
        shutil.rmtree(out_dir, ignore_errors=True)


def _moved_settings(cfg) -> None:
    """A saved config of an older version in today's keys: ``robot.motion.approach_speed_mm_s``
    is the descent's, the lift's and the dip's plunge speed; a schedule without
    ``write_acceleration_mm_s2`` wrote at a constant speed."""
    from omegaconf import OmegaConf

    motion = OmegaConf.select(cfg, "robot.motion")
    if motion is not None and "approach_speed_mm_s" in motion:
        speed = motion.pop("approach_speed_mm_s")
        for key in ("descent.speed_mm_s", "lift.speed_mm_s", "dip.plunge_speed_mm_s"):
            OmegaConf.update(cfg, f"robot.{key}", speed, force_add=True)
    schedule = OmegaConf.select(cfg, "schedule")
    if schedule is not None and "write_acceleration_mm_s2" not in schedule:
        schedule.write_acceleration_mm_s2 = None


def load_run(run_dir: str | Path):
    """The Result and the configuration of a run directory of ``scripts/optimize.py``.

    Args:
        run_dir: the folder holding ``result.pt`` (and Hydra's ``.hydra/config.yaml``).
    Returns:
        (Result, AppConfig): the configuration the run was made with; without
        ``.hydra/config.yaml``, the defaults with the result's brush config
        (:attr:`Result.brush`; of a result of an older version, its kind's defaults).
    """
    from omegaconf import OmegaConf

    from torchcalli.optimize import Result

    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise TorchcalliError(
            f"run_dir {run_dir} is not a folder: pass the run directory of scripts/optimize.py"
        )
    check_complete(run_dir)
    if not (run_dir / "result.pt").is_file():
        raise TorchcalliError(
            f"{run_dir} holds no result.pt: run python scripts/optimize.py first, or pass its "
            "output folder"
        )
    result = Result.load(run_dir / "result.pt")
    saved = run_dir / ".hydra" / "config.yaml"
    if saved.is_file():
        try:
            cfg = OmegaConf.load(saved)
        except Exception as exc:  # yaml's parser errors
            raise TorchcalliError(f"cannot read {saved}: {first_line(exc)}") from None
        _moved_settings(cfg)
        try:
            app = to_app_config(cfg)
        except TorchcalliError as exc:
            raise TorchcalliError(
                f"{saved}: {exc} (a run of another torchcalli version?)"
            ) from None
        try:
            app.check()  # checked as a new run's settings are: a bad one is the file's
        except TorchcalliError as exc:
            raise TorchcalliError(f"{saved}: {exc}") from None
    else:
        app = to_app_config(None)
        app.brush = copy.deepcopy(result.brush)  # as optimised with, calibrated or not
    return result, app


def _trajectory_json(result) -> str:
    """The optimised trajectory in plain JSON; ``scripts/simulate.py`` reads it back."""
    doc = {
        "char": result.char,
        "frame": "paper: origin top-left of the character box, x right, y down, z press depth",
        "units": {"strokes": "mm", "t_s": "s", "nodes_mm": "mm"},
        "strokes": result.trajectory.cpu().tolist(),  # (S, M, 3): x, y, z per sample
        "t_s": result.times.cpu().tolist(),  # (S, M)
        "schedule": result.schedule.to_dict(),  # dipped before each stroke, writing speed
        "orders": result.orders.cpu().tolist(),  # (S,) of each piece
        # per stroke: where its pieces meet, in normalised time ([0, 1]: one polynomial)
        "breaks": [list(b) for b in result.stroke_breaks()],
        "nodes_mm": [n.cpu().tolist() for n in result.node_list()],  # per stroke (3, P N + 1)
    }
    return json.dumps(doc, ensure_ascii=False)


def _summary_table(metrics: dict) -> str:
    lines = [f"{'stroke':>6} {'order':>5} {'IoU init':>8} {'IoU opt':>8} {'iters':>5}  stop"]
    for s, st in enumerate(metrics["strokes"]):
        lines.append(
            f"{s + 1:>6} {st['order']:>5} {st['iou_initial']:>8.3f} {st['iou']:>8.3f} "
            f"{st.get('iterations', 0):>5}  {st.get('stop', '-')}"
        )
    i, i5 = metrics["iou"], metrics["iou_512"]
    lines.append(
        f"{metrics['char']}: IoU {i['initial']:.3f} -> {i['optimized']:.3f} at 128 px, "
        f"{i5['initial']:.3f} -> {i5['optimized']:.3f} at 512 px, "
        f"{metrics['time_s']['total']:.1f} s"
    )
    return "\n".join(lines)


def run(cfg, out_dir: Path) -> dict:
    """Run the main job for ``cfg.char`` and write its outputs into ``out_dir``.

    The whole configuration is checked before any work (the character, the
    canvases and, with ``robot.enabled``, the robot program of the initial
    trajectory) and ``out_dir`` (new, Hydra's files only, or an earlier run, whose
    outputs are then removed). From then until every output is whole, ``out_dir`` holds an
    ``INCOMPLETE`` marker with the reason; a run that fails or is interrupted
    (:class:`~torchcalli.errors.Interrupted`) keeps it, and readers refuse it.

    Args:
        cfg: an :class:`AppConfig` or the Hydra config of the same shape.
        out_dir: the run directory.
    Returns:
        The metrics written to ``metrics.json``.
    """
    from torchcalli.chars import load_character
    from torchcalli.optimize import initial_result, render_result, setup

    out_dir = Path(out_dir)
    try:
        check_run_dir(out_dir)
        app: AppConfig = to_app_config(cfg)
        su = setup(app)
        character = load_character(app.char, source=app.data.source)
        initial = None
        if app.robot.enabled:  # the workcell reaches the character's box before the solve
            from torchcalli.robot import plan_character

            initial = initial_result(character, su)
            plan_character(list(initial.trajectory), app.robot, initial.schedule)
    except TorchcalliError:
        discard_run_dir(out_dir)
        raise
    from torch.utils.tensorboard import SummaryWriter

    from torchcalli.optimize import optimize_loaded

    phase = "the solve"
    start_run_dir(out_dir)  # an earlier run's outputs here (its twin/ scans) go
    mark_incomplete(out_dir, f"the run of {app.char} has not finished")
    try:
        writer = SummaryWriter(log_dir=str(out_dir / "tensorboard")) if app.tensorboard else None
        try:
            if app.optimize.enabled:
                result = optimize_loaded([character], su, writer)[0]
            else:
                result = initial if initial is not None else initial_result(character, su)
            phase = "writing the outputs"
            images = render_result(result, character, su)
            write_outputs(out_dir, result, images)
            if writer is not None:
                for name in ("reference", "initial", "optimized"):
                    writer.add_image(f"character/{name}", images[name][None], 0, dataformats="CHW")
        finally:
            if writer is not None:
                writer.close()
        metrics = result.metrics
        if app.robot.enabled:
            from torchcalli.robot import write_robot_outputs

            phase = "the robot program"
            try:
                metrics["robot"] = write_robot_outputs(
                    list(result.trajectory), app.robot, out_dir / "robot", result.schedule
                )
            except TorchcalliError as exc:  # the optimisation's outputs are whole: say so
                write_metrics(out_dir, {**metrics, "robot": {"error": str(exc)}})
                print(_summary_table(metrics), flush=True)
                raise
        phase = "writing the outputs"
        write_metrics(out_dir, metrics)
    except KeyboardInterrupt:
        mark_incomplete(out_dir, f"interrupted by Ctrl-C during {phase}")
        raise Interrupted(f"interrupted during {phase}: {out_dir} is marked INCOMPLETE") from None
    except BaseException as exc:
        mark_incomplete(out_dir, f"{phase} failed: {first_line(exc)}")
        raise
    mark_complete(out_dir)
    print(_summary_table(metrics), flush=True)
    print(f"outputs: {out_dir}", flush=True)
    return metrics


def write_outputs(out_dir: Path, result, images: dict[str, Tensor]) -> None:
    """Images at the evaluation resolution, per-stroke images, tensors and JSON."""
    ref, init, opt = images["reference"], images["initial"], images["optimized"]
    write_png(out_dir / "reference.png", ink_to_gray(ref))
    write_png(out_dir / "initial.png", ink_to_gray(init))
    write_png(out_dir / "optimized.png", ink_to_gray(opt))
    write_png(out_dir / "overlay_initial.png", overlay(init, ref))
    write_png(out_dir / "overlay.png", overlay(opt, ref))
    write_png(out_dir / "summary.png", summary_panel(ref, init, opt))
    for s in range(len(result.orders)):
        for name in ("reference", "initial", "optimized"):
            img = images[f"{name}_strokes"][s]
            write_png(out_dir / "strokes" / f"{s + 1:02d}_{name}.png", ink_to_gray(img))
    result.save(out_dir / "result.pt")
    atomic_write_text(out_dir / "trajectory.json", _trajectory_json(result))


def write_metrics(out_dir: Path, metrics: dict) -> None:
    """``metrics.json`` of a run."""
    atomic_write_text(out_dir / "metrics.json", json.dumps(metrics, ensure_ascii=False, indent=2))
