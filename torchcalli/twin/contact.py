"""The ``contact`` effect of the twin: how a real brush meets, holds and leaves the paper.

Three things the model's brush does not do, seen on the paper authors' scans of
their Panda's writing (strokes start 2-4 mm late, hook flicks are lost, each
stroke lies about a millimetre off, differently on each sheet):

- Touch-down: the hairs first bend over and the felt under the sheet gives, so
  no ink is laid over the first ``touch_mm`` of a stroke's path in contact; then
  the press builds up over ``ramp_mm`` of travel.
- Release: once the press eases off after its deepest point, the unloaded hairs
  spring back and the point rides ``release_mm`` shallower than commanded (taken
  up over ``ramp_mm``): a stroke that ends at a light press, as a flick does,
  loses its tail.
- The press response: the belly spreads less than commanded at a deep press and
  more at a light one, the press about ``press_pivot_mm`` scaled by
  ``press_gain``: the widths of real strokes vary less than the model's.
- The point's set: after each dip the wet point is combed off the handle's axis,
  by a random (x, y) of sigma ``scatter_mm`` a stroke, and forms longer or
  shorter, pressing a random ``press_scatter_mm`` deeper (both new at each
  execution); it drags ``trail_mm`` behind the handle along the motion (the
  same each time).

It acts on the tip's path (mm, the true paper frame, z the press depth; z <= 0 in
the air) before any brush paints it.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from torchcalli.checks import check_enabled, check_ranges
from torchcalli.twin.raster import StrokePath

__all__ = ["ContactConfig", "apply"]


@dataclass
class ContactConfig:
    """How the brush meets and leaves the paper (``twin.contact``).

    Attributes:
        enabled: False: the tip presses and moves as commanded.
        touch_mm: no ink over the first this much of a stroke's path in contact. [0, 30]
        ramp_mm: the press builds up (after the touch-down) and the release sets in
            (after the deepest press) over this much travel. (0, 30]
        release_mm: after the deepest press the point rides this much shallower. [0, 5]
        scatter_mm: sigma of the point's random offset from the handle's axis, drawn
            for each stroke. [0, 5]
        press_scatter_mm: sigma of the point's random extra press, drawn for each
            stroke. [0, 3]
        trail_mm: the point lags the handle by this much along the motion. [-5, 5]
        press_gain: the press in contact is ``press_pivot_mm`` + this x (commanded -
            ``press_pivot_mm``) (1: as commanded). (0, 2]
        press_pivot_mm: the press that ``press_gain`` leaves as it is. [0, 10]
    """

    enabled: bool = False
    touch_mm: float = 3.0
    ramp_mm: float = 1.5
    release_mm: float = 0.5
    scatter_mm: float = 0.7
    press_scatter_mm: float = 0.0
    trail_mm: float = 1.0
    press_gain: float = 1.0
    press_pivot_mm: float = 3.0

    def check(self) -> None:
        """Raise a one-line :class:`TorchcalliError` naming ``twin.contact.<field>``."""
        check_enabled("twin.contact", self)
        check_ranges(
            "twin.contact",
            self,
            {
                "touch_mm": (0.0, 30.0, True, True, "mm"),
                "ramp_mm": (0.0, 30.0, False, True, "mm"),
                "release_mm": (0.0, 5.0, True, True, "mm"),
                "scatter_mm": (0.0, 5.0, True, True, "mm"),
                "press_scatter_mm": (0.0, 3.0, True, True, "mm"),
                "trail_mm": (-5.0, 5.0, True, True, "mm"),
                "press_gain": (0.0, 2.0, False, True),
                "press_pivot_mm": (0.0, 10.0, True, True, "mm"),
            },
        )


def apply(paths: list[StrokePath], cfg: ContactConfig, rng: np.random.Generator) -> list:
    """The strokes' tip paths as the real point follows them.

    Args:
        paths: each stroke's tip path (``points`` (K, 3) mm, z the press depth).
        cfg: the contact; disabled, the paths are returned as they are.
        rng: draws each stroke's offset and extra press ((x, y, z) a stroke, in order).
    Returns:
        The paths with the point's x, y and press depth.
    """
    if not cfg.enabled:
        return paths
    cfg.check()
    sigma = [cfg.scatter_mm, cfg.scatter_mm, cfg.press_scatter_mm]
    return [_follow(p, cfg, rng.normal(0.0, sigma)) for p in paths]


def _follow(path: StrokePath, cfg: ContactConfig, offset: np.ndarray) -> StrokePath:
    xy, z = path.points[:, :2], path.points[:, 2]
    step = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    touching = z > 0
    # travel in contact, from the stroke's first contact on
    s = np.concatenate(([0.0], np.cumsum(step * (touching[1:] & touching[:-1]))))
    press = np.clip((s - cfg.touch_mm) / cfg.ramp_mm, 0.0, 1.0)
    # the press response about its pivot (exactly the commanded press at gain 1)
    z = z + ((cfg.press_gain - 1.0) * (z - cfg.press_pivot_mm) + offset[2]) * touching
    z_new = np.where(touching, np.where(press > 0, z * press, -1e-3), z)
    if touching.any():  # after the deepest press the point rides release_mm higher
        deepest = len(z) - 1 - int(np.argmax(z[::-1]))  # the last of the deepest
        eased = np.clip((s - s[deepest]) / cfg.ramp_mm, 0.0, 1.0) * (np.arange(len(z)) > deepest)
        z_new = np.where(touching, z_new - cfg.release_mm * eased, z_new)
    xy_new = xy - cfg.trail_mm * _heading(xy) + offset[:2]
    return replace(path, points=np.column_stack((xy_new, z_new)))


def _heading(xy: np.ndarray) -> np.ndarray:
    """(K, 2) unit direction of the motion at each point; where the tip stands still
    (a descent, a dwell), the direction of the next motion (else of the last)."""
    d = np.gradient(xy, axis=0) if len(xy) > 1 else np.zeros_like(xy)
    norm = np.linalg.norm(d, axis=1)
    moving = norm > 1e-6
    if not moving.any():
        return np.zeros_like(xy)
    idx = np.flatnonzero(moving)
    nearest = idx[np.minimum(np.searchsorted(idx, np.arange(len(xy))), len(idx) - 1)]
    return d[nearest] / norm[nearest, None]
