"""The ``ink`` effect: a reservoir that empties as ink is laid and refills at each dip.

A loaded brush holds a fixed volume of ink in its hairs; every mm^2 of paper it
inks takes a share of it, so a long stroke written without dipping runs low, and
a brush below a critical load no longer wets all the paper it touches: the mark
breaks into streaks ("flying white", 飞白) and narrows. Capillary pressure holds
the last of the ink in the hairs, so transfer falls smoothly to zero rather than
stopping at once. The model's brush assumes an always full brush.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from torchcalli.checks import check_enabled, check_ranges
from torchcalli.errors import TorchcalliError

__all__ = ["TYPICAL_WIDTH_MM", "InkConfig", "Reservoir", "wetness", "width_factor"]

#: Width of a typical mark, mm: a hair sweeping a band of width b across it holds
#: about b / TYPICAL_WIDTH_MM of the brush's load.
TYPICAL_WIDTH_MM = 4.0


@dataclass
class InkConfig:
    """Ink load of the brush (``twin.ink``).

    Attributes:
        enabled: False: the brush never runs low (the model's assumption).
        capacity_mm2: mm^2 of paper a full load inks before it is empty.
        dry_below: load fraction below which the brush starts to run dry.
        min_width: mark width, as a fraction of the full mark's, of an empty brush.
    """

    enabled: bool = False
    capacity_mm2: float = 2500.0
    dry_below: float = 0.5
    min_width: float = 0.55

    def check(self) -> None:
        """Raise :class:`TorchcalliError` for an impossible setting."""
        check_enabled("twin.ink", self)
        check_ranges(
            "twin.ink",
            self,
            {
                "capacity_mm2": (0.0, math.inf, False, False, "mm^2"),
                "dry_below": (0.0, 1.0, False, True),
                "min_width": (0.0, 1.0, False, True),
            },
        )


class Reservoir:
    """``n`` independent ink loads in [0, 1] (one per brush, or one per hair).

    Args:
        cfg: the ink settings; disabled, every load stays 1.
        n: number of loads.
        share: each load holds this fraction of ``cfg.capacity_mm2`` (a hair's share
            of the brush's).
    """

    def __init__(self, cfg: InkConfig, n: int = 1, share: float = 1.0) -> None:
        cfg.check()
        if not share > 0:
            raise TorchcalliError(f"a reservoir's share of the capacity must be > 0, got {share}")
        self.cfg = cfg
        self.capacity_mm2 = float(cfg.capacity_mm2) * float(share)
        self.load = np.ones(int(n), dtype=np.float64)

    def refill(self) -> None:
        """Dip the brush: every load back to full."""
        self.load[:] = 1.0

    def lay(self, area_mm2: np.ndarray | float) -> np.ndarray:
        """Lay ink over ``area_mm2`` ((n,) or scalar) of paper.

        Returns:
            (n,) the loads the ink was laid with; then each load drops by
            ``area / capacity`` times its wetness (a dry hair lays less ink),
            never below 0. Disabled: ones, nothing drops.
        """
        laid_with = self.load.copy()
        if self.cfg.enabled:
            area = np.broadcast_to(np.asarray(area_mm2, dtype=np.float64), self.load.shape)
            used = np.clip(area, 0.0, None) * wetness(laid_with, self.cfg) / self.capacity_mm2
            self.load = np.clip(self.load - used, 0.0, 1.0)
        return laid_with


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def wetness(load: np.ndarray, cfg: InkConfig) -> np.ndarray:
    """Fraction of its contact a brush (or hair) at ``load`` still inks, in [0, 1].

    1 while the load is above ``dry_below``, falling smoothly to 0 at an empty
    brush; disabled, always 1.
    """
    load = np.asarray(load, dtype=np.float64)
    if not cfg.enabled:
        return np.ones_like(load)
    return _smoothstep(load / cfg.dry_below)


def width_factor(load: np.ndarray, cfg: InkConfig) -> np.ndarray:
    """Mark width, as a fraction of a full brush's, at ``load``: 1 down to ``min_width``.

    A drying brush's outer hairs, which carry the least ink, stop marking first.
    """
    w = wetness(load, cfg)
    return cfg.min_width + (1.0 - cfg.min_width) * np.sqrt(w) if cfg.enabled else w
