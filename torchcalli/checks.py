"""Range checks of every job's settings: one rule, one message for every setting.

Each config dataclass lists its numeric settings with their bounds, and its
``check()`` hands them to :func:`check_ranges`, which refuses a setting that is
not a finite number (an integer where asked), or lies outside its bounds, in one
line naming the key as the user writes it (``optimize.beta``, ``twin.ink.dry_below``).
The scripts call ``check()`` before any work, so NaN, inf and absurd sizes never
reach the solver, the simulation or a file.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from torchcalli.errors import TorchcalliError, first_line

__all__ = ["Range", "as_config", "check_enabled", "check_ranges", "is_number"]

#: (lower, upper, lower included, upper included[, unit]); a bound may be a function
#: of the config (a range that depends on another setting).
Range = tuple

INTEGER = (int, np.integer)
NUMBER = (int, float, np.integer, np.floating)


def is_number(v: object, integer: bool = False) -> bool:
    """A finite int or float (an int where ``integer``), never a bool or a string."""
    ok = isinstance(v, INTEGER if integer else NUMBER) and not isinstance(v, bool | np.bool_)
    return ok and (isinstance(v, INTEGER) or math.isfinite(v))  # a huge int: no float


def check_enabled(prefix: str, cfg: Any, names: tuple[str, ...] = ("enabled",)) -> None:
    """Each switch in ``names`` (``cfg.enabled``) must be true or false."""
    for name in names:
        v = getattr(cfg, name)
        if not isinstance(v, bool | np.bool_):
            raise TorchcalliError(f"{prefix}.{name} = {v!r}: use true or false")


def check_ranges(
    prefix: str,
    cfg: Any,
    ranges: Mapping[str, Range],
    integers: tuple[str, ...] = (),
    lists: Mapping[str, int | None] | None = None,
    optional: tuple[str, ...] = (),
) -> None:
    """Every setting named in ``ranges`` a finite number within its bounds, else a
    one-line :class:`TorchcalliError`: ``<prefix>.<name> = <value> is out of range:
    use [lo, hi]`` (round brackets where a bound is excluded), or ``<prefix>.<name> =
    <value>: use a finite number in [lo, hi]``.

    ``lists`` names settings that are lists of numbers, each within the bounds, with
    the count they must have (None: one or more); ``optional`` those that may be None.
    """
    lists = lists or {}
    for name, bounds in ranges.items():
        lo, hi, lo_in, hi_in = bounds[:4]
        unit = f" {bounds[4]}" if len(bounds) > 4 else ""
        lo, hi = (b(cfg) if callable(b) else b for b in (lo, hi))
        allowed = f"{'[' if lo_in else '('}{lo:g}, {hi:g}{']' if hi_in else ')'}{unit}"
        v = getattr(cfg, name)
        if v is None and name in optional:
            continue
        integer = name in integers
        kind = "an integer" if integer else "a finite number"
        key = f"{prefix}.{name}" if prefix else name
        if name in lists:
            n = lists[name]
            # an OmegaConf ListConfig is a Sequence too
            seq = isinstance(v, Sequence | np.ndarray) and not isinstance(v, str | bytes)
            values = list(v) if seq else []
            count = f"{n}" if n else "one or more"
            if not values or (n and len(values) != n):
                raise TorchcalliError(
                    f"{key} = {_show(v)}: use a list of {count} numbers in {allowed}"
                )
        else:
            values = [v]
        for x in values:
            if not is_number(x, integer):
                what = f"every value {kind}" if name in lists else kind
                raise TorchcalliError(f"{key} = {_show(v)}: use {what} in {allowed}")
            if not ((x >= lo if lo_in else x > lo) and (x <= hi if hi_in else x < hi)):
                each = "each value in " if name in lists else ""
                raise TorchcalliError(f"{key} = {_show(v)} is out of range: use {each}{allowed}")


def _show(v: object) -> str:
    """A value as the user wrote it: a list as a list, not an OmegaConf node."""
    if isinstance(v, Sequence | np.ndarray) and not isinstance(v, str | bytes):
        return repr(list(v))
    return repr(v)


def as_config(cls: type, cfg: Any, what: str, fill: Any = None) -> Any:
    """A ``cls`` dataclass from None (its defaults), itself, a dict or a Hydra node.

    Missing keys take their defaults; an unknown key or a wrong type is one
    :class:`TorchcalliError`, ``bad <what>: ...``. ``fill(merged)``, when given, sets
    what a mapping may leave out before the dataclass is built (a config group).
    """
    if cfg is None:
        return cls()
    if isinstance(cfg, cls):
        return cfg
    from omegaconf import DictConfig, OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    if not isinstance(cfg, (dict, DictConfig)):
        raise TorchcalliError(
            f"{what} must be a {cls.__name__}, a dict or a DictConfig, got {type(cfg).__name__}"
        )
    try:
        merged = OmegaConf.merge(OmegaConf.structured(cls), cfg)
        if fill is not None:
            fill(merged)
        return OmegaConf.to_object(merged)
    except OmegaConfBaseException as exc:
        raise TorchcalliError(f"bad {what}: {first_line(exc)}") from None
