"""Ink images: strokes composited into the character, ink to gray and back, the overlay.

One rule each, for the optimiser, a run's images, the twin's scanner and the
diagnosis; below every other module (torch and numpy only). Ink is in [0, 1],
1 full ink; gray is uint8, white paper (255) and dark ink (0).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

__all__ = ["composite", "gray_to_ink", "ink_to_gray", "overlay"]


def _numpy(x: Tensor | np.ndarray) -> np.ndarray:
    return x.detach().cpu().numpy() if isinstance(x, Tensor) else np.asarray(x)


def composite(strokes: Tensor | np.ndarray, dim: int = 0) -> Tensor | np.ndarray:
    """Stack stroke images into the character: ink = 1 - prod(1 - ink_s), each clamped.

    Args:
        strokes: (S, H, W) ink of each stroke (the strokes along ``dim``), a tensor or
            an array.
        dim: the strokes' dimension.
    Returns:
        (H, W) ink, of the type of ``strokes``.
    """
    if isinstance(strokes, Tensor):
        return 1.0 - torch.prod(1.0 - strokes.clamp(0, 1), dim=dim)
    return 1.0 - np.prod(1.0 - np.clip(strokes, 0.0, 1.0), axis=dim)


def ink_to_gray(ink: Tensor | np.ndarray) -> np.ndarray:
    """(H, W) ink (clamped to [0, 1]) -> (H, W) uint8 gray, ``round((1 - ink) * 255)``."""
    return np.round((1.0 - np.clip(_numpy(ink), 0, 1)) * 255).astype(np.uint8)


def gray_to_ink(gray: Tensor | np.ndarray) -> np.ndarray:
    """(H, W) uint8 gray (white paper, dark ink) -> (H, W) float64 ink in [0, 1]."""
    return 1.0 - _numpy(gray).astype(np.float64) / 255.0


def overlay(ink: Tensor | np.ndarray, reference: Tensor | np.ndarray) -> np.ndarray:
    """The paper's difference picture (Fig. 5, 7), (H, W, 3) uint8 BGR.

    Black where both have ink, green where ``ink`` has ink the reference lacks, red
    where it lacks ink the reference has (thresholds at 0.5).
    """
    a = _numpy(ink) > 0.5
    b = _numpy(reference) > 0.5
    out = np.full(a.shape + (3,), 255, dtype=np.uint8)
    out[a & b] = (0, 0, 0)
    out[a & ~b] = (0, 170, 0)
    out[~a & b] = (0, 0, 220)
    return out
