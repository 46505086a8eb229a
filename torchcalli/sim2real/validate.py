"""Blind validation of the diagnosis, on the writing twin and on families of effect forms.

Each trial draws a character (outside the ones the diagnosis was tuned on) and a
world: one effect of the twin (or none, or the bristle brush, which the catalog
does not model), or one form of an effect family written apart from both the
twin and the catalog (:mod:`torchcalli.sim2real.families`), at a random
strength. It writes the optimised character in that world, diagnoses the scan
without reading the world's truth, and, when the verdict names effects the
optimiser can plan for, optimises again with them (``sim2real.effects``), writes
that plan in the same world and compares both writings with the reference glyph.
"""

from __future__ import annotations

import math
import statistics
import time
from dataclasses import dataclass, field

import numpy as np
import torch

from torchcalli.canvas import Canvas
from torchcalli.chars import embedded_characters, load_character
from torchcalli.checks import check_ranges
from torchcalli.config import AppConfig, CanvasConfig, OptimizeConfig
from torchcalli.errors import TorchcalliError
from torchcalli.imaging import composite
from torchcalli.lm import LMConfig
from torchcalli.optimize import iou, optimize_loaded, setup
from torchcalli.sim2real import families
from torchcalli.sim2real.diagnose import diagnose, observed_ink
from torchcalli.sim2real.fit import NONE, UNEXPLAINED, DiagnoseConfig
from torchcalli.sim2real.registration import register
from torchcalli.simulate import as_brush
from torchcalli.traj import MAX_ORDER, MIN_ORDER
from torchcalli.twin import TwinConfig, write_twin

__all__ = ["EXPECTED", "SOURCES", "TUNED", "ValidateConfig", "draw_world", "summarise", "trial"]

#: The twin's effects and the catalog effects that explain each (None: outside it):
#: either lag names the arm's.
EXPECTED = {
    "arm": ("tracking_lag", "path_lag"),
    "placement": ("height_offset",),
    "ink": ("ink_depletion",),
    "paper": ("paper_bleed",),
    "scan": ("registration",),
    "none": (NONE,),
    "bristles": None,
}
#: Characters the diagnosis' settings were looked at on: never drawn.
TUNED = "思我永三一二大"
#: A verdict naming a catalog effect that shrinks the held-out gap this much is confident.
CONFIDENT = 0.5
#: Where a trial's world comes from.
SOURCES = ("twin", "families", "both")
#: The families in the order trials take them.
FAMILY_ORDER = tuple(families.FAMILIES)


@dataclass
class ValidateConfig:
    """``scripts/validate_sim2real.py``."""

    trials: int = 30
    seed: int = 0
    chars: str = ""  # empty: the embedded characters of at most max_strokes, minus TUNED
    max_strokes: int = 10
    effects: list[str] = field(default_factory=lambda: list(EXPECTED))
    source: str = "twin"  # twin, families, or both (trials of each)
    forms: list[str] = field(default_factory=lambda: list(families.FORMS))
    diagnose: DiagnoseConfig = field(default_factory=DiagnoseConfig)
    # the optimiser's settings for each trial: fewer orders and iterations than the
    # main job, the same model
    orders: list[int] = field(default_factory=lambda: [4, 6])
    max_iters: int = 20

    def check(self) -> None:
        """Raise a one-line :class:`TorchcalliError` naming ``validate.<field>``."""
        check_ranges(
            "validate",
            self,
            {
                "trials": (1, 10_000, True, True),
                "seed": (0, 2**32 - 1, True, True),
                "max_strokes": (1, 64, True, True),
                "orders": (MIN_ORDER, MAX_ORDER, True, True, "(polynomial orders)"),
                "max_iters": (1, 1000, True, True),
            },
            integers=("trials", "seed", "max_strokes", "orders", "max_iters"),
            lists={"orders": None},
        )
        unknown = sorted(set(self.effects) - set(EXPECTED))
        if unknown:
            raise TorchcalliError(
                f"unknown twin effect {unknown[0]!r}: use some of {', '.join(EXPECTED)}"
            )
        if self.source not in SOURCES:
            raise TorchcalliError(
                f"validate.source must be one of {', '.join(SOURCES)}, got {self.source!r}"
            )
        unknown = sorted(set(self.forms) - set(families.FORMS))
        if unknown:
            raise TorchcalliError(
                f"unknown effect form {unknown[0]!r}: use some of {', '.join(families.FORMS)}"
            )
        if not self.forms:
            raise TorchcalliError("validate.forms is empty: give at least one effect form")
        self.diagnose.check("validate.diagnose")


def draw_world(effect: str, rng: np.random.Generator) -> tuple[TwinConfig, dict]:
    """The twin with one effect at a random strength, and that strength."""
    world = TwinConfig(name=effect)

    def sign() -> float:
        return float(rng.choice([-1.0, 1.0]))

    if effect == "arm":
        world.arm.enabled = True
        soft = float(rng.uniform(0.3, 1.0))
        world.arm.position_gain = [g * soft for g in world.arm.position_gain]
        world.arm.velocity_gain = [g * math.sqrt(soft) for g in world.arm.velocity_gain]
        world.arm.velocity_feedforward = float(rng.uniform(0.0, 0.3))
        world.arm.max_tracking_error_mm = 40.0
        strength = {"gain_scale": soft, "velocity_feedforward": world.arm.velocity_feedforward}
    elif effect == "placement":
        world.placement.enabled = True
        world.placement.height_mm = sign() * float(rng.uniform(0.4, 1.2))
        world.placement.tilt_deg = [float(v) for v in rng.uniform(-0.3, 0.3, 2)]
        strength = {
            "height_mm": world.placement.height_mm,
            "tilt_deg": world.placement.tilt_deg,
        }
    elif effect == "ink":
        world.ink.enabled = True
        world.ink.capacity_mm2 = float(rng.uniform(120.0, 400.0))
        strength = {"capacity_mm2": world.ink.capacity_mm2}
    elif effect == "paper":
        world.paper.enabled = True
        world.paper.wicking_mm_per_sqrt_s = float(rng.uniform(1.5, 4.0))
        world.paper.carried = float(rng.uniform(0.5, 0.9))
        world.paper.max_spread_mm = 2.5
        strength = {
            "wicking_mm_per_sqrt_s": world.paper.wicking_mm_per_sqrt_s,
            "carried": world.paper.carried,
        }
    elif effect == "scan":
        world.scan.enabled = True
        world.scan.shift_mm = [sign() * float(rng.uniform(0.6, 2.0)) for _ in range(2)]
        world.scan.rotation_deg = sign() * float(rng.uniform(0.8, 2.0))
        world.scan.scale = 1.0 + sign() * float(rng.uniform(0.01, 0.02))
        strength = {
            "shift_mm": world.scan.shift_mm,
            "rotation_deg": world.scan.rotation_deg,
            "scale": world.scan.scale,
        }
    elif effect == "none":  # a clean scan: only the sensor's noise and the optics
        world.scan.enabled = True
        world.scan.shift_mm, world.scan.rotation_deg, world.scan.scale = [0.0, 0.0], 0.0, 1.0
        strength = {}
    elif effect == "bristles":
        world.bristles.enabled = True
        world.bristles.friction = float(rng.uniform(0.5, 0.9))
        world.bristles.stiffness_ratio = float(rng.uniform(0.4, 0.6))
        strength = {"friction": world.bristles.friction}
    else:
        raise TorchcalliError(f"unknown twin effect {effect!r}")
    return world, strength


def _app(cfg: ValidateConfig, effects: str | None = None) -> AppConfig:
    app = AppConfig(
        tensorboard=False,
        device="cpu",
        canvas=CanvasConfig(),
        optimize=OptimizeConfig(orders=list(cfg.orders)),
        solver=LMConfig(max_iters=cfg.max_iters, cost_tol=1e-4, step_tol=1e-4),
    )
    app.sim2real.effects = effects
    return app


def _reference_iou(scan, character, app: AppConfig) -> float:
    """IoU of a scan (uint8, or a twin scan) with the reference glyph after registering
    it (512 px)."""
    canvas = Canvas(size_mm=app.canvas.size_mm, pixels=app.canvas.eval_pixels)
    glyph = composite(character.stroke_masks(canvas)).numpy()
    scan = getattr(scan, "observed", scan)
    reg = register(observed_ink(scan), glyph, canvas.size_mm, min_iou=0.1)
    return float(iou(torch.from_numpy(reg.aligned), torch.from_numpy(glyph)))


def _family_world(result, app: AppConfig) -> families.World:
    canvas = Canvas(size_mm=app.canvas.size_mm, pixels=app.canvas.eval_pixels)
    return families.World(
        result.trajectory.detach().cpu().double(),
        result.schedule,
        as_brush(app.brush),
        canvas,
        app.splat,
        app.robot.descent.touch_speed,
    )


def _draw_form(index: int, cfg: ValidateConfig, rng: np.random.Generator) -> str:
    """The form of trial ``index``: the families in turn, a form of it at random."""
    present = [f for f in FAMILY_ORDER if any(families.FORMS[n].family == f for n in cfg.forms)]
    family = present[index % len(present)]
    return str(rng.choice([n for n in cfg.forms if families.FORMS[n].family == family]))


def trial(index: int, cfg: ValidateConfig, pool: list[str], tmp_dir, source: str = "twin") -> dict:
    """One blind trial of a world from ``source`` (twin or families); returns its row."""
    rng = np.random.default_rng([cfg.seed, index] + ([1] if source == "families" else []))
    if source == "twin":
        effect = cfg.effects[index % len(cfg.effects)]
        char = str(rng.choice(pool))
        world, strength = draw_world(effect, rng)
        expected = EXPECTED[effect]
    else:
        effect = _draw_form(index, cfg, rng)
        char = str(rng.choice(pool))
        strength = families.FORMS[effect].strength(rng)
        expected = families.FAMILIES[families.FORMS[effect].family]
    expected = None if expected is None else list(expected)
    character = load_character(char)
    t0 = time.perf_counter()
    app = _app(cfg)
    result = optimize_loaded([character], setup(app))[0]

    def write(res):
        if source == "twin":
            return write_twin(res, world, app, seed=index)
        return families.write(effect, _family_world(res, app), strength, seed=index)

    scan = write(result)
    row = {"trial": index, "source": source, "char": char, "effect": effect}
    row["strength"] = strength
    row["expected"] = expected
    try:
        d = diagnose(result, app, observed_ink(getattr(scan, "observed", scan)), cfg.diagnose)
    except TorchcalliError as exc:  # e.g. registration failed: a verdict of its own
        row.update(primary="error", effects=[], shrink=None, error=str(exc))
        row["time_s"] = time.perf_counter() - t0
        return row
    verdict = d.report["verdict"]
    chosen = d.report["chosen"]
    row.update(
        primary=verdict["primary"],
        effects=verdict["effects"],
        shrink=None if chosen is None else chosen["heldout_shrink"],
        params=None if chosen is None else chosen["params"],
        iou_registered=d.report["gap"]["iou"],
        registration=d.report["registration"],
    )
    # an effect that would not change the plan (a scan's registration, a bleed that
    # leaves the contours where they are on the optimiser's canvas) is not re-planned
    mm_per_px = app.canvas.size_mm / app.canvas.pixels
    plans = [e.plans(v, mm_per_px) for e, v in d.effects]
    plannable = [ev for ev, p in zip(d.effects, plans, strict=True) if p]
    row["unplanned"] = [e.name for (e, _), p in zip(d.effects, plans, strict=True) if not p]
    if plannable:
        from torchcalli.effects import save_effects

        path = tmp_dir / f"effects-{index}.yaml"
        path.write_text(save_effects(plannable), encoding="utf-8")
        adapted_app = _app(cfg, str(path))
        adapted = optimize_loaded([character], setup(adapted_app))[0]
        rescan = write(adapted)
        row["iou_reference"] = {
            "unadapted": _reference_iou(scan, character, app),
            "adapted": _reference_iou(rescan, character, app),
        }
    row["time_s"] = time.perf_counter() - t0
    return row


def summarise(rows: list[dict]) -> dict:
    """Confusion matrix, accuracy, misattribution, shrink and re-planning figures."""
    labels = sorted({r["primary"] for r in rows})
    worlds = list(dict.fromkeys([*EXPECTED, *families.FORMS]))
    confusion = {
        e: {lab: sum(1 for r in rows if r["effect"] == e and r["primary"] == lab) for lab in labels}
        for e in worlds
        if any(r["effect"] == e for r in rows)
    }
    covered = [r for r in rows if r["expected"] not in (None, [NONE])]
    correct = [r for r in covered if r["primary"] in r["expected"]]
    outside = [r for r in rows if r["expected"] is None]
    confident = [
        r
        for r in outside
        if r["primary"] not in (NONE, UNEXPLAINED, "error") and (r["shrink"] or 0) >= CONFIDENT
    ]
    nones = [r for r in rows if r["expected"] == [NONE]]
    shrinks = [r["shrink"] for r in correct if r["shrink"] is not None]
    replanned = [r for r in rows if "iou_reference" in r]
    closer = [
        r for r in replanned if r["iou_reference"]["adapted"] > r["iou_reference"]["unadapted"]
    ]
    return {
        "trials": len(rows),
        "confusion": confusion,
        "accuracy_covered": len(correct) / len(covered) if covered else None,
        "covered": len(covered),
        "none_correct": sum(r["primary"] == NONE for r in nones) / len(nones) if nones else None,
        "confident_misattribution_outside": len(confident) / len(outside) if outside else None,
        "outside": len(outside),
        "median_shrink_correct": statistics.median(shrinks) if shrinks else None,
        "replanned": len(replanned),
        # verdicts whose effects would not change the plan: nothing to re-plan
        "nothing_to_plan": sum(1 for r in rows if r.get("effects") and "iou_reference" not in r),
        "replanned_closer": len(closer) / len(replanned) if replanned else None,
        "time_s": sum(r["time_s"] for r in rows),
    }


def pool_of(cfg: ValidateConfig) -> list[str]:
    """The characters trials draw from."""
    chars = list(cfg.chars) if cfg.chars else embedded_characters()
    pool = [c for c in chars if c not in TUNED]
    if not cfg.chars:
        pool = [c for c in pool if len(load_character(c)) <= cfg.max_strokes]
    if not pool:
        raise TorchcalliError("no character to draw from: chars are all among those tuned on")
    return pool
