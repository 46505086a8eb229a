"""``mark_shift``: the marks land further along the motion than modelled.

The contact patch of a real brush sits ahead of (or behind) where the model
puts it: the hairs bend less under drag, or the tip leads the handle. Every
mark moves ``along_mm`` along the local direction of the handle's motion in the
paper plane, so a stroke's start goes missing and its end overshoots (or the
reverse), whatever its direction on the page; where the handle stands still
the mark stays.
"""

from __future__ import annotations

from dataclasses import replace

import torch

from torchcalli.effects import Effect, Param, Written, catalogued

#: A step this long in the paper plane counts as motion, mm (shorter ones fade the shift).
MOVING_MM = 0.05


def motion_direction(points: torch.Tensor) -> torch.Tensor:
    """(N, M, 3) mm path -> (N, M, 2) the unit xy direction of motion (central
    differences), shrinking to 0 where the path stands still."""
    xy = points[..., :2]
    step = torch.cat(
        (xy[:, 1:2] - xy[:, :1], (xy[:, 2:] - xy[:, :-2]) / 2, xy[:, -1:] - xy[:, -2:-1]), 1
    )
    length = step.norm(dim=-1, keepdim=True)
    return step / (length + MOVING_MM)


@catalogued
class MarkShift(Effect):
    name = "mark_shift"
    stage = "footprint"
    doc = "every mark along_mm further along the motion (the contact patch leads or trails)"
    params = (Param("along_mm", 0.0, 0.5, -5.0, 5.0, 1.0, "mm"),)

    def footprint(self, fp, points, theta, written: Written):
        shift = theta[:, :1, None] * motion_direction(points)  # (N, M, 2)
        return replace(fp, root=fp.root + shift)
