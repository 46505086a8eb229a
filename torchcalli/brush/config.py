"""Brush settings: plain dataclasses usable as Hydra structured configs.

Units: z (press depth) in mm, every length in mm, polynomial coefficients
highest power first mapping z in mm to mm. ``conf/brush/simple.yaml`` and
``conf/brush/dynamic.yaml`` hold the same keys with the same defaults.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from torchcalli.checks import check_ranges
from torchcalli.errors import TorchcalliError

__all__ = ["MAX_MARK_MM", "M_TO_MM", "PRESS_MM", "DynamicBrushConfig", "SimpleBrushConfig"]

#: Metres to millimetres: the paper's fits take and give metres.
M_TO_MM = 1000.0

# Least-squares fit of the authors' brush measurements (the `#` rows removed), the
# constants of their code; rounded they are the README's fit in metres:
# Width 1.1903 z - 3.2e-4, Drag 0.6645 z + 1.03e-3, Offset -33.56 z^2 + 0.7308 z - 2.1e-4.
# A coefficient c of z^p becomes c * 1000^(1 - p) with z and the result in mm.
_WIDTH_MM = [1.19034619, -0.320286161]
_DRAG_MM = [0.66453417, 1.03169]
_OFFSET_MM = [-0.0335623343, 0.730804484, -0.211326069]


#: The press depths a character is written at, mm: a light 1 mm touch to the 12 mm of
#: optimize.z_max's default. The brush's marks must exist there and stay smaller than
#: MAX_MARK_MM (a brush mark wider than a tenth of a metre is no brush's).
PRESS_MM = (1.0, 12.0)
MAX_MARK_MM = 100.0


def _check_press_range(key: str, coeffs: list[float], lo: float, scale: float = 1.0) -> None:
    """``scale * poly(coeffs)(z)`` within (lo, MAX_MARK_MM] mm at every 0.5 mm of PRESS_MM."""
    z = np.arange(PRESS_MM[0], PRESS_MM[1] + 0.25, 0.5)
    values = scale * np.polyval(np.asarray(coeffs, dtype=np.float64), z)
    bad = np.flatnonzero(~((values > lo) & (values <= MAX_MARK_MM)))
    if bad.size:
        k = bad[0]
        raise TorchcalliError(
            f"{key} = {list(coeffs)!r} gives {values[k]:.4g} mm at a press of {z[k]:g} mm: "
            f"use one in ({lo:g}, {MAX_MARK_MM:g}] mm over presses of "
            f"{PRESS_MM[0]:g} to {PRESS_MM[1]:g} mm"
        )


@dataclass
class SimpleBrushConfig:
    """Disc brush (Kwok et al.; paper section IV-A): radius proportional to z.

    Attributes:
        kind: ``"simple"``.
        radius_slope: mm of radius per mm of press depth. Default: half the slope
            of the calibrated Width(z) (1.1903 / 2), since the disc's diameter is
            the mark's width.
        radius_intercept: mm added to the radius. 0 gives the paper's "radius
            proportional to z"; the authors' code drew a disc of diameter Width(z),
            i.e. radius_intercept = -0.160 mm.
    """

    kind: str = "simple"
    radius_slope: float = _WIDTH_MM[0] / 2.0
    radius_intercept: float = 0.0

    def check(self) -> None:
        """Raise a one-line :class:`TorchcalliError` naming ``brush.<field>``; the disc
        (diameter 2 radius) must mark over the press range :data:`PRESS_MM`."""
        if self.kind != "simple":
            raise TorchcalliError(f"SimpleBrushConfig kind must be 'simple', got {self.kind!r}")
        check_ranges(
            "brush",
            self,
            {
                "radius_slope": (0.0, 10.0, True, True, "mm/mm"),
                "radius_intercept": (-MAX_MARK_MM, MAX_MARK_MM, True, True, "mm"),
            },
        )
        line = [self.radius_slope, self.radius_intercept]
        _check_press_range("brush radius (radius_slope z + radius_intercept)", line, 0.0, 2.0)


@dataclass
class DynamicBrushConfig:
    """Dynamic brush (paper section IV-B, eqs. (1)-(9)).

    Attributes:
        kind: ``"dynamic"``.
        width: Width(z) coefficients, highest power first, z mm -> mm.
        drag: Drag(z) coefficients, z mm -> mm.
        offset: Offset(z) coefficients before ``offset_scale``, z mm -> mm.
        offset_scale: factor on Offset(z) (the authors' kScaleOffset = 0.5).
        offset_z_max: mm, end of the Offset fit's range (the authors' code: 0.030 m);
            deeper presses use Offset(offset_z_max).
        inertia_width: K_w of paper eq. (6) in [0, 1) (the paper's text: 0.02; the
            authors' code: 0).
        inertia_drag: K_d of paper eq. (7) in [0, 1).
        root_ratio: where friction holds the brush, as a fraction of the drag beyond
            the root. 0 is the paper's eq. (1): the mark's root itself. The
            authors' code held the point offset + 0.333 drag from the handle
            (centerRootRatio = 0.333).
        direction_eps: mm, how far behind the held point the brush's direction is
            anchored; keeps the direction (and its gradient) finite when the handle
            does not move, and biases a turn by at most this much.
        initial_direction_mm: mm the handle must travel from the stroke's first
            sample before that displacement sets the freshly dipped brush's direction.
    """

    kind: str = "dynamic"
    width: list[float] = field(default_factory=lambda: list(_WIDTH_MM))
    drag: list[float] = field(default_factory=lambda: list(_DRAG_MM))
    offset: list[float] = field(default_factory=lambda: list(_OFFSET_MM))
    offset_scale: float = 0.5
    offset_z_max: float = 30.0
    inertia_width: float = 0.02
    inertia_drag: float = 0.02
    root_ratio: float = 0.0
    direction_eps: float = 1e-3
    initial_direction_mm: float = 1.0

    def check(self) -> None:
        """Raise a one-line :class:`TorchcalliError` naming ``brush.<field>``: each a
        finite number in its range, Width(z) a mark over the press range
        :data:`PRESS_MM` (a width of 1e300 overflowed the solve, one below 0 painted
        nothing), Drag(z) and Offset(z) within +-MAX_MARK_MM there."""
        if self.kind != "dynamic":
            raise TorchcalliError(f"DynamicBrushConfig kind must be 'dynamic', got {self.kind!r}")
        poly = (-1e3, 1e3, True, True, "(coefficients, highest power first)")
        check_ranges(
            "brush",
            self,
            {
                "width": poly,
                "drag": poly,
                "offset": poly,
                "offset_scale": (0.0, 10.0, True, True),
                "offset_z_max": (0.0, 50.0, False, True, "mm"),
                "inertia_width": (0.0, 1.0, True, False),
                "inertia_drag": (0.0, 1.0, True, False),
                "root_ratio": (0.0, 10.0, True, True),
                "direction_eps": (0.0, 1.0, False, True, "mm"),
                "initial_direction_mm": (0.0, MAX_MARK_MM, True, True, "mm"),
            },
            lists={"width": None, "drag": None, "offset": None},
        )
        _check_press_range("brush.width", self.width, 0.0)
        _check_press_range("brush.drag", self.drag, -MAX_MARK_MM)
        _check_press_range("brush.offset", self.offset, -MAX_MARK_MM, self.offset_scale)
