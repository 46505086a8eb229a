"""A validated configuration and what it builds: brush, canvas, device (:func:`setup`)."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from torchcalli import lm
from torchcalli.brush import build_brush
from torchcalli.canvas import Canvas
from torchcalli.chars import Character
from torchcalli.config import DTYPES, AppConfig, OptimizeConfig, resolve_device, to_app_config
from torchcalli.render import SplatConfig
from torchcalli.schedule import Schedule

__all__ = ["DTYPES", "Setup", "aimed_references", "schedule_of", "setup"]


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
    app.check()
    opt = app.optimize
    solver = app.solver
    device = resolve_device(app.device)
    canvas = app.canvas.canvas()
    torch.manual_seed(app.seed)
    brush, effects = build_brush(app.brush), ()
    if app.sim2real.effects:
        # plan for the world the diagnosis found: its effects wrap the brush, and the
        # image effects change the reference aimed at (torchcalli.effects)
        from torchcalli.effects import EffectBrush, load_effects

        effects = tuple(load_effects(app.sim2real.effects))
        plan = app.schedule
        brush = EffectBrush(
            brush,
            list(effects),
            plan.write_speed_mm_s,
            app.canvas.size_mm,
            app.robot.descent.touch_speed,
            app.robot,
            plan.write_acceleration_mm_s2,
        )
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
