"""``registration``: the scan is shifted, rotated and scaled against the canvas.

The sheet was placed, or the scan cropped, off by a small similarity transform:
the page appears at q = c + s R (p - c) + t (c the box centre, rotation
counter-clockwise as seen on the image), the convention of the twin's scanner
and of :func:`torchcalli.sim2real.registration.register`. The writing is unaffected, so
the optimiser has nothing to compensate.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from torchcalli.effects import Effect, Param, catalogued


@catalogued
class Registration(Effect):
    name = "registration"
    stage = "image"
    doc = "the scan shifted (mm), rotated (deg, counter-clockwise) and scaled"
    params = (
        Param("shift_x_mm", 0.0, 0.0, -10.0, 10.0, 1.0, "mm"),
        Param("shift_y_mm", 0.0, 0.0, -10.0, 10.0, 1.0, "mm"),
        Param("rotation_deg", 0.0, 0.0, -10.0, 10.0, 1.0, "deg"),
        Param("scale", 1.0, 1.0, 0.8, 1.25, 0.02, ""),
    )

    def image(self, ink, theta, mm_per_px):
        b, h, w = ink.shape
        size_mm = w * mm_per_px
        a = theta[:, 2] * (math.pi / 180.0)
        s = theta[:, 3]
        cos, sin = torch.cos(a), torch.sin(a)
        # the scan at q samples the page at p = c + R^-1 (q - c - t) / s, in normalised
        # coordinates u = 2 x / size - 1 (x right, y down); R = [[cos, sin], [-sin, cos]]
        tx, ty = 2 * theta[:, 0] / size_mm, 2 * theta[:, 1] / size_mm
        r00, r01, r10, r11 = cos / s, -sin / s, sin / s, cos / s
        off_x = -(r00 * tx + r01 * ty)
        off_y = -(r10 * tx + r11 * ty)
        mat = torch.stack(
            (torch.stack((r00, r01, off_x), -1), torch.stack((r10, r11, off_y), -1)), dim=1
        )
        grid = F.affine_grid(mat, (b, 1, h, w), align_corners=False)
        return bilinear(ink, grid)


def bilinear(image, grid):
    """``grid_sample`` (bilinear, zeros outside, align_corners=False) in plain torch ops,
    which forward-mode autograd supports: (B, H, W) sampled at grid (B, H, W, 2)."""
    b, h, w = image.shape
    u = (grid[..., 0] + 1.0) * (w / 2.0) - 0.5  # pixel coordinates
    v = (grid[..., 1] + 1.0) * (h / 2.0) - 0.5
    u0, v0 = torch.floor(u), torch.floor(v)
    fu, fv = u - u0, v - v0
    flat = image.reshape(b, -1)
    out = torch.zeros_like(u)
    for du, dv, weight in (
        (0, 0, (1 - fu) * (1 - fv)),
        (1, 0, fu * (1 - fv)),
        (0, 1, (1 - fu) * fv),
        (1, 1, fu * fv),
    ):
        x, y = u0.long() + du, v0.long() + dv
        inside = (x >= 0) & (x < w) & (y >= 0) & (y < h)
        index = (y.clamp(0, h - 1) * w + x.clamp(0, w - 1)).reshape(b, -1)
        value = torch.gather(flat, 1, index).reshape(b, h, w)
        out = out + torch.where(inside, weight * value, torch.zeros_like(value))
    return out
