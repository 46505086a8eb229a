"""The simple brush (paper section IV-A, after Kwok et al.) and checks shared by both brushes.

Every brush maps commanded handle positions ``points`` (B, M, 3) mm (x, y in the
paper frame, z = press depth, z <= 0 lifted) to one mark per sample
(:class:`~torchcalli.footprint.Footprint`) and the brush states (B, M, 7) =
(x, y, z, w, d, o, theta) in mm and rad. theta is the angle, from +x towards +y
in the paper frame, of the unit vector V(theta) from the mark's root towards the
handle: along the motion once the brush is dragged, the tip trailing behind.
"""

from __future__ import annotations

import torch
from torch import Tensor

from torchcalli.brush.config import SimpleBrushConfig
from torchcalli.errors import TorchcalliError, all_true
from torchcalli.footprint import DISC, Footprint

__all__ = [
    "STATE_SIZE",
    "SimpleBrush",
    "check_init_state",
    "check_points",
    "dipped_state",
    "first_motion_index",
]

#: (x, y, z, w, d, o, theta)
STATE_SIZE = 7
#: mm of travel that fixes a freshly dipped brush's direction (DynamicBrushConfig default)
FIRST_MOTION_MM = 1.0


def check_points(points: Tensor) -> None:
    """Check a batch of handle trajectories at the public boundary.

    Args:
        points: (B, M, 3) mm, floating point, finite, M >= 2.
    """
    if not isinstance(points, Tensor):
        raise TorchcalliError(f"points must be a (B, M, 3) tensor of mm, got {type(points)}")
    if points.ndim != 3 or points.shape[-1] != 3:
        raise TorchcalliError(f"points must have shape (B, M, 3) mm, got {tuple(points.shape)}")
    if not points.is_floating_point():
        raise TorchcalliError(f"points must be floating point, got {points.dtype}")
    if points.shape[1] < 2:
        raise TorchcalliError(f"points need at least 2 samples per stroke, got {points.shape[1]}")
    if not all_true(torch.isfinite(points)):
        raise TorchcalliError("points contain NaN or infinite values: check the trajectory nodes")


def check_init_state(init_state: Tensor, points: Tensor) -> None:
    """Check a carried-over brush state against its trajectory batch.

    Args:
        init_state: (B, 7) (x, y, z, w, d, o, theta) mm/rad; w, d, o >= 0.
        points: (B, M, 3) mm, already checked.
    """
    b = points.shape[0]
    if not isinstance(init_state, Tensor) or tuple(init_state.shape) != (b, STATE_SIZE):
        shape = tuple(init_state.shape) if isinstance(init_state, Tensor) else type(init_state)
        raise TorchcalliError(f"init_state must have shape (B, 7) = ({b}, 7), got {shape}")
    if not all_true(torch.isfinite(init_state)):
        raise TorchcalliError("init_state contains NaN or infinite values")
    if not all_true(init_state[:, 3:6] >= 0):
        raise TorchcalliError("init_state width, drag and offset (columns 3..5) must be >= 0")


def first_motion_index(points: Tensor, threshold_mm: float) -> Tensor:
    """(B,) long: the first sample at least ``threshold_mm`` from the first of ``points``
    (B, M, 3) mm, the farthest sample if none is (1 if the handle never moves)."""
    disp = points[:, 1:, :2] - points[:, :1, :2]  # (B, M-1, 2)
    dist2 = (disp * disp).sum(-1)  # (B, M-1)
    far = (dist2 >= threshold_mm**2) & (dist2 > 0)
    first = torch.argmax(far.to(points.dtype), dim=1)
    return 1 + torch.where(far.any(dim=1), first, torch.argmax(dist2, dim=1))


def dipped_state(points: Tensor, threshold_mm: float) -> Tensor:
    """The brush freshly dipped in ink (paper section V-G): w = d = o = 0.

    theta points along the stroke's first motion: the displacement from the first
    sample to the first one at least ``threshold_mm`` away (the farthest sample if
    none is; +x if the handle never moves).

    Args:
        points: (B, M, 3) mm.
        threshold_mm: mm of travel that fixes the first direction.
    Returns:
        (B, 7) state at the first sample.
    """
    idx = first_motion_index(points, threshold_mm)[:, None, None].expand(-1, 1, 2)
    v = (torch.gather(points[..., :2], 1, idx) - points[:, :1, :2]).squeeze(1)  # (B, 2)
    moved = (v * v).sum(-1, keepdim=True) > 0
    v = torch.where(moved, v, torch.tensor([1.0, 0.0], dtype=v.dtype, device=v.device))
    theta = torch.atan2(v[:, 1], v[:, 0])
    zero = torch.zeros_like(theta)
    p0 = points[:, 0]
    return torch.stack((p0[:, 0], p0[:, 1], p0[:, 2], zero, zero, zero, theta), dim=-1)


class SimpleBrush:
    """A disc of radius proportional to the press depth, nothing when lifted.

    radius(z) = max(radius_slope z + radius_intercept, 0) for z > 0, else 0; the
    default slope is half the calibrated Width(z) slope (see SimpleBrushConfig).
    The brush has no memory: a carried-over state only passes its theta on.
    """

    kind = "simple"

    def __init__(self, config: SimpleBrushConfig | None = None) -> None:
        config = SimpleBrushConfig() if config is None else config
        config.check()
        self.radius_slope = float(config.radius_slope)
        self.radius_intercept = float(config.radius_intercept)

    def radius(self, z: Tensor) -> Tensor:
        """Disc radius, any shape: z mm -> mm (0 for z <= 0)."""
        r = torch.relu(self.radius_slope * z + self.radius_intercept)
        return torch.where(z > 0, r, torch.zeros_like(r))

    def initial_state(self, points: Tensor) -> Tensor:
        """Freshly dipped state (B, 7) of ``points`` (B, M, 3) mm."""
        check_points(points)
        return dipped_state(points, FIRST_MOTION_MM)

    def footprints(
        self, points: Tensor, init_state: Tensor | None = None
    ) -> tuple[Footprint, Tensor]:
        """One disc per sample.

        Args:
            points: (B, M, 3) mm commanded handle positions.
            init_state: (B, 7) or None (freshly dipped); only its theta is kept.
        Returns:
            Footprint with root (B, M, 2) mm = the handle, direction (B, M, 2) = +x
            (unused), width (B, M) mm = the diameter, length (B, M) = 0; and
            states (B, M, 7) = (x, y, z, diameter, 0, 0, theta).
        """
        check_points(points)
        if init_state is None:
            init_state = dipped_state(points, FIRST_MOTION_MM)
        else:
            check_init_state(init_state, points)
        diameter = 2.0 * self.radius(points[..., 2])  # (B, M)
        zero = torch.zeros_like(diameter)
        theta = init_state[:, 6:7].expand_as(diameter)
        states = torch.stack(
            (points[..., 0], points[..., 1], points[..., 2], diameter, zero, zero, theta), dim=-1
        )
        direction = torch.stack((torch.ones_like(diameter), zero), dim=-1)
        fp = Footprint(
            shape=DISC, root=points[..., :2], direction=direction, width=diameter, length=zero
        )
        return fp, states
