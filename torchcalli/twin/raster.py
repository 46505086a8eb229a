"""The twin's paper raster: a character box sampled finer than the scan, and stroke paths.

The twin works in numpy (it is a stand-in for the world, not a model to
differentiate): images are float64 (H, W) arrays on a raster of
``pixels * supersample`` per side, brought to the scan's ``pixels`` by area
averaging at the end. Pixel (u, v) = (x, y) / mm_per_px as in
:class:`torchcalli.canvas.Canvas`; pixel i covers [i, i + 1) mm_per_px.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

__all__ = ["Raster", "StrokePath"]


@dataclass(frozen=True)
class Raster:
    """The character box of ``size_mm`` on ``pixels * supersample`` pixels a side.

    Attributes:
        size_mm: side of the character box, mm.
        pixels: side of the scan the twin returns (``canvas.eval_pixels``).
        supersample: the twin paints on a raster this many times finer.
    """

    size_mm: float = 120.0
    pixels: int = 512
    supersample: int = 2

    @property
    def side(self) -> int:
        """Pixels a side of the fine raster."""
        return int(self.pixels * self.supersample)

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) of the fine raster."""
        return (self.side, self.side)

    @property
    def mm_per_px(self) -> float:
        """mm per pixel of the fine raster."""
        return self.size_mm / self.side

    def zeros(self) -> np.ndarray:
        """An empty (H, W) float64 image of the fine raster."""
        return np.zeros(self.shape, dtype=np.float64)

    def to_px(self, xy_mm: np.ndarray) -> np.ndarray:
        """(..., 2) mm -> continuous pixel coordinates of the fine raster."""
        return np.asarray(xy_mm, dtype=np.float64) / self.mm_per_px

    def downsample(self, image: np.ndarray) -> np.ndarray:
        """(side, side) fine image -> (pixels, pixels) by area averaging."""
        if self.supersample == 1:
            return image
        return cv2.resize(image, (self.pixels, self.pixels), interpolation=cv2.INTER_AREA)


@dataclass(frozen=True)
class StrokePath:
    """What the brush tip does during one stroke, in the frame of the paper it touches.

    Attributes:
        stroke: the stroke's index in writing order.
        t: (K,) s, non-decreasing.
        points: (K, 3) mm: x, y on the paper, z press depth into it (z <= 0: in the air).
            The descent, the writing and the lift of the stroke.
        dipped: the brush was dipped in ink before this stroke.
    """

    stroke: int
    t: np.ndarray
    points: np.ndarray
    dipped: bool
