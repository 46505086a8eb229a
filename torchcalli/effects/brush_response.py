"""``brush_response``: the brush deforms more slowly than modelled.

Wet hairs take time to spread under a new press and to gather when it eases:
the width and drag of the marks follow the model's values through an extra
first-order lag over the path travelled, w'_i = k_i w'_{i-1} + (1 - k_i) w_i
with k_i = exp(-ds_i / L): the form of the paper's inertia (eqs. (6), (7)), but
per mm of travel rather than per sample, so that L means the same however
densely the stroke is sampled. A lifted brush still paints nothing.
"""

from __future__ import annotations

from dataclasses import replace

import torch

from torchcalli.effects import Effect, Param, Written, catalogued


def _lag(values, k):
    out = [values[:, 0]]
    for i in range(1, values.shape[1]):
        out.append(k[:, i - 1] * out[-1] + (1.0 - k[:, i - 1]) * values[:, i])
    return torch.stack(out, dim=1)


@catalogued
class BrushResponse(Effect):
    name = "brush_response"
    stage = "footprint"
    doc = "the marks' width and drag follow the press with a lag over L mm of travel"
    params = (Param("length_mm", 0.0, 1.0, 0.0, 30.0, 2.0, "mm"),)

    def footprint(self, fp, points, theta, written: Written):
        step = (points[:, 1:, :2] - points[:, :-1, :2]).norm(dim=-1)  # (N, M-1) mm
        k = torch.exp(-step / theta[:, :1].clamp_min(1e-9))
        lifted = fp.width <= 0  # a lifted brush paints nothing, however slowly it deforms
        zero = torch.zeros_like(fp.width)
        width = torch.where(lifted, zero, _lag(fp.width, k))
        length = torch.where(lifted, zero, _lag(fp.length, k))
        return replace(fp, width=width, length=length)
