"""The ``placement`` effect: the true paper plane is not where the program believes it.

The writing program places the paper frame from a calibration (a touch-off, a
measured table height). The real sheet lies higher or lower, tilted, shifted and
turned on the table, so the brush presses deeper or shallower than commanded
and writes the character displaced. Points are mapped from the believed paper
frame into the true one: x, y on the true sheet, z the true press depth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from torchcalli.checks import check_enabled, check_ranges

__all__ = ["PlacementConfig", "to_true_paper"]


@dataclass
class PlacementConfig:
    """Where the true paper lies against the believed one (``twin.placement``).

    Attributes:
        enabled: False: the paper is where the program believes it.
        height_mm: the true paper surface this much closer to the robot (higher on a
            table): the brush presses this much deeper; < 0: lower, shallower.
        tilt_deg: (along x, along y) slope of the true sheet, degrees: it rises
            tan(tilt) mm per mm along +x and +y from the box centre, so the brush
            presses that much deeper there.
        shift_mm: (x, y) where the believed paper origin lies on the true sheet.
        rotation_deg: turn of the sheet about the box centre (degrees, from +x
            towards +y, i.e. clockwise as seen on the page).
    """

    enabled: bool = False
    height_mm: float = 0.0
    tilt_deg: list[float] = field(default_factory=lambda: [0.0, 0.0])
    shift_mm: list[float] = field(default_factory=lambda: [0.0, 0.0])
    rotation_deg: float = 0.0

    def check(self) -> None:
        """Raise a one-line :class:`TorchcalliError` naming ``twin.placement.<field>``.

        A mislaid sheet is off by millimetres: 20 mm is most of the brush's 30 mm hair
        (deeper, the handle would hit the paper; higher, the brush never reaches it),
        30 mm and 45 degrees a quarter of the box and more than a hand lays a sheet wrong.
        """
        check_enabled("twin.placement", self)
        check_ranges(
            "twin.placement",
            self,
            {
                "height_mm": (-20.0, 20.0, True, True, "mm"),
                "tilt_deg": (-30.0, 30.0, False, False, "degrees"),
                "shift_mm": (-30.0, 30.0, True, True, "mm"),
                "rotation_deg": (-45.0, 45.0, True, True, "degrees"),
            },
            lists={"tilt_deg": 2, "shift_mm": 2},
        )


def to_true_paper(points: np.ndarray, cfg: PlacementConfig, size_mm: float) -> np.ndarray:
    """Believed paper-frame points -> the true paper frame.

    Args:
        points: (K, 3) mm, x, y on the believed sheet, z commanded press depth.
        cfg: the misplacement; disabled, the points are returned as they are.
        size_mm: side of the character box (tilt and rotation act about its centre).
    Returns:
        (K, 3) mm: x, y on the true sheet, z the true press depth.
    """
    points = np.asarray(points, dtype=np.float64)
    if not cfg.enabled:
        return points
    cfg.check()
    c = size_mm / 2.0
    a = math.radians(cfg.rotation_deg)
    rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    xy = (points[:, :2] - c) @ rot.T + c + np.asarray(cfg.shift_mm, dtype=np.float64)
    # a sheet tilted by t rises tan(t) mm per mm: the brush meets it that much earlier
    tx, ty = (math.tan(math.radians(v)) for v in cfg.tilt_deg)
    z = points[:, 2] + cfg.height_mm + ty * (xy[:, 1] - c) + tx * (xy[:, 0] - c)
    return np.column_stack((xy, z))
