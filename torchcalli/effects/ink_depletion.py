"""``ink_depletion``: the brush runs dry as it writes, and is refilled at each dip.

A brush carries a fixed load and writing spends it. While the hairs hold plenty
the marks keep their width and blackness; once the use since the dip passes an
onset, the marks narrow (the outer hairs dry first) or lighten (the ink thins),
or both: a loss rate (past / 100)^power, past the use beyond the onset, takes
exp(-loss) off the width in a share 1 - ``lighten`` and off the ink's blackness
in a share ``lighten``. The use is the area inked (width times path on the
paper) in a share ``by_area``, else the path length times :data:`WIDTH_MM`
(at the schedule's constant speed, the time spent writing reads nearly the same). A
plan that presses deeper to make up for narrowing spends ink sooner, as a real
brush does; a lightening it cannot make up for.
"""

from __future__ import annotations

from dataclasses import replace

import torch
import torch.nn.functional as F

from torchcalli.effects import Effect, Marks, Param, Written, catalogued

#: Width of the onset's knee, mm^2.
KNEE_MM2 = 5.0
#: A path length counts as this wide a mark, mm (a typical stroke's width).
WIDTH_MM = 5.0


@catalogued
class InkDepletion(Effect):
    name = "ink_depletion"
    stage = "footprint"
    doc = "marks narrow or lighten once the ink used since the last dip passes an onset"
    params = (
        Param("onset_mm2", 0.0, 100.0, 0.0, 3000.0, 500.0, "mm^2"),
        Param("rate_per_100mm2", 0.0, 0.5, 0.0, 10.0, 0.5, "1/100 mm^2"),
        Param("power", 1.0, 1.0, 0.5, 3.0, 1.0),
        Param("by_area", 1.0, 0.5, 0.0, 1.0, 1.0),
        Param("lighten", 0.0, 0.3, 0.0, 1.0, 1.0),
    )

    def spent(self, fp, points, theta, written: Written):
        """(N, M) mm^2 used since the dip by each sample: the area inked in a share
        ``by_area``, else the path on the paper times :data:`WIDTH_MM`."""
        step = (points[:, 1:, :2] - points[:, :-1, :2]).norm(dim=-1)  # (N, M-1) mm
        touching = (fp.width[:, 1:] > 0).to(step)  # a lifted brush spends nothing
        swept = fp.width[:, 1:].clamp_min(0) * step
        by_area = theta[:, 3:4]
        used = by_area * swept + (1 - by_area) * WIDTH_MM * step * touching
        use = torch.cat((torch.zeros_like(used[:, :1]), used.cumsum(1)), dim=1)
        return use + written.carried_mm2.to(use)[:, None]

    def footprint(self, fp, points, theta, written: Written):
        use = self.spent(fp, points, theta, written)
        past = KNEE_MM2 * F.softplus((use - theta[:, :1]) / KNEE_MM2)
        loss = theta[:, 1:2] * (past / 100.0).clamp_min(1e-12) ** theta[:, 2:3]
        lighten = theta[:, 4:5]
        narrowed = replace(fp, width=fp.width * torch.exp(-(1 - lighten) * loss))
        if not bool((theta[:, 1] * theta[:, 4] > 0).any()):
            return narrowed
        light = torch.exp(-lighten * loss)
        if isinstance(fp, Marks) and fp.lightness is not None:
            light = light * fp.lightness
        return Marks(
            **{k: getattr(narrowed, k) for k in ("shape", "root", "direction", "width", "length")},
            lightness=light,
        )

    def plans(self, values, mm_per_px):
        """A narrowing changes the plan (press deeper); a lightening alone does not."""
        return bool(values[1] > 0 and values[4] < 0.99)
