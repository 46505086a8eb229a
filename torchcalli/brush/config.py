"""Brush settings: plain dataclasses usable as Hydra structured configs.

Units: z (press depth) in mm, every length in mm, polynomial coefficients
highest power first mapping z in mm to mm. ``conf/brush/simple.yaml`` and
``conf/brush/dynamic.yaml`` hold the same keys with the same defaults.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from torchcalli.errors import TorchcalliError

__all__ = ["SimpleBrushConfig", "DynamicBrushConfig", "M_TO_MM", "polynomial_coeffs"]

#: Metres to millimetres: the paper's fits take and give metres.
M_TO_MM = 1000.0

# Least-squares fit of the authors' brush measurements (the `#` rows removed), the
# constants of their code; rounded they are the README's fit in metres:
# Width 1.1903 z - 3.2e-4, Drag 0.6645 z + 1.03e-3, Offset -33.56 z^2 + 0.7308 z - 2.1e-4.
# A coefficient c of z^p becomes c * 1000^(1 - p) with z and the result in mm.
_WIDTH_MM = [1.19034619, -0.320286161]
_DRAG_MM = [0.66453417, 1.03169]
_OFFSET_MM = [-0.0335623343, 0.730804484, -0.211326069]


def _finite(name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise TorchcalliError(f"brush {name} must be a finite number, got {value!r}")
    return float(value)


def _non_negative(name: str, value: object) -> float:
    v = _finite(name, value)
    if v < 0:
        raise TorchcalliError(f"brush {name} must be >= 0, got {v}")
    return v


def _positive(name: str, value: object) -> float:
    v = _finite(name, value)
    if v <= 0:
        raise TorchcalliError(f"brush {name} must be > 0, got {v}")
    return v


def polynomial_coeffs(name: str, coeffs: object) -> tuple[float, ...]:
    """Finite polynomial coefficients (highest power first) as floats, or a user error."""
    if isinstance(coeffs, (str, bytes)) or not hasattr(coeffs, "__iter__"):
        raise TorchcalliError(
            f"brush {name} must be a list of polynomial coefficients, got {coeffs!r}"
        )
    out = tuple(_finite(f"{name} coefficient", c) for c in coeffs)
    if not out:
        raise TorchcalliError(f"brush {name} needs at least one polynomial coefficient")
    return out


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
        """Raise :class:`TorchcalliError` for an impossible setting."""
        if self.kind != "simple":
            raise TorchcalliError(f"SimpleBrushConfig kind must be 'simple', got {self.kind!r}")
        _non_negative("radius_slope", self.radius_slope)
        _finite("radius_intercept", self.radius_intercept)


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
        """Raise :class:`TorchcalliError` for an impossible setting."""
        if self.kind != "dynamic":
            raise TorchcalliError(f"DynamicBrushConfig kind must be 'dynamic', got {self.kind!r}")
        polynomial_coeffs("width", self.width)
        polynomial_coeffs("drag", self.drag)
        polynomial_coeffs("offset", self.offset)
        _non_negative("offset_scale", self.offset_scale)
        _positive("offset_z_max", self.offset_z_max)
        for name in ("inertia_width", "inertia_drag"):
            k = _non_negative(name, getattr(self, name))
            if k >= 1:
                raise TorchcalliError(f"brush {name} must be in [0, 1), got {k}")
        _non_negative("root_ratio", self.root_ratio)
        _positive("direction_eps", self.direction_eps)
        _non_negative("initial_direction_mm", self.initial_direction_mm)
