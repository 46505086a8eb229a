"""``height_offset``: the paper plane is not where the program believes it.

A sheet that lies higher (nearer the brush) by h is pressed h deeper along the
whole path; a tilt adds a press that grows across the box. Press depth sets the
width, drag and offset of every mark, and a sheet lower than believed lifts the
brush off early at a stroke's light ends.
"""

from __future__ import annotations

import torch

from torchcalli.sim2real.catalog import Effect, Param, Written, register


@register
class HeightOffset(Effect):
    name = "height_offset"
    stage = "points"
    doc = "paper plane offset (mm, + = nearer the brush) and tilt (mm per 100 mm along x, y)"
    params = (
        Param("height_mm", 0.0, 0.0, -5.0, 5.0, 1.0, "mm"),
        Param("tilt_x", 0.0, 0.0, -5.0, 5.0, 1.0, "mm/100 mm"),
        Param("tilt_y", 0.0, 0.0, -5.0, 5.0, 1.0, "mm/100 mm"),
    )

    def points(self, points, theta, written: Written):
        c = written.size_mm / 2.0
        x, y, z = points.unbind(-1)
        dz = theta[:, 0, None] + (theta[:, 1, None] * (x - c) + theta[:, 2, None] * (y - c)) / 100
        return torch.stack((x, y, z + dz), dim=-1)
