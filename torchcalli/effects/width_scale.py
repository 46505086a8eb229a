"""``width_scale``: the brush's width response is off.

Width(z) of the real brush differs from the calibrated polynomial (another
brush, worn hairs, a different ink load): a mark of modelled width w is
``scale`` w + ``offset_mm`` wide wherever it touches the paper (w > 0), never
below 0. An offset compresses or spreads the range of widths, not only scales it.
"""

from __future__ import annotations

from dataclasses import replace

import torch

from torchcalli.effects import Effect, Param, Written, catalogued


@catalogued
class WidthScale(Effect):
    name = "width_scale"
    stage = "footprint"
    doc = "every mark a w + b wide for a modelled width w (brush calibration off)"
    params = (
        Param("scale", 1.0, 1.0, 0.3, 3.0, 0.2, ""),
        Param("offset_mm", 0.0, 0.0, -3.0, 3.0, 0.5, "mm"),
    )

    def footprint(self, fp, points, theta, written: Written):
        width = (fp.width * theta[:, :1] + theta[:, 1:2]).clamp_min(0.0)
        return replace(fp, width=torch.where(fp.width > 0, width, fp.width))
