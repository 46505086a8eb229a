"""Brush calibration: fit Width, Drag and Offset to measured marks.

Paper section IV-B, System Identification.

The measurement table has one row per mark pressed at depth z: z in metres and
width, drag, offset in mm (the authors' brush_measurements.tsv). The paper fits
Width and Drag by straight lines and Offset by a parabola, in metres; the
DynamicBrushConfig wants the same polynomials with z and the result in mm.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from torchcalli.brush.config import M_TO_MM, MAX_MARK_MM, DynamicBrushConfig
from torchcalli.errors import TorchcalliError

__all__ = ["Calibration", "load_measurements", "fit_brush", "metres_to_mm"]

#: Deepest press a table may hold, m (a brush's hairs are a few cm long).
MAX_DEPTH_M = 0.05
#: Polynomial degrees of the paper's fit: Width, Drag (lines), Offset (parabola).
DEGREES = {"width": 1, "drag": 1, "offset": 2}


def load_measurements(path: str | os.PathLike) -> np.ndarray:
    """Read a measurement table.

    Whitespace-separated columns: z (m), width, drag, offset (mm). Empty lines and
    lines starting with ``#`` are skipped.

    Args:
        path: the table file.
    Returns:
        (R, 4) float64 rows, R >= 1.
    """
    path = Path(path)
    if not path.is_file():
        raise TorchcalliError(f"measurement file not found: {path}")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise TorchcalliError(f"cannot read measurement file {path}: {exc}") from None
    rows = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        cells = line.split()
        try:
            values = [float(c) for c in cells]
        except ValueError:
            values = []
        if len(values) != 4 or not all(math.isfinite(v) for v in values):
            raise TorchcalliError(
                f"{path}:{lineno}: expected 4 numbers (z m, width mm, drag mm, offset mm), "
                f"got {line!r}"
            )
        rows.append(values)
    if not rows:
        raise TorchcalliError(f"no measurements in {path}: every line is empty or a # comment")
    return np.asarray(rows, dtype=np.float64)


def metres_to_mm(coeffs_m: tuple[float, ...]) -> tuple[float, ...]:
    """Polynomial coefficients (highest power first) from z m -> m to z mm -> mm.

    A coefficient c of z^p becomes c * 1000^(1 - p).
    """
    deg = len(coeffs_m) - 1
    return tuple(float(c) * M_TO_MM ** (1 - (deg - i)) for i, c in enumerate(coeffs_m))


@dataclass(frozen=True)
class Calibration:
    """A least-squares fit of the brush functions.

    Attributes:
        rows: number R of measurements fitted.
        width_m, drag_m, offset_m: coefficients, highest power first, z in metres
            to metres (the paper's units).
        width, drag, offset: the same polynomials, z in mm to mm (the config's units).
        rms_width, rms_drag, rms_offset: root-mean-square residuals of the fits, mm.
    """

    rows: int
    width_m: tuple[float, ...]
    drag_m: tuple[float, ...]
    offset_m: tuple[float, ...]
    width: tuple[float, ...]
    drag: tuple[float, ...]
    offset: tuple[float, ...]
    rms_width: float
    rms_drag: float
    rms_offset: float

    def to_config(self, base: DynamicBrushConfig | None = None) -> DynamicBrushConfig:
        """A DynamicBrushConfig with these polynomials, the rest from ``base`` (or defaults)."""
        base = DynamicBrushConfig() if base is None else base
        return replace(base, width=list(self.width), drag=list(self.drag), offset=list(self.offset))

    def summary(self) -> str:
        """Coefficients in both units and the residuals, one quantity per line."""
        lines = [f"fitted {self.rows} measurements (highest power first)"]
        for name in DEGREES:
            metres = ", ".join(f"{c:.6g}" for c in getattr(self, f"{name}_m"))
            mm = ", ".join(f"{c:.6g}" for c in getattr(self, name))
            rms = getattr(self, f"rms_{name}")
            lines.append(
                f"{name:>6}: [{metres}] (z m -> m)   [{mm}] (z mm -> mm)   rms {rms:.3f} mm"
            )
        return "\n".join(lines)


def fit_brush(table: np.ndarray) -> Calibration:
    """Fit Width, Drag (degree 1) and Offset (degree 2) by least squares.

    Args:
        table: (R, 4) rows of z (m), width, drag, offset (mm); needs 3 distinct z.
    Returns:
        The Calibration, coefficients in metres and in mm, with RMS residuals.
    """
    table = np.asarray(table, dtype=np.float64)
    if table.ndim != 2 or table.shape[1] != 4:
        raise TorchcalliError(f"measurement table must have shape (R, 4), got {table.shape}")
    if not np.isfinite(table).all():
        raise TorchcalliError("measurement table contains NaN or infinite values")
    z_m = table[:, 0]
    if np.abs(z_m).max() > MAX_DEPTH_M:
        raise TorchcalliError(
            f"measurement depths reach {np.abs(z_m).max():g}: z is in metres "
            f"(2 mm is 0.002), at most {MAX_DEPTH_M:g} m"
        )
    for col, name in ((1, "width"), (2, "drag")):
        if (table[:, col] < 0).any():
            row = int(np.flatnonzero(table[:, col] < 0)[0]) + 1
            raise TorchcalliError(
                f"measurement row {row}: {name} {table[row - 1, col]:g} mm is negative; "
                "widths and drags are sizes of the mark"
            )
    huge = np.argwhere(np.abs(table[:, 1:]) > MAX_MARK_MM)
    if huge.size:  # 1e300 fitted a brush that overflowed the solve
        row, col = huge[0]
        raise TorchcalliError(
            f"measurement row {row + 1}: {list(DEGREES)[col]} {table[row, col + 1]:g} mm is "
            f"beyond {MAX_MARK_MM:g} mm, no brush's mark: the columns are mm"
        )
    if np.unique(z_m).size < 3:
        raise TorchcalliError(
            f"fitting the Offset parabola needs measurements at 3 or more depths, "
            f"got {np.unique(z_m).size}"
        )
    fits: dict[str, tuple[float, ...]] = {}
    for col, (name, deg) in enumerate(DEGREES.items(), start=1):
        # the paper fits in metres: z m -> value m
        fits[f"{name}_m"] = tuple(float(c) for c in np.polyfit(z_m, table[:, col] / M_TO_MM, deg))
        fits[name] = metres_to_mm(fits[f"{name}_m"])
        resid = table[:, col] - np.polyval(fits[name], z_m * M_TO_MM)
        fits[f"rms_{name}"] = float(np.sqrt(np.mean(resid**2)))
    if not fits["width"][0] > 0:
        raise TorchcalliError(
            f"the fitted Width falls with press depth (slope {fits['width'][0]:g} mm/mm): "
            "a brush pressed deeper makes wider marks; check the table's columns"
        )
    calibration = Calibration(rows=int(table.shape[0]), **fits)
    try:  # the brush it writes must pass the checks brush=calibrated will meet
        calibration.to_config().check()
    except TorchcalliError as exc:
        raise TorchcalliError(f"the fitted brush is refused: {exc}") from None
    return calibration
