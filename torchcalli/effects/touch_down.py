"""``touch_down``: the ink begins only some way after the brush meets the paper.

A real brush lowered onto the paper lays no ink until its hairs have bent and
wetted the sheet: the first ``distance_mm`` of the first contact's path (xy arc
length from the first touching mark) paints nothing, the marks fading in over
:data:`KNEE_MM`; over the next ``ramp_mm`` the width rises from a share
:data:`RAMP_FROM` to full (the press builds up more slowly than planned).
"""

from __future__ import annotations

from dataclasses import replace

import torch

from torchcalli.effects import Effect, Param, Written, catalogued

#: Length over which suppressed marks fade in or out, mm.
KNEE_MM = 2.0
#: The width at the start of the press ramp, as a share of the model's.
RAMP_FROM = 0.5


def ramp(x: torch.Tensor) -> torch.Tensor:
    """0 below 0, 1 above 1, a smoothstep between (C1, so gradients are continuous)."""
    x = x.clamp(0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def contact_arc(points: torch.Tensor, width: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(N, M, 3) mm path, (N, M) mm widths -> (N, M) mm xy arc length from the first
    touching mark (width > 0) and to the last one; negative outside them."""
    step = (points[:, 1:, :2] - points[:, :-1, :2]).norm(dim=-1)  # (N, M-1) mm
    arc = torch.cat((torch.zeros_like(step[:, :1]), step.cumsum(1)), dim=1)
    touching = (width > 0).to(torch.int8)
    m = width.shape[1]
    first = touching.argmax(1, keepdim=True)
    last = (m - 1) - touching.flip(1).argmax(1, keepdim=True)
    return arc - arc.gather(1, first), arc.gather(1, last) - arc


@catalogued
class TouchDown(Effect):
    name = "touch_down"
    stage = "footprint"
    doc = "no ink for the first mm after the brush meets the paper, then a slower press"
    params = (
        Param("distance_mm", 0.0, 2.0, 0.0, 20.0, 5.0, "mm"),
        Param("ramp_mm", 0.0, 2.0, 0.0, 30.0, 3.0, "mm"),
    )

    def footprint(self, fp, points, theta, written: Written):
        since, _ = contact_arc(points, fp.width)
        distance, length = theta[:, :1], theta[:, 1:2]
        begin = ramp((since - distance) / KNEE_MM + 1.0)  # 1 from distance_mm on
        into = since - distance + KNEE_MM  # from where the ink begins
        press = RAMP_FROM + (1.0 - RAMP_FROM) * ramp(into / length.clamp_min(1e-9))
        touching = fp.width > 0
        return replace(fp, width=torch.where(touching, fp.width * begin * press, fp.width))
