"""``brush_response``: the brush deforms more slowly than modelled.

Wet hairs take time to spread under a new press and to gather when it eases:
the width and drag of the marks follow the model's values through an extra
first-order lag per sample, w'_i = k w'_{i-1} + (1 - k) w_i (the form of the
paper's inertia, eqs. (6), (7), with a larger K).
"""

from __future__ import annotations

import torch

from torchcalli.footprint import Footprint
from torchcalli.sim2real.catalog import Effect, Param, Written, register


def _lag(values, k):
    out = [values[:, 0]]
    for i in range(1, values.shape[1]):
        out.append(k * out[-1] + (1.0 - k) * values[:, i])
    return torch.stack(out, dim=1)


@register
class BrushResponse(Effect):
    name = "brush_response"
    stage = "footprint"
    doc = "the marks' width and drag follow the press with an extra lag per sample"
    params = (Param("inertia", 0.0, 0.1, 0.0, 0.98, 0.3, ""),)

    def footprint(self, fp, points, theta, written: Written):
        k = theta[:, 0]
        return Footprint(fp.shape, fp.root, fp.direction, _lag(fp.width, k), _lag(fp.length, k))
