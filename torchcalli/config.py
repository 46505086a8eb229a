"""The main job's settings: :class:`AppConfig` and the parts every solve shares.

``conf/config.yaml`` is validated against :class:`AppConfig` when Hydra composes it
(the schemas of every job are in :mod:`torchcalli.jobs`); the same dataclasses, with
their defaults, configure the Python API without Hydra.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import torch
from omegaconf import MISSING, DictConfig, OmegaConf

from torchcalli.brush import DynamicBrushConfig, SimpleBrushConfig, brush_config
from torchcalli.canvas import Canvas
from torchcalli.checks import as_config, check_ranges
from torchcalli.errors import TorchcalliError
from torchcalli.lm import LMConfig
from torchcalli.render import SplatConfig
from torchcalli.robot.config import RobotConfig
from torchcalli.schedule import ScheduleConfig
from torchcalli.traj import INITS, MAX_ORDER, MIN_ORDER

__all__ = [
    "CanvasConfig",
    "DataConfig",
    "OptimizeConfig",
    "Sim2RealConfig",
    "SolveConfig",
    "AppConfig",
    "SimpleBrushConfig",
    "DynamicBrushConfig",
    "to_app_config",
    "resolve_device",
]


#: LM settings of the main job: float32 pixel costs settle well before LMConfig's
#: generic 1e-8 tolerances (docs/bench_optimize.md has the time they give).
CHARACTER_SOLVER = {"max_iters": 40, "cost_tol": 1e-4, "step_tol": 1e-4}
#: optimize.dtype: the solve's floating point type.
DTYPES = {"float32": torch.float32, "float64": torch.float64}


@dataclass
class CanvasConfig:
    """Character box and rasters."""

    size_mm: float = 120.0  # the paper's code: 0.12 m
    pixels: int = 128  # optimisation canvas (the paper's code)
    eval_pixels: int = 512  # evaluation and exported images

    def check(self) -> None:
        """A box of 1 mm (a single mark) to 1 m (a banner), rasters of 8 to 4096 px:
        a box of 1e-9 mm drew nothing and one of 1e9 mm left the page mid-solve."""
        pixels = (8, 4096, True, True, "px")
        check_ranges(
            "canvas",
            self,
            {"size_mm": (1.0, 1000.0, True, True, "mm"), "pixels": pixels, "eval_pixels": pixels},
            integers=("pixels", "eval_pixels"),
        )

    def canvas(self) -> Canvas:
        return self._raster("pixels")

    def eval_canvas(self) -> Canvas:
        return self._raster("eval_pixels")

    def _raster(self, key: str) -> Canvas:
        try:
            return Canvas(size_mm=float(self.size_mm), pixels=int(getattr(self, key)))
        except TorchcalliError as exc:  # name the setting the user wrote
            raise TorchcalliError(f"canvas.{key}: {exc}") from None


@dataclass
class DataConfig:
    """Where characters come from: auto, embedded, cache, or a path."""

    source: str = "auto"


@dataclass
class OptimizeConfig:
    """What is optimised and how the problems are set up (``optimize:``)."""

    enabled: bool = True  # False: write reference and initial images and trajectories only
    orders: list[int] = field(default_factory=lambda: list(range(MIN_ORDER, MAX_ORDER + 1)))
    # a stroke whose median turns by more than this (degrees) at a vertex is split there
    # into pieces, each its own CGL polynomial, joined at a shared node (hooks and corners
    # one polynomial of order <= 8 cannot follow); 180: never split
    split_angle: float = 45.0
    piece_orders: list[int] = field(default_factory=lambda: [3, 4, 5])  # of a split stroke
    # dense samples per stroke while optimising, and of the exported trajectory. The
    # splat ink of a stroke depends on how densely its marks lie, so the two are equal:
    # the paper's code optimised at 50 and drew at 200, and the 200 drew every stroke
    # wider than optimised (思 at 512 px: IoU 0.884 against 0.913 drawn at 50)
    samples: int = 80
    draw_samples: int = 80
    # where the nodes start: "median", at equal arc length along the stroke's median
    # and press depth z0 (this package's default, the better results); "w20", as the
    # authors' code (Wang et al. 2020) started them: at equal parameter time per
    # median segment and z = 5.625 mm (their 1.8 x 2.5 x 100 / 8 / 10000 m), z0 unused
    init: str = "median"
    # press depth of init=median, mm: this package's choice; the paper's text says only
    # "a fixed value", the authors' code used 5.625 mm (init=w20)
    z0: float = 2.25
    z_max: float = 12.0  # upper bound on node press depth, mm
    beta: float = 0.01  # lift-off weight on every node's z^2, per mm^2 (paper eq. (17))
    beta_end: float = 1.0  # extra weight on the last node's z^2: lift at the stroke's end
    # weight on every node's squared x, y distance from its start, per mm^2 (not the
    # paper's): holds the nodes of a piece lifted off the paper, which paint nothing
    tether: float = 1e-2
    dtype: str = "float32"  # float32 or float64
    # > canvas.pixels: solve again from the first solution on a canvas this fine (coarse
    # to fine: edges the 0.94 mm pixels of 128 px cannot place), where each stroke's
    # order is chosen (metrics' per-stroke pixel_error is then that canvas'); 0: one
    # resolution
    refine_pixels: int = 0
    # freshly dipped strokes are solved in one LM batch per node width (a stroke in
    # pieces has up to P N + 1 columns, the others Nmax + 1) instead of one batch
    # padded to the widest; false: one batch
    batch_by_width: bool = True
    # a problem that stops with iterations left at a cost above that of a lower order of
    # its stroke starts again, once, from that order's solution raised to its own order
    # (the same trajectory: order n holds every polynomial of a lower order); false: never
    restart_from_lower: bool = True

    def check(self) -> None:
        """Raise a one-line :class:`TorchcalliError` naming ``optimize.<field>``: NaN or
        inf weights made every problem a bad start, silently."""
        orders = (MIN_ORDER, MAX_ORDER, True, True, "(polynomial orders)")
        weight = (0.0, 1e3, True, True, "per mm^2")
        samples = (2, 10_000, True, True)
        check_ranges(
            "optimize",
            self,
            {
                "orders": orders,
                "split_angle": (0.0, 180.0, False, True, "degrees (180: never split)"),
                "piece_orders": orders,
                "samples": samples,
                "draw_samples": samples,
                "z_max": (0.0, 50.0, False, True, "mm (a brush's hair is a few cm)"),
                "z0": (0.0, lambda c: c.z_max, True, True, "mm (up to z_max)"),
                "beta": weight,
                "beta_end": weight,
                "tether": weight,
                "refine_pixels": (0, 1024, True, True, "px (0: one resolution)"),
            },
            integers=("orders", "piece_orders", "samples", "draw_samples", "refine_pixels"),
            lists={"orders": None, "piece_orders": None},
        )
        for name in ("orders", "piece_orders"):
            if len(set(getattr(self, name))) != len(getattr(self, name)):
                raise TorchcalliError(
                    f"optimize.{name} {list(getattr(self, name))} has repeated orders"
                )
        if self.init not in INITS:
            raise TorchcalliError(
                f"optimize.init must be one of {sorted(INITS)}, got {self.init!r}: median (the "
                "default) or w20 (the nodes as the authors' code placed them)"
            )
        if self.dtype not in DTYPES:
            raise TorchcalliError(
                f"optimize.dtype must be one of {sorted(DTYPES)}, got {self.dtype!r}"
            )


@dataclass
class Sim2RealConfig:
    """``sim2real:``: the world as a diagnosis found it, for the optimiser to plan for."""

    # effects.yaml of scripts/diagnose.py (DIR/diagnosis/effects.yaml); null: the model alone
    effects: str | None = None


@dataclass
class SolveConfig:
    """What every solve of a character is set up with: the main job's and the dataset's.

    ``brush`` is a config group (``brush=dynamic`` or ``brush=simple``); from
    Python it defaults to the dynamic brush.
    """

    device: str = "auto"  # auto, cpu, cuda, cuda:N
    seed: int = 0
    canvas: CanvasConfig = field(default_factory=CanvasConfig)
    data: DataConfig = field(default_factory=DataConfig)
    optimize: OptimizeConfig = field(default_factory=OptimizeConfig)
    schedule: ScheduleConfig = field(default_factory=ScheduleConfig)
    solver: LMConfig = field(default_factory=lambda: LMConfig(**CHARACTER_SOLVER))
    splat: SplatConfig = field(default_factory=SplatConfig)
    brush: Any = MISSING

    def __post_init__(self) -> None:
        self.brush = brush_config(self.brush)

    def check(self) -> None:
        """Every setting of a solve, before any work (one line naming the key)."""
        check_ranges("", self, {"seed": (0, 2**32 - 1, True, True)}, integers=("seed",))
        self.canvas.check()
        self.optimize.check()
        r = self.optimize.refine_pixels
        if r and not self.canvas.pixels < r:
            raise TorchcalliError(
                f"optimize.refine_pixels = {r}: use 0 (one resolution) or a canvas "
                f"finer than canvas.pixels = {self.canvas.pixels}, at most 1024"
            )
        self.schedule.check()
        self.solver.check("solver")
        self.splat.check()
        self.brush.check()


@dataclass
class AppConfig(SolveConfig):
    """Top level of ``conf/config.yaml``: the main job (``scripts/optimize.py``)."""

    char: str = "思"
    tensorboard: bool = True  # events under <run dir>/tensorboard
    robot: RobotConfig = field(default_factory=RobotConfig)
    sim2real: Sim2RealConfig = field(default_factory=Sim2RealConfig)

    def check(self) -> None:
        """Every setting of the main job, before any work (one line naming the key)."""
        super().check()
        self.robot.check()  # sim2real.effects: read and checked by optimize.setup


def to_app_config(cfg: Any = None) -> AppConfig:
    """An :class:`AppConfig` from None (defaults), itself, a dict or a Hydra config."""
    return as_config(AppConfig, cfg, "config", fill=_default_brush)


def _default_brush(merged: DictConfig) -> None:
    if OmegaConf.is_missing(merged, "brush"):  # a group given on the command line only
        merged.brush = OmegaConf.structured(DynamicBrushConfig)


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
