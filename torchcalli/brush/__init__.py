"""Virtual brushes: commanded handle positions -> brush states -> one mark per sample.

``build_brush(cfg)`` makes the brush a config describes; both brushes offer
``footprints(points, init_state=None) -> (Footprint, states)`` and
``initial_state(points)``.
"""

from __future__ import annotations

from dataclasses import fields
from typing import Any

from omegaconf import DictConfig, OmegaConf

from torchcalli.brush.calibration import Calibration, fit_brush, load_measurements
from torchcalli.brush.config import M_TO_MM, DynamicBrushConfig, SimpleBrushConfig
from torchcalli.brush.dynamic import DynamicBrush, teardrop_footprint
from torchcalli.brush.simple import STATE_SIZE, SimpleBrush
from torchcalli.errors import TorchcalliError

__all__ = [
    "Calibration",
    "M_TO_MM",
    "STATE_SIZE",
    "DynamicBrush",
    "DynamicBrushConfig",
    "SimpleBrush",
    "SimpleBrushConfig",
    "build_brush",
    "fit_brush",
    "load_measurements",
    "teardrop_footprint",
]

_KINDS = {"simple": (SimpleBrushConfig, SimpleBrush), "dynamic": (DynamicBrushConfig, DynamicBrush)}


def _as_dict(cfg: Any) -> dict:
    if isinstance(cfg, DictConfig):
        return dict(OmegaConf.to_container(cfg, resolve=True))
    if isinstance(cfg, dict):
        return dict(cfg)
    raise TorchcalliError(
        f"brush config must be a SimpleBrushConfig, DynamicBrushConfig or a mapping "
        f"with 'kind', got {type(cfg).__name__}"
    )


def build_brush(cfg: Any) -> SimpleBrush | DynamicBrush:
    """The brush a config describes.

    Args:
        cfg: a SimpleBrushConfig or DynamicBrushConfig, or an OmegaConf DictConfig
            or dict with ``kind`` ("simple" or "dynamic") and that dataclass's keys
            (keys starting with "_", such as Hydra's ``_target_``, are ignored).
    Returns:
        SimpleBrush or DynamicBrush.
    """
    if isinstance(cfg, SimpleBrushConfig):
        return SimpleBrush(cfg)
    if isinstance(cfg, DynamicBrushConfig):
        return DynamicBrush(cfg)
    values = {k: v for k, v in _as_dict(cfg).items() if not str(k).startswith("_")}
    kind = values.get("kind")
    if kind not in _KINDS:
        raise TorchcalliError(f"unknown brush kind {kind!r}: use one of {sorted(_KINDS)}")
    schema, brush = _KINDS[kind]
    known = {f.name for f in fields(schema)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise TorchcalliError(
            f"unknown {kind} brush setting(s) {unknown}: known are {sorted(known)}"
        )
    return brush(schema(**values))
