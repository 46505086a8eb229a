"""A validated configuration and what it builds: brush, canvas, device (:func:`setup`)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from torchcalli import lm
from torchcalli.brush import build_brush
from torchcalli.canvas import Canvas
from torchcalli.chars import Character
from torchcalli.config import AppConfig, OptimizeConfig, resolve_device, to_app_config
from torchcalli.errors import TorchcalliError
from torchcalli.render import SplatConfig
from torchcalli.schedule import Schedule
from torchcalli.traj import INITS, MAX_ORDER, MIN_ORDER

__all__ = ["DTYPES", "Setup", "aimed_references", "schedule_of", "setup", "validate"]

DTYPES = {"float32": torch.float32, "float64": torch.float64}


def _check_orders(name: str, orders: list) -> None:
    if not orders:
        raise TorchcalliError(
            f"optimize.{name} is empty: give orders between 3 and 8, e.g. [3,4,5]"
        )
    bad = [n for n in orders if not isinstance(n, int) or not MIN_ORDER <= n <= MAX_ORDER]
    if bad:
        raise TorchcalliError(
            f"optimize.{name} {bad} out of range: polynomial orders are {MIN_ORDER} to {MAX_ORDER}"
        )
    if len(set(orders)) != len(orders):
        raise TorchcalliError(f"optimize.{name} {orders} has repeated orders")


def validate(opt: OptimizeConfig, solver: lm.LMConfig) -> None:
    _check_orders("orders", list(opt.orders))
    _check_orders("piece_orders", list(opt.piece_orders))
    angle = opt.split_angle
    if isinstance(angle, bool) or not isinstance(angle, (int, float)) or not 0 < angle <= 180:
        raise TorchcalliError(
            f"optimize.split_angle must be in (0, 180] degrees (180: never split), got {angle!r}"
        )
    for name in ("samples", "draw_samples"):
        if getattr(opt, name) < 2:
            raise TorchcalliError(f"optimize.{name} must be >= 2, got {getattr(opt, name)}")
    if not (math.isfinite(opt.z_max) and opt.z_max > 0):
        raise TorchcalliError(
            f"optimize.z_max must be > 0 mm (bounds are 0 <= z <= z_max), got {opt.z_max}"
        )
    if opt.init not in INITS:
        raise TorchcalliError(
            f"optimize.init must be one of {sorted(INITS)}, got {opt.init!r}: median (the "
            "default) or w20 (the nodes as the authors' code placed them)"
        )
    if not 0 <= opt.z0 <= opt.z_max:
        raise TorchcalliError(
            f"optimize.z0 = {opt.z0} mm is outside the bounds [0, z_max = {opt.z_max}] mm"
        )
    if opt.dtype not in DTYPES:
        raise TorchcalliError(f"optimize.dtype must be one of {sorted(DTYPES)}, got {opt.dtype!r}")
    if opt.beta < 0 or opt.beta_end < 0 or not opt.tether >= 0:
        raise TorchcalliError("optimize.beta, optimize.beta_end and optimize.tether must be >= 0")
    if isinstance(opt.refine_pixels, bool) or not isinstance(opt.refine_pixels, int):
        raise TorchcalliError(
            f"optimize.refine_pixels must be a whole number, got {opt.refine_pixels!r}"
        )


@dataclass(frozen=True)
class Setup:
    """A validated configuration and what it builds; from :func:`setup`."""

    app: AppConfig
    opt: OptimizeConfig
    solver: lm.LMConfig
    brush: object
    splat: SplatConfig
    canvas: Canvas
    device: torch.device
    effects: tuple = ()  # fitted sim-to-real effects [(effect, values)], in the brush


def setup(cfg) -> Setup:
    """Validate a configuration and build what it describes (brush, canvas, device)."""
    app = to_app_config(cfg)
    opt = app.optimize
    solver = app.solver
    validate(opt, solver)
    app.schedule.check()
    device = resolve_device(app.device)
    app.canvas.eval_canvas()  # checked now, not after the solve that would use it
    canvas = app.canvas.canvas()
    if opt.refine_pixels and not canvas.pixels < opt.refine_pixels <= 1024:
        raise TorchcalliError(
            f"optimize.refine_pixels = {opt.refine_pixels}: use 0 (one resolution) or a canvas "
            f"finer than canvas.pixels = {canvas.pixels}, at most 1024"
        )
    torch.manual_seed(app.seed)
    brush, effects = build_brush(app.brush), ()
    if app.sim2real.effects:
        # plan for the world the diagnosis found: its effects wrap the brush, and the
        # image effects change the reference aimed at (torchcalli.sim2real.catalog)
        from torchcalli.sim2real.catalog import EffectBrush, load_effects

        effects = tuple(load_effects(app.sim2real.effects))
        speed = app.schedule.write_speed_mm_s
        lift = app.robot.motion.approach_speed_mm_s
        brush = EffectBrush(brush, list(effects), speed, app.canvas.size_mm, lift, app.robot)
    return Setup(
        app=app,
        opt=opt,
        solver=solver,
        brush=brush,
        splat=app.splat,
        canvas=canvas,
        device=device,
        effects=effects,
    )


def aimed_references(references: Tensor, su: Setup, canvas: Canvas) -> Tensor:
    """The stroke images (S, H, W) to aim for: the references, or what the fitted
    image effects (ink spreading on the paper) turn into them."""
    for effect, values in su.effects:
        references = effect.compensate_reference(references, values, canvas.mm_per_px)
    return references


def schedule_of(character: Character, su: Setup) -> Schedule:
    """The writing schedule of a character under a :func:`setup`."""
    return Schedule.build(len(character), su.app.schedule)
