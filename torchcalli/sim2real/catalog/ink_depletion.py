"""``ink_depletion``: ink fades with the length written since the last dip.

A brush carries a fixed load; every mm written takes a share, so marks narrow
(the outer hairs dry first) as the written length L since the last dip grows:
width times exp(-r L / 100 mm), r the loss per 100 mm. The model assumes a
full brush throughout.
"""

from __future__ import annotations

import torch

from torchcalli.footprint import Footprint
from torchcalli.sim2real.catalog import Effect, Param, Written, register


@register
class InkDepletion(Effect):
    name = "ink_depletion"
    stage = "footprint"
    doc = "marks narrow with the length written since the last dip"
    params = (Param("rate_per_100mm", 0.0, 0.0, 0.0, 5.0, 0.5, "1/100 mm"),)

    def footprint(self, fp, points, theta, written: Written):
        xy, z = points[..., :2], points[..., 2]
        step = (xy[:, 1:] - xy[:, :-1]).norm(dim=-1) * (z[:, 1:] > 0)  # on the paper only
        length = torch.cat((torch.zeros_like(step[:, :1]), step.cumsum(1)), dim=1)
        length = length + written.carried_mm.to(length)[:, None]
        factor = torch.exp(-theta[:, 0, None] * length / 100.0)
        return Footprint(fp.shape, fp.root, fp.direction, fp.width * factor, fp.length)
