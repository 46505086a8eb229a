"""Virtual brushes: commanded handle positions -> brush states -> one mark per sample.

``build_brush(cfg)`` makes the brush a config describes. Every brush follows
:class:`Brush`. A new brush is one module: its config dataclass (with ``kind``
and ``check()``), its brush class, and ``add_brush(kind, Config, Brush)``
at import; ``conf/brush/<kind>.yaml`` (``defaults: [<kind>_schema]``) makes it
a Hydra option.
"""

from __future__ import annotations

from dataclasses import fields
from typing import Any, Protocol

from omegaconf import MISSING, DictConfig, OmegaConf
from torch import Tensor

from torchcalli.brush.calibration import Calibration, fit_brush, load_measurements
from torchcalli.brush.config import M_TO_MM, DynamicBrushConfig, SimpleBrushConfig
from torchcalli.brush.dynamic import DynamicBrush, teardrop_footprint
from torchcalli.brush.simple import STATE_SIZE, SimpleBrush
from torchcalli.checks import as_config
from torchcalli.errors import TorchcalliError

__all__ = [
    "BRUSHES",
    "Brush",
    "Calibration",
    "M_TO_MM",
    "STATE_SIZE",
    "DynamicBrush",
    "DynamicBrushConfig",
    "SimpleBrush",
    "SimpleBrushConfig",
    "brush_config",
    "build_brush",
    "fit_brush",
    "add_brush",
    "load_measurements",
    "teardrop_footprint",
]


class Brush(Protocol):
    """What the simulator, the objective and its fast Jacobian need of a brush."""

    kind: str

    def initial_state(self, points: Tensor) -> Tensor:
        """(N, 7) state of a freshly dipped brush at the first of (N, M, 3) points."""

    def footprints(self, points: Tensor, init_state: Tensor | None = None):
        """(N, M, 3) mm commanded points -> (Footprint of M marks, (N, M, 7) states)."""

    # Optional: footprint_tangents(points, tangents (T, N, M, 3), init_state) -> (marks,
    # their tangents with a leading T), the marks' forward derivative written out, which
    # render_jacobian then takes instead of torch.func.jvp through footprints
    # (DynamicBrush has one).


#: kind -> (config dataclass, brush class): the one registry of brushes.
BRUSHES: dict[str, tuple[type, type]] = {}


def add_brush(kind: str, config: type, brush: type) -> None:
    """Make ``kind`` a brush: ``build_brush``, the configs and Hydra's ``brush=`` know it."""
    BRUSHES[kind] = (config, brush)


add_brush("simple", SimpleBrushConfig, SimpleBrush)
add_brush("dynamic", DynamicBrushConfig, DynamicBrush)


def brush_config(brush: Any = None):
    """A registered brush config dataclass from itself, a kind, a mapping (a Hydra
    config, a result file's dict) or None (the dynamic brush's defaults)."""
    if brush is None or brush is MISSING or brush == MISSING:
        return DynamicBrushConfig()
    if isinstance(brush, tuple(config for config, _ in BRUSHES.values())):
        return brush
    if isinstance(brush, DictConfig):
        brush = OmegaConf.to_container(brush, resolve=True)
    if isinstance(brush, str):
        brush = {"kind": brush}
    if not isinstance(brush, dict) or brush.get("kind") not in BRUSHES:
        kind = brush.get("kind") if isinstance(brush, dict) else brush
        use = " or ".join(f"brush={k}" for k in sorted(BRUSHES))
        raise TorchcalliError(f"unknown brush {kind!r}: use {use}")
    return as_config(BRUSHES[brush["kind"]][0], brush, "brush config")


def _as_dict(cfg: Any) -> dict:
    if isinstance(cfg, DictConfig):
        return dict(OmegaConf.to_container(cfg, resolve=True))
    if isinstance(cfg, dict):
        return dict(cfg)
    names = ", ".join(config.__name__ for config, _ in BRUSHES.values())
    raise TorchcalliError(
        f"brush config must be a {names} or a mapping with 'kind', got {type(cfg).__name__}"
    )


def build_brush(cfg: Any) -> Brush:
    """The brush a config describes.

    Args:
        cfg: a registered config dataclass (SimpleBrushConfig, DynamicBrushConfig),
            or an OmegaConf DictConfig or dict with ``kind`` and that dataclass's
            keys (keys starting with "_", such as Hydra's ``_target_``, are ignored).
    Returns:
        The brush of that kind.
    """
    for config, brush in BRUSHES.values():
        if isinstance(cfg, config):
            return brush(cfg)
    values = {k: v for k, v in _as_dict(cfg).items() if not str(k).startswith("_")}
    kind = values.get("kind")
    if kind not in BRUSHES:
        raise TorchcalliError(f"unknown brush kind {kind!r}: use one of {sorted(BRUSHES)}")
    schema, brush = BRUSHES[kind]
    known = {f.name for f in fields(schema)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise TorchcalliError(
            f"unknown {kind} brush setting(s) {unknown}: known are {sorted(known)}"
        )
    return brush(schema(**values))
