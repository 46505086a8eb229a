"""``width_scale``: the brush's width calibration is off.

Width(z) of the real brush differs from the calibrated polynomial by a factor
(another brush, worn hairs, a different ink load): every mark is that much wider
or narrower, at every press depth.
"""

from __future__ import annotations

from dataclasses import replace

from torchcalli.sim2real.catalog import Effect, Param, Written, register


@register
class WidthScale(Effect):
    name = "width_scale"
    stage = "footprint"
    doc = "every mark wider or narrower by a factor (brush calibration off)"
    params = (Param("scale", 1.0, 1.0, 0.3, 3.0, 0.2, ""),)

    def footprint(self, fp, points, theta, written: Written):
        return replace(fp, width=fp.width * theta[:, :1])
