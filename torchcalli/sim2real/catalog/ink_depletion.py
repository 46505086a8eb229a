"""``ink_depletion``: the brush runs dry once it has laid enough ink since the last dip.

A brush carries a fixed load and every mm^2 of paper it inks takes a share. While
the hairs hold plenty, capillary pressure feeds the tip and the marks keep their
width; once the ink laid since the dip passes an onset A0, the outer hairs dry
first and the marks narrow: width times exp(-r softplus(A - A0) / 100 mm^2), A
the area inked so far (width times path on the paper), r the loss per 100 mm^2
past the onset. The model assumes a full brush throughout. Because the loss goes
with the area inked, a plan that presses deeper to make up for it spends the ink
sooner, as a real brush does.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from torchcalli.footprint import Footprint
from torchcalli.sim2real.catalog import Effect, Param, Written, register

#: Width of the onset's knee, mm^2.
KNEE_MM2 = 5.0


@register
class InkDepletion(Effect):
    name = "ink_depletion"
    stage = "footprint"
    doc = "marks narrow once the area inked since the last dip passes an onset"
    params = (
        Param("onset_mm2", 0.0, 100.0, 0.0, 3000.0, 500.0, "mm^2"),
        Param("rate_per_100mm2", 0.0, 0.5, 0.0, 10.0, 0.5, "1/100 mm^2"),
    )

    def footprint(self, fp, points, theta, written: Written):
        xy = points[..., :2]
        step = (xy[:, 1:] - xy[:, :-1]).norm(dim=-1)  # (N, M-1) mm
        swept = fp.width[:, 1:].clamp_min(0) * step  # a lifted brush inks nothing
        area = torch.cat((torch.zeros_like(swept[:, :1]), swept.cumsum(1)), dim=1)
        area = area + written.carried_mm2.to(area)[:, None]
        past = KNEE_MM2 * F.softplus((area - theta[:, :1]) / KNEE_MM2)
        factor = torch.exp(-theta[:, 1:2] * past / 100.0)
        return Footprint(fp.shape, fp.root, fp.direction, fp.width * factor, fp.length)
