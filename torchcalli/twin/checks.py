"""Range checks of the twin's effect settings: one rule, one message for every effect.

Each effect lists its numeric settings with their bounds; :func:`check_ranges`
refuses a setting that is not a finite number (an integer where asked) or lies
outside its bounds, in one line naming ``twin.<effect>.<setting>``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from torchcalli.errors import TorchcalliError

__all__ = ["Range", "check_enabled", "check_ranges"]

#: (lower, upper, lower included, upper included[, unit]); a bound may be a function
#: of the config (a range that depends on another setting).
Range = tuple

INTEGER = (int, np.integer)
NUMBER = (int, float, np.integer, np.floating)


def check_enabled(effect: str, cfg: Any) -> None:
    """``cfg.enabled`` must be true or false."""
    if not isinstance(cfg.enabled, bool | np.bool_):
        raise TorchcalliError(f"twin.{effect}.enabled = {cfg.enabled!r}: use true or false")


def check_ranges(
    effect: str, cfg: Any, ranges: Mapping[str, Range], integers: tuple[str, ...] = ()
) -> None:
    """Every setting named in ``ranges`` a finite number within its bounds, else a
    one-line :class:`TorchcalliError`: ``twin.<effect>.<name> = <value> is out of
    range: use [lo, hi]`` (round brackets where a bound is excluded), or
    ``twin.<effect>.<name> = <value>: use a finite number in [lo, hi]``."""
    for name, bounds in ranges.items():
        lo, hi, lo_in, hi_in = bounds[:4]
        unit = f" {bounds[4]}" if len(bounds) > 4 else ""
        lo, hi = (b(cfg) if callable(b) else b for b in (lo, hi))
        allowed = f"{'[' if lo_in else '('}{lo:g}, {hi:g}{']' if hi_in else ')'}{unit}"
        v = getattr(cfg, name)
        integer = name in integers
        ok = isinstance(v, INTEGER if integer else NUMBER) and not isinstance(v, bool)
        if not (ok and math.isfinite(v)):
            kind = "an integer" if integer else "a finite number"
            raise TorchcalliError(f"twin.{effect}.{name} = {v!r}: use {kind} in {allowed}")
        if not ((v >= lo if lo_in else v > lo) and (v <= hi if hi_in else v < hi)):
            raise TorchcalliError(f"twin.{effect}.{name} = {v!r} is out of range: use {allowed}")
