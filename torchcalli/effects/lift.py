"""``lift``: the flick at a stroke's end is shorter than modelled.

A real brush leaves the paper before the planned lift is over (the hairs spring
back, the tip runs dry): the marks of the last ``shortfall_mm`` of the stroke's
path (xy arc length back from its last touching mark) paint nothing, fading out
over :data:`~torchcalli.effects.touch_down.KNEE_MM`.
"""

from __future__ import annotations

from dataclasses import replace

import torch

from torchcalli.effects import Effect, Param, Written, catalogued
from torchcalli.effects.touch_down import KNEE_MM, contact_arc, ramp


@catalogued
class Lift(Effect):
    name = "lift"
    stage = "footprint"
    doc = "no ink over the last mm of a stroke's path: the flick ends early"
    params = (Param("shortfall_mm", 0.0, 2.0, 0.0, 40.0, 10.0, "mm"),)

    def footprint(self, fp, points, theta, written: Written):
        _, left = contact_arc(points, fp.width)
        end = ramp((left - theta[:, :1]) / KNEE_MM + 1.0)  # 1 until shortfall_mm from the end
        touching = fp.width > 0
        return replace(fp, width=torch.where(touching, fp.width * end, fp.width))
