"""The main job behind ``scripts/optimize.py``: one character into a run directory."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from torchcalli.chars import load_character
from torchcalli.config import AppConfig, resolve_device
from torchcalli.errors import TorchcalliError
from torchcalli.io import atomic_write, atomic_write_text

__all__ = ["run", "write_png"]


def write_png(path: Path, image: np.ndarray) -> None:
    """Write an (H, W) or (H, W, 3) uint8 image atomically."""

    def _write(p: Path) -> None:
        if not cv2.imwrite(str(p), image):
            raise OSError(f"could not write {p}")

    atomic_write(path, _write)


def ink_to_gray(ink: torch.Tensor) -> np.ndarray:
    """(H, W) ink in [0, 1] -> uint8 white paper, dark ink."""
    return np.round((1.0 - ink.detach().clamp(0, 1).cpu().numpy()) * 255).astype(np.uint8)


def discard_run_dir(out_dir: Path) -> None:
    """Remove a run directory that holds nothing but Hydra's own files.

    Hydra creates the run directory (``.hydra/`` and the log) before the job
    starts; a job refused for bad input leaves no directory behind.
    """
    out_dir = Path(out_dir)
    if not out_dir.is_dir():
        return
    if all(p.name == ".hydra" or p.suffix == ".log" for p in out_dir.iterdir()):
        shutil.rmtree(out_dir, ignore_errors=True)


def run(cfg: DictConfig | AppConfig, out_dir: Path) -> dict:
    """Run the main job for ``cfg.char`` and write its outputs into ``out_dir``."""
    app = OmegaConf.to_object(cfg) if isinstance(cfg, DictConfig) else cfg
    try:
        resolve_device(app.device)
        app.canvas.canvas()
        canvas = app.canvas.eval_canvas()
        character = load_character(app.char, source=app.data.source)
    except TorchcalliError:
        discard_run_dir(out_dir)
        raise
    masks = character.stroke_masks(canvas)
    write_png(out_dir / "reference.png", ink_to_gray(character.mask(canvas)))
    for s in range(len(character)):
        write_png(out_dir / "strokes" / f"reference_{s + 1:02d}.png", ink_to_gray(masks[s]))
    summary = {"char": character.char, "codepoint": character.codepoint, "strokes": len(character)}
    atomic_write_text(out_dir / "metrics.json", json.dumps(summary, ensure_ascii=False, indent=2))
    print(f"{character.char} ({character.codepoint}): {len(character)} strokes -> {out_dir}")
    return summary
