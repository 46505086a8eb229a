"""``tracking_lag``: the executed path lags the commanded one.

A joint controller follows its reference with a lag; near the tip the executed
path is, to first order, the commanded one through a low-pass filter of time
constant tau (a first-order servo: dy/dt = (x - y) / tau). It cuts corners and
rounds them, and when the command lifts the brush straight up after a stroke's
last sample, the brush is still catching up: it lifts late in z and short of the
end in x, y by about v tau. The command is extended by that lift (at the
program's lift speed) before filtering, and the executed path is resampled onto
the stroke's M samples, evenly in time. Sample times follow the writing speed.
"""

from __future__ import annotations

import torch

from torchcalli.schedule import sample_times
from torchcalli.sim2real.catalog import Effect, Param, Written, register

#: Samples of the lift appended to each stroke.
LIFT_SAMPLES = 12
#: The lift lasts this many time constants beyond the time to leave the paper.
LIFT_TAUS = 4.0


def _resample(t: torch.Tensor, y: torch.Tensor, m: int) -> torch.Tensor:
    """(N, K, 3) samples at times t (N, K) -> (N, m, 3) evenly in time, linearly."""
    n, k = t.shape
    grid = t[:, :1] + (t[:, -1:] - t[:, :1]) * torch.linspace(0, 1, m, dtype=t.dtype)[None]
    idx = torch.searchsorted(t.detach().contiguous(), grid.detach().contiguous()).clamp(1, k - 1)
    t0, t1 = t.gather(1, idx - 1), t.gather(1, idx)
    w = ((grid - t0) / (t1 - t0).clamp_min(1e-9))[..., None]
    y0 = y.gather(1, (idx - 1)[..., None].expand(n, m, 3))
    y1 = y.gather(1, idx[..., None].expand(n, m, 3))
    return y0 + w * (y1 - y0)


@register
class TrackingLag(Effect):
    name = "tracking_lag"
    stage = "points"
    doc = "the executed path lags the commanded one (first-order servo lag)"
    params = (Param("tau_s", 0.0, 0.03, 0.0, 0.5, 0.05, "s"),)

    def points(self, points, theta, written: Written):
        n, m, _ = points.shape
        tau = theta[:, 0].clamp_min(1e-6)[:, None]  # (N, 1)
        t = sample_times(points, written.speed_mm_s)
        # the program's lift after the last sample: straight up at the lift speed
        last = points[:, -1]
        rise = (last[:, 2].clamp_min(0) + 0.5) / written.lift_speed_mm_s  # (N,) s to clear
        dur = rise[:, None] + LIFT_TAUS * tau
        s = torch.linspace(0, 1, LIFT_SAMPLES + 1, dtype=points.dtype)[None, 1:] * dur
        lift = last[:, None].expand(n, LIFT_SAMPLES, 3).clone()
        lift[..., 2] = last[:, 2, None] - written.lift_speed_mm_s * s
        cmd = torch.cat((points, lift), dim=1)
        times = torch.cat((t, t[:, -1:] + s), dim=1)
        gain = -torch.expm1(-times.diff(dim=1) / tau)  # exact discretisation of the lag
        y = [cmd[:, 0]]
        for i in range(1, cmd.shape[1]):
            y.append(y[-1] + gain[:, i - 1, None] * (cmd[:, i] - y[-1]))
        return _resample(times, torch.stack(y, dim=1), m)
