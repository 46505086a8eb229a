"""``height_offset``: the paper plane is not where the program believes it.

A sheet that lies higher (nearer the brush) by h is pressed h deeper along the
whole path; a tilt adds a press that grows across the box, a bow (the sheet
curved, along x or y) one that grows with the square of the distance from the
box's centre line, reaching ``bow_x_mm`` at the box's edges. Press depth sets the
width, drag and offset of every mark, and a sheet lower than believed lifts the
brush off early at a stroke's light ends.
"""

from __future__ import annotations

import torch

from torchcalli.effects import Effect, Param, Written, catalogued


@catalogued
class HeightOffset(Effect):
    name = "height_offset"
    stage = "points"
    doc = "paper offset (mm, + = nearer the brush), tilt (mm/100 mm) and bow (mm at the edges)"
    params = (
        Param("height_mm", 0.0, 0.0, -5.0, 5.0, 1.0, "mm"),
        Param("tilt_x", 0.0, 0.0, -5.0, 5.0, 1.0, "mm/100 mm"),
        Param("tilt_y", 0.0, 0.0, -5.0, 5.0, 1.0, "mm/100 mm"),
        Param("bow_x_mm", 0.0, 0.0, -5.0, 5.0, 1.0, "mm"),
        Param("bow_y_mm", 0.0, 0.0, -5.0, 5.0, 1.0, "mm"),
    )

    def points(self, points, theta, written: Written):
        c = written.size_mm / 2.0
        x, y, z = points.unbind(-1)
        dz = theta[:, 0, None] + (theta[:, 1, None] * (x - c) + theta[:, 2, None] * (y - c)) / 100
        dz = dz + theta[:, 3, None] * ((x - c) / c) ** 2 + theta[:, 4, None] * ((y - c) / c) ** 2
        return torch.stack((x, y, z + dz), dim=-1)
