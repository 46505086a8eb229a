"""``tracking_lag``: the executed path lags the commanded one.

A servo that follows a smooth command x(t) without full velocity feed-forward
trails it by a lag proportional to the velocity: to first order in the servo's
time constants the executed path is y = x - T dx/dt, the steady-state error of
a type-1 loop. A joint-space controller lags each joint by its own time constant,
so near the tip T is a matrix: in the paper plane a full 2 x 2 (the joints' lags
mixed by the arm's Jacobian: anisotropic, and a turn where the axes do not line
up with the joints), and along z one more lag, which presses the brush late when
a stroke deepens and keeps it pressed when it eases: a stroke whose command lifts
off at its end still presses T_z v_z there. After the last sample the program
lifts the brush straight up at the lift speed; the lagging brush presses on for
about T_z, catching up with the stroke's end meanwhile, so the executed stroke is
followed that much longer (its M samples spread over the stroke and the catch-up).
The velocity is that of the schedule (the sample times of the 3-D arc length at
the writing speed). At T = 0 the executed path is the command.

Why the steady-state form and not a first-order filter: the arm is already moving
when a stroke starts (it descends along the approach), so a filter started at rest
on the first sample misses the lag there; and the form is linear in T, which the
fit converges on from anywhere. What it leaves is the arm's configuration
dependence and overshoot.
"""

from __future__ import annotations

import torch

from torchcalli.schedule import sample_times
from torchcalli.sim2real.catalog import Effect, Param, Written, register

#: Samples of the lift appended to each stroke.
LIFT_SAMPLES = 8
#: The stroke is followed this many z lags past its last sample.
LIFT_TAUS = 1.5


def velocity(points: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """(N, M, 3) mm at times t (N, M) s -> (N, M, 3) mm/s: central differences inside,
    one-sided at the ends."""
    if points.shape[1] < 2:
        return torch.zeros_like(points)
    ahead = torch.cat((points[:, 1:], points[:, -1:]), dim=1)
    behind = torch.cat((points[:, :1], points[:, :-1]), dim=1)
    t_ahead = torch.cat((t[:, 1:], t[:, -1:]), dim=1)
    t_behind = torch.cat((t[:, :1], t[:, :-1]), dim=1)
    return (ahead - behind) / (t_ahead - t_behind).clamp_min(1e-9)[..., None]


def _interp(t: torch.Tensor, y: torch.Tensor, grid: torch.Tensor) -> torch.Tensor:
    """(N, K, 3) samples at times t (N, K) -> (N, m, 3) at times grid (N, m), linearly;
    a grid time on a knot gives that knot's sample (the first of equal knots)."""
    n, k = t.shape
    m = grid.shape[1]
    idx = torch.searchsorted(t.detach().contiguous(), grid.detach().contiguous())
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
    doc = "the executed path trails the command by T v (T: 2 x 2 in the plane and a z lag, s)"
    params = (
        Param("lag_xx_s", 0.0, 0.03, -0.1, 0.5, 0.05, "s"),
        Param("lag_xy_s", 0.0, 0.0, -0.3, 0.3, 0.05, "s"),
        Param("lag_yx_s", 0.0, 0.0, -0.3, 0.3, 0.05, "s"),
        Param("lag_yy_s", 0.0, 0.03, -0.1, 0.5, 0.05, "s"),
        Param("lag_z_s", 0.0, 0.03, -0.1, 0.5, 0.05, "s"),
    )

    def points(self, points, theta, written: Written):
        n, m, _ = points.shape
        t = sample_times(points, written.speed_mm_s)
        vx, vy, vz = velocity(points, t).unbind(-1)
        lag = theta[:, :, None]  # (N, 5, 1) s
        dx = lag[:, 0] * vx + lag[:, 1] * vy
        dy = lag[:, 2] * vx + lag[:, 3] * vy
        written_path = points - torch.stack((dx, dy, lag[:, 4] * vz), dim=-1)
        # the lift: the command rises from the last sample at the lift speed, the
        # brush follows T_z later; in the plane it stands, so the brush catches up
        extra = LIFT_TAUS * lag[:, 4].clamp_min(0)  # (N, 1) s
        s = torch.linspace(0, 1, LIFT_SAMPLES + 1, dtype=points.dtype)[None, 1:] * extra
        lift = points[:, -1:].expand(n, LIFT_SAMPLES, 3)
        rise = written.lift_speed_mm_s * (s - lag[:, 4])
        lift = torch.cat((lift[..., :2], lift[..., 2:] - rise[..., None]), dim=-1)
        times = torch.cat((t, t[:, -1:] + s), dim=1)
        path = torch.cat((written_path, lift), dim=1)
        stretch = extra / t[:, -1:].clamp_min(1e-9)
        return _interp(times, path, t * (1.0 + stretch))
