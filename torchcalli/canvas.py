"""Geometry shared by every module: character box in mm, raster in pixels.

Paper frame (../DESIGN): origin at the character box's top-left corner, x to the
right, y down the page, z = press depth (z > 0 presses into the paper).
Pixel (u, v) = (x, y) / mm_per_px, so pixel column ``i`` covers
``[i, i + 1) * mm_per_px`` and its centre is ``(i + 0.5) * mm_per_px``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from torchcalli.errors import TorchcalliError

#: Make Me a Hanzi glyph units: a 1024 box with y up and the top edge at y = 900.
GLYPH_UNITS = 1024.0
GLYPH_TOP = 900.0
MAX_PIXELS = 8192


@dataclass(frozen=True)
class Canvas:
    """A square character box of ``size_mm`` drawn on ``pixels`` x ``pixels``.

    Attributes:
        size_mm: side of the character box in mm (the paper's code: 120 mm).
        pixels: raster side in pixels (128 to optimise, 512 to evaluate).
    """

    size_mm: float = 120.0
    pixels: int = 128

    def __post_init__(self) -> None:
        if not isinstance(self.size_mm, (int, float)) or not math.isfinite(self.size_mm):
            raise TorchcalliError(f"canvas size_mm must be a finite number, got {self.size_mm!r}")
        if self.size_mm <= 0:
            raise TorchcalliError(f"canvas size_mm must be > 0 mm, got {self.size_mm}")
        if isinstance(self.pixels, bool) or not isinstance(self.pixels, int):
            raise TorchcalliError(f"canvas pixels must be a whole number, got {self.pixels!r}")
        if not 1 <= self.pixels <= MAX_PIXELS:
            raise TorchcalliError(
                f"canvas pixels must be between 1 and {MAX_PIXELS}, got {self.pixels}"
            )

    @property
    def mm_per_px(self) -> float:
        """Millimetres per pixel."""
        return self.size_mm / self.pixels

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) of the raster."""
        return (self.pixels, self.pixels)

    def with_pixels(self, pixels: int) -> Canvas:
        """The same character box at another resolution."""
        return Canvas(size_mm=self.size_mm, pixels=pixels)

    def glyph_to_mm(self, xy: Tensor) -> Tensor:
        """Glyph units to paper-frame mm: x = X S/1024, y = (900 - Y) S/1024.

        Args:
            xy: (..., 2) Make Me a Hanzi glyph units (y up).
        Returns:
            (..., 2) mm in the paper frame (y down).
        """
        s = self.size_mm / GLYPH_UNITS
        return torch.stack((xy[..., 0] * s, (GLYPH_TOP - xy[..., 1]) * s), dim=-1)

    def mm_to_px(self, xy_mm: Tensor) -> Tensor:
        """Paper-frame mm to continuous pixel coordinates (u, v), (..., 2)."""
        return xy_mm / self.mm_per_px

    def pixel_centers(
        self, device: torch.device | str | None = None, dtype: torch.dtype = torch.float32
    ) -> Tensor:
        """Centres of all pixels in mm.

        Returns:
            (H, W, 2) mm, ``[..., 0]`` = x (column), ``[..., 1]`` = y (row).
        """
        c = (torch.arange(self.pixels, device=device, dtype=dtype) + 0.5) * self.mm_per_px
        yy, xx = torch.meshgrid(c, c, indexing="ij")
        return torch.stack((xx, yy), dim=-1)
