"""``tracking_lag``: the executed path lags the commanded one.

A joint controller follows its reference with a lag; near the tip the executed
path is, to first order, the commanded one through a first-order servo,
dy/dt = T^-1 (x - y). Joints lag with different time constants, so in the paper
plane T is a 2 x 2 matrix, not a number: T = tau [[1 + a, b - w], [b + w, 1 - a]]
(tau the mean lag, a and b its anisotropy, w a turn of the lag; |a|, |b| <= 0.6
keep the servo stable), and z lags by tau. A lag along the motion rounds
corners and, when the command lifts the brush straight up after a stroke's last
sample, leaves the brush catching up: it lifts late in z and short of the end by
about v tau; the anisotropic and turning parts offset the stroke sideways by
about (T - tau I) v. The executed path is sampled at the stroke's sample times
stretched by the catch-up time (LIFT_TAUS tau), so tau = 0 is the command itself.
"""

from __future__ import annotations

import torch

from torchcalli.schedule import sample_times
from torchcalli.sim2real.catalog import Effect, Param, Written, register

#: Samples of the lift appended to each stroke.
LIFT_SAMPLES = 12
#: The brush is followed this many time constants past the stroke's last sample.
LIFT_TAUS = 4.0


def _interp(t: torch.Tensor, y: torch.Tensor, grid: torch.Tensor) -> torch.Tensor:
    """(N, K, 3) samples at times t (N, K) -> (N, m, 3) at times grid (N, m), linearly."""
    n, k = t.shape
    m = grid.shape[1]
    idx = torch.searchsorted(t.detach().contiguous(), grid.detach().contiguous(), right=True)
    idx = idx.clamp(1, k - 1)
    t0, t1 = t.gather(1, idx - 1), t.gather(1, idx)
    w = ((grid - t0) / (t1 - t0).clamp_min(1e-12)).clamp(0, 1)[..., None]
    y0 = y.gather(1, (idx - 1)[..., None].expand(n, m, 3))
    y1 = y.gather(1, idx[..., None].expand(n, m, 3))
    return y0 + w * (y1 - y0)


@register
class TrackingLag(Effect):
    name = "tracking_lag"
    stage = "points"
    doc = "the executed path lags the commanded one (first-order servo, 2 x 2 in the plane)"
    params = (
        Param("tau_s", 0.0, 0.03, 0.0, 0.5, 0.05, "s"),
        Param("aniso_a", 0.0, 0.0, -0.6, 0.6, 0.2, ""),
        Param("aniso_b", 0.0, 0.0, -0.6, 0.6, 0.2, ""),
        Param("turn", 0.0, 0.0, -1.0, 1.0, 0.2, ""),
    )

    def points(self, points, theta, written: Written):
        n, m, _ = points.shape
        tau = theta[:, 0].clamp_min(1e-6)  # (N,) s; 0 itself is the command, below
        a, b, w = theta[:, 1], theta[:, 2], theta[:, 3]
        shape = torch.stack(
            (torch.stack((1 + a, b - w), -1), torch.stack((b + w, 1 - a), -1)), dim=-2
        )
        lag = tau[:, None, None] * shape  # (N, 2, 2) s
        t = sample_times(points, written.speed_mm_s)
        # the program's lift after the last sample: straight up at the lift speed
        last = points[:, -1]
        rise = (last[:, 2].clamp_min(0) + 0.5) / written.lift_speed_mm_s  # (N,) s to clear
        dur = rise[:, None] + LIFT_TAUS * tau[:, None]
        s = torch.linspace(0, 1, LIFT_SAMPLES + 1, dtype=points.dtype)[None, 1:] * dur
        lift = last[:, None].expand(n, LIFT_SAMPLES, 3).clone()
        lift[..., 2] = last[:, 2, None] - written.lift_speed_mm_s * s
        cmd = torch.cat((points, lift), dim=1)
        times = torch.cat((t, t[:, -1:] + s), dim=1)
        dt = times.diff(dim=1).clamp_min(1e-9)  # (N, K-1)
        # exact for a command moving in a straight line between samples (first-order
        # hold): y1 = x1 - E (x0 - y0) - (I - E) T (x1 - x0) / dt, E = exp(-dt T^-1)
        eye = torch.eye(2, dtype=points.dtype)
        decay = torch.linalg.matrix_exp(-dt[..., None, None] * torch.linalg.inv(lag)[:, None])
        hold = (eye - decay) @ lag[:, None] / dt[..., None, None]  # (N, K-1, 2, 2)
        decay_z = torch.exp(-dt / tau[:, None])
        hold_z = (1 - decay_z) * tau[:, None] / dt
        y = [cmd[:, 0]]
        for i in range(1, cmd.shape[1]):
            x0, x1, y0 = cmd[:, i - 1], cmd[:, i], y[-1]
            e, h = decay[:, i - 1], hold[:, i - 1]
            xy = x1[:, :2] - (e @ (x0 - y0)[:, :2, None])[..., 0]
            xy = xy - (h @ (x1 - x0)[:, :2, None])[..., 0]
            z = x1[:, 2] - decay_z[:, i - 1] * (x0 - y0)[:, 2] - hold_z[:, i - 1] * (x1 - x0)[:, 2]
            y.append(torch.cat((xy, z[:, None]), dim=1))
        stretch = LIFT_TAUS * theta[:, :1].clamp_min(0) / t[:, -1:].clamp_min(1e-9)
        executed = _interp(times, torch.stack(y, dim=1), t * (1.0 + stretch))
        # the servo tends to the command as tau -> 0: at 0 it is the command exactly
        return torch.where(theta[:, 0, None, None] > 0, executed, points)
