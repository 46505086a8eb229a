"""``path_lag``: the executed path follows the command through a low-order filter.

Any servo, joint or Cartesian, lags a fast command: the tip trails along the
stroke, overshoots or cuts its turns, and the press builds up late. The effect
runs the commanded path, height included in a share ``height``, through a pure
delay and two first-order lags in series (time constants ``time_s`` and
``second_s``: one of them 0 is a first-order lag, both alike a critically damped
second-order one). The filter starts at rest on the stroke's first point, or, in
a share ``carried``, in the steady state of the descent onto it (the press lags
by the filter's total delay times the approach speed). Unlike ``tracking_lag`` it
knows nothing of the arm: the fit selects the order, the delay and the start.
"""

from __future__ import annotations

import math

import torch

from torchcalli.effects import Effect, Param, Written, catalogued
from torchcalli.effects.tracking_lag import STEP_S, interp_path


def _stage(u: torch.Tensor, tau: torch.Tensor, start: torch.Tensor) -> torch.Tensor:
    """(N, G, 3) input on the grid -> a first-order lag of it, exact for an input linear
    between grid points; tau (N, 1) s, start (N, 3) the state at the first point."""
    tau = tau.clamp_min(1e-6)
    decay = torch.exp(-STEP_S / tau)  # (N, 1)
    slope = tau[..., None] * (u[:, 1:] - u[:, :-1]) / STEP_S
    # y[k+1] = decay y[k] + drive[k]: the input's part computed for every step at once
    drive = u[:, 1:] - slope - decay[..., None] * (u[:, :-1] - slope)
    out = [start]
    for k in range(drive.shape[1]):
        out.append(torch.addcmul(drive[:, k], decay, out[-1]))
    return torch.stack(out, dim=1)


def executed(points: torch.Tensor, theta: torch.Tensor, written: Written) -> torch.Tensor:
    """(N, M, 3) commanded strokes -> the filtered path at their sample times;
    theta (N, 5) = (time_s, second_s, delay_s, height, carried)."""
    n = points.shape[0]
    t = written.times(points)  # (N, M) s
    count = int(math.ceil(float(t[:, -1].detach().max()) / STEP_S)) + 1
    grid = (torch.arange(count, dtype=points.dtype) * STEP_S)[None].expand(n, count)
    tau1, tau2, delay, height, carried = (theta[:, i : i + 1] for i in range(5))
    command = interp_path(t, points, grid - delay)  # held on the first point before it
    share = torch.cat((torch.ones_like(height).expand(n, 2), height), dim=1)[:, None]  # (N,1,3)
    down = points.new_tensor([0.0, 0.0, written.lift_speed_mm_s])
    first = command[:, 0]
    # the descent's steady state: each stage trails its input by its time constant
    lag1 = first - carried * (delay + tau1) * down
    lag2 = first - carried * (delay + tau1 + tau2) * down
    filtered = _stage(_stage(command, tau1, lag1), tau2, lag2)
    path = interp_path(grid, filtered, t)
    return share * path + (1 - share) * points


@catalogued
class PathLag(Effect):
    name = "path_lag"
    stage = "points"
    doc = "the path follows the command through a delay and two first-order lags"
    params = (
        Param("time_s", 0.0, 0.05, 0.0, 0.5, 0.1, "s"),
        Param("second_s", 0.0, 0.02, 0.0, 0.5, 0.1, "s"),
        Param("delay_s", 0.0, 0.02, 0.0, 0.5, 0.1, "s"),
        Param("height", 1.0, 0.5, 0.0, 1.0, 1.0),
        Param("carried", 1.0, 0.5, 0.0, 1.0, 1.0),
    )
    # a lag that trails by more than a mark's width has a basin of its own: the
    # brush's friction snap makes the misfit bumpy in time_s
    restarts = ({"time_s": 0.15}, {"time_s": 0.3})

    def points(self, points, theta, written: Written):
        on = (theta[:, :3].sum(1) > 0).nonzero().flatten()
        if len(on) == 0:
            return points
        return points.index_put((on,), executed(points[on], theta[on], written))
