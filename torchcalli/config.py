"""Dataclass schemas of the Hydra configuration, registered in Hydra's ConfigStore.

``conf/config.yaml`` and the groups under ``conf/`` are validated against these
schemas when Hydra composes them, so a mistyped key or a wrong type fails at once.
The same dataclasses, with their defaults, configure the Python API without Hydra.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

from torchcalli.canvas import Canvas
from torchcalli.errors import TorchcalliError

__all__ = ["CanvasConfig", "DataConfig", "AppConfig", "resolve_device", "register_configs"]


@dataclass
class CanvasConfig:
    """Character box and rasters."""

    size_mm: float = 120.0  # the paper's code: 0.12 m
    pixels: int = 128  # optimisation canvas (the paper's code)
    eval_pixels: int = 512  # evaluation and exported images

    def canvas(self) -> Canvas:
        return Canvas(size_mm=float(self.size_mm), pixels=int(self.pixels))

    def eval_canvas(self) -> Canvas:
        return Canvas(size_mm=float(self.size_mm), pixels=int(self.eval_pixels))


@dataclass
class DataConfig:
    """Where characters come from: auto, embedded, cache, or a path."""

    source: str = "auto"


@dataclass
class AppConfig:
    """Top level of ``conf/config.yaml``."""

    char: str = "思"
    device: str = "auto"  # auto, cpu, cuda, cuda:N
    seed: int = 0
    canvas: CanvasConfig = field(default_factory=CanvasConfig)
    data: DataConfig = field(default_factory=DataConfig)


def resolve_device(name: str) -> torch.device:
    """``auto`` -> CUDA when available, else CPU; a missing device is a user error."""
    name = str(name).strip().lower()
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        device = torch.device(name)
    except RuntimeError:
        raise TorchcalliError(f"unknown device {name!r}: use auto, cpu or cuda") from None
    if device.type == "cuda":
        if not torch.cuda.is_available():
            raise TorchcalliError(
                f"device {name!r} is not available (no CUDA GPU visible): use device=cpu or auto"
            )
        if device.index is not None and device.index >= torch.cuda.device_count():
            raise TorchcalliError(
                f"device {name!r} is not available: {torch.cuda.device_count()} CUDA device(s)"
            )
    elif device.type != "cpu":
        raise TorchcalliError(f"unsupported device {name!r}: use auto, cpu or cuda")
    return device


def register_configs() -> None:
    """Store the schemas in Hydra's ConfigStore (idempotent)."""
    from hydra.core.config_store import ConfigStore

    cs = ConfigStore.instance()
    cs.store(name="config_schema", node=AppConfig)
