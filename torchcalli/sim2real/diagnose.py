"""The diagnosis of one written character: register, measure where, fit which, report how far.

``diagnose(result, app, observed)`` takes a run's result and configuration and
the observed ink of its writing (a scan read with
:func:`~torchcalli.sim2real.scan.load_scan`) and returns a :class:`Diagnosis`:
the contract of ``diagnosis.json`` (verdict, gap, effects, where, registration)
and the images of the report.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import cv2
import numpy as np
import torch
from torch import Tensor

from torchcalli.canvas import Canvas
from torchcalli.effects import CATALOG
from torchcalli.imaging import composite, gray_to_ink
from torchcalli.optimize import iou
from torchcalli.sim2real.fit import DiagnoseConfig, select_effects, stroke_regions
from torchcalli.sim2real.gap import gap as measure_gap
from torchcalli.sim2real.gap import width_response
from torchcalli.sim2real.model import Layout, Scene, check_dipped, render
from torchcalli.sim2real.registration import Registration, register
from torchcalli.sim2real.scan import resample, sample
from torchcalli.simulate import as_brush, simulate

__all__ = [
    "Diagnosis",
    "diagnose",
    "given_gap",
    "contrast",
    "simulated_ink",
    "significant",
    "SIGNIFICANT",
]


#: What ``diagnosis.json``'s ``where`` keeps of each stroke's gap.
WHERE = (
    "index",
    "iou",
    "missing_fraction",
    "extra_fraction",
    "parts",
    "contour_mm",
    "start_late_mm",
    "end_short_mm",
)


@dataclass(frozen=True, eq=False)
class Diagnosis:
    """The diagnosis of one character.

    Attributes:
        report: plain JSON, the ``diagnosis.json`` contract.
        simulated: (P, P) simulated ink on the evaluation raster.
        aligned: (P, P) the observed ink registered onto it.
        fitted: (H, W) the model with the chosen effects on the diagnosis raster
            (the simulation when none is chosen), and ``observed_small`` the
            observation there.
        gap: the full :func:`~torchcalli.sim2real.gap.gap` dict.
        effects: [(effect, values (k,))] chosen, for ``effects.yaml``.
        scene: the model on the diagnosis raster (for :mod:`~torchcalli.sim2real.shared`).
    """

    report: dict
    simulated: np.ndarray
    aligned: np.ndarray
    fitted: np.ndarray
    observed_small: np.ndarray
    gap: dict
    effects: list
    scene: Scene | None = None


def contrast(ink: np.ndarray, simulated: np.ndarray) -> np.ndarray:
    """Stretch observed ink so that its solid ink reads 1: a scan's black is rarely 0.

    The level of solid ink is the 90th percentile of the observation where the
    simulation is solid (ink > 0.9).
    """
    solid = ink[simulated > 0.9]
    level = float(np.percentile(solid, 90)) if solid.size >= 20 else 1.0
    return np.clip(ink / max(level, 0.2), 0.0, 1.0)


def simulated_ink(result, app) -> tuple[Tensor, np.ndarray]:
    """A run's simulation on its evaluation raster: (S, P, P) per stroke and (P, P) ink."""
    canvas = Canvas(size_mm=float(app.canvas.size_mm), pixels=int(app.canvas.eval_pixels))
    traj = result.trajectory.detach().cpu().double()
    with torch.no_grad():
        strokes = simulate(
            traj, as_brush(app.brush), canvas, splat=app.splat, schedule=result.schedule
        )
    return strokes, composite(strokes).numpy()


def diagnose(
    result,
    app,
    observed: np.ndarray,
    cfg: DiagnoseConfig | None = None,
    given: list | None = None,
) -> Diagnosis:
    """Diagnose the gap between a run's simulation and the observed writing.

    Args:
        result: the run's :class:`~torchcalli.optimize.Result`.
        app: its :class:`~torchcalli.config.AppConfig` (brush, canvas, splat).
        observed: (H, W) observed ink in [0, 1] (any resolution, the character box).
        cfg: diagnosis settings.
        given: [(effect, values (k,))] fitted elsewhere (``load_effects``), applied
            unchanged: the report's ``given_effects`` (see :func:`given_gap`).
    Returns:
        :class:`Diagnosis`.
    Raises:
        TorchcalliError: before any work, for a run whose schedule carries the brush
            between strokes (``schedule.dip_every`` not 1), which the model cannot follow.
    """
    check_dipped(result.schedule)
    cfg = DiagnoseConfig() if cfg is None else cfg
    cfg.check()
    t0 = time.perf_counter()
    size_mm = float(app.canvas.size_mm)
    brush = as_brush(app.brush)
    traj = result.trajectory.detach().cpu().double()
    schedule = result.schedule
    sim_strokes, simulated = simulated_ink(result, app)
    reg = register(observed, simulated, size_mm, character=result.char)
    registered = contrast(reg.aligned, simulated)
    moved = _registration_entry(observed, registered, simulated, reg)
    # a transform within what aligning differently written ink gives is not the page's:
    # the scan is taken as it lies, so that a shift of the writing itself stays in the gap
    aligned = registered if moved["significant"] else moved["raw"]
    gap = measure_gap(aligned, sim_strokes.numpy(), traj.numpy(), size_mm)
    t_where = time.perf_counter() - t0

    lift = app.robot.descent.touch_speed

    def on_raster(pixels: int) -> tuple[Scene, torch.Tensor, torch.Tensor]:
        # every sample of the run's trajectory: with fewer, the marks of a lighter press
        # no longer blend, and the fit makes up for the gaps with the effects' parameters
        canvas = Canvas(size_mm=size_mm, pixels=pixels)
        scene = Scene(traj, schedule, brush, canvas, app.splat, lift, app.robot)
        regions = stroke_regions(scene.identity_strokes, canvas, cfg.region_mm)
        return scene, torch.from_numpy(sample(aligned, pixels)), regions

    scene, small, regions = on_raster(int(cfg.pixels))
    given_effects = None if given is None else given_gap(scene, small, given)
    chosen = select_effects(
        scene,
        small,
        regions,
        gap["character"]["iou"],
        cfg,
        lambda: on_raster(min(2 * int(cfg.pixels), 1024)),
    )
    layout = Layout.of()
    theta = layout.column("identity").clone()
    effects = []
    if chosen["chosen"] is not None:
        for name, params in chosen["chosen"].params.items():
            values = torch.tensor([params[p.name] for p in CATALOG[name].params])
            theta[layout.slices[layout.index(name)]] = values
            effects.append((CATALOG[name], values))
    with torch.no_grad():
        fitted = render(scene, layout, theta[None])[0].numpy()
    verdict = dict(chosen["verdict"])
    if moved["significant"]:  # the page itself was off: registering it removed a gap
        if chosen["chosen"] is None:
            verdict = {"primary": "registration", "effects": ["registration"]}
        elif "registration" not in verdict["effects"]:
            verdict["effects"] = [*verdict["effects"], "registration"]
    report = {
        "char": result.char,
        "verdict": verdict,
        "gap": {
            "iou": gap["character"]["iou"],
            "pixel_error": gap["character"]["pixel_error"],
            "contour_mm": gap["character"]["contour_mm"],
            "missing_fraction": gap["character"]["missing_fraction"],
            "extra_fraction": gap["character"]["extra_fraction"],
            "ink_ratio": gap["character"]["observed_ink_mm2"]
            / max(gap["character"]["simulated_ink_mm2"], 1e-9),
            "width_response": width_response(gap["strokes"]),
        },
        "effects": [
            {
                "name": f.effects[0],
                "params": f.params[f.effects[0]],
                "gap_before": f.heldout_before,
                "gap_after": f.heldout_after,
                "heldout_shrink": f.shrink,
                "iou_after": f.iou_after,
            }
            for f in chosen["candidates"]
        ],
        "chosen": _set_dict(chosen["chosen"]),
        # what the effects explain even when it is short of a verdict (real scans)
        "reached": _set_dict(chosen["reached"]),
        # the two best single effects refitted on the finer raster when they scored close
        "close_call": None
        if chosen["close_call"] is None
        else [
            {"effects": f["effects"], "heldout_shrink": f["heldout_shrink"], "params": f["params"]}
            for f in chosen["close_call"]
        ],
        "held_out": chosen["held_out"],
        "given_effects": given_effects,
        "where": [
            {k: st[k] for k in WHERE}
            | {
                "width_ratio": st["width"]["ratio_mean"],
                "width": {k: st["width"][k] for k in ("simulated_mean_mm", "observed_mean_mm")},
            }
            for st in gap["strokes"]
        ],
        "registration": reg.to_dict() | {k: moved[k] for k in ("significant", "shrink")},
        "settings": {k: v for k, v in vars(cfg).items()},
        "time_s": {"where": t_where, "fit": chosen["time_s"], "total": time.perf_counter() - t0},
    }
    return Diagnosis(
        report=report,
        simulated=simulated,
        aligned=aligned,
        fitted=fitted,
        observed_small=small.numpy(),
        gap=gap,
        effects=effects,
        scene=scene,
    )


def _set_dict(fit) -> dict | None:
    """A set of effects' fit as diagnosis.json writes it (None: no set)."""
    if fit is None:
        return None
    return {
        "effects": list(fit.effects),
        "params": fit.params,
        "heldout_shrink": fit.shrink,
        "iou_after": fit.iou_after,
    }


def given_gap(scene: Scene, observed: Tensor, effects: list) -> dict:
    """The registered gap (summed squared ink error on the diagnosis raster) without and
    with effects fitted elsewhere, unchanged. A ``registration`` among them is not
    carried over: each scan is registered on its own."""
    layout = Layout.of()
    kept = [(e, v) for e, v in effects if e.name != "registration"]
    theta = layout.column("identity").clone()
    for effect, values in kept:
        theta[layout.slices[layout.index(effect.name)]] = values.to(theta)
    names = [e.name for e, _ in kept]
    both = torch.stack((layout.column("identity"), theta))
    with torch.no_grad():
        ink = render(scene, layout, both, torch.stack((layout.mask([]), layout.mask(names))))
    observed = observed.to(ink)
    before, after = (float(((im - observed) ** 2).sum()) for im in ink)
    return {
        "effects": [{"name": e.name, "params": e.describe(v.tolist())} for e, v in kept],
        "not_carried": [e.name for e, _ in effects if e.name == "registration"],
        "gap_before": before,
        "gap_after": after,
        "shrink": 1.0 - after / before if before > 0 else 0.0,
        "iou_before": float(iou(ink[0], observed)),
        "iou_after": float(iou(ink[1], observed)),
    }


#: A registration transform this large is an effect of its own: the page was off.
#: Smaller ones are within what the alignment of differently written ink gives: a
#: writing that lags shifts by a few tenths of a mm, and strokes 1 mm wider all round
#: register about 1 % larger on a 100 mm character.
SIGNIFICANT = {"shift_mm": 0.5, "rotation_deg": 0.5, "scale": 0.02}


def significant(reg: Registration) -> bool:
    """Whether a registration moves the page more than :data:`SIGNIFICANT`: the page was off."""
    return bool(
        float(np.hypot(*reg.shift_mm)) >= SIGNIFICANT["shift_mm"]
        or abs(reg.rotation_deg) >= SIGNIFICANT["rotation_deg"]
        or abs(reg.scale - 1.0) >= SIGNIFICANT["scale"]
    )


def _registration_entry(observed, aligned, simulated, reg) -> dict:
    """Whether the scan was significantly off the canvas, and the gap registering removed."""
    raw = contrast(resample(np.asarray(observed, dtype=np.float64), simulated.shape[0]), simulated)
    before = float(((raw - simulated) ** 2).sum())
    after = float(((aligned - simulated) ** 2).sum())
    return {
        "significant": significant(reg),
        "shrink": 1.0 - after / before if before else 0.0,
        "raw": raw,
    }


def observed_ink(scan: Tensor | np.ndarray) -> np.ndarray:
    """A uint8 gray scan (white paper, dark ink) as ink in [0, 1]."""
    return gray_to_ink(scan)


def stroke_references(ink: np.ndarray, character, canvas: Canvas, radius_mm: float = 4.0):
    """Split a whole character's ink into its strokes, by the glyph's stroke outlines.

    Args:
        ink: (P, P) ink of the character (a simulation), registered to the glyph.
        character: the :class:`~torchcalli.chars.Character`.
        canvas: the raster of ``ink``.
        radius_mm: ink farther than this from every stroke's outline is dropped.
    Returns:
        (S, P, P) float32: each ink pixel goes to the stroke whose outline is nearest.
    """
    masks = character.stroke_masks(canvas).numpy() > 0.5
    dist = np.stack(
        [cv2.distanceTransform((~m).astype(np.uint8), cv2.DIST_L2, 5) for m in masks]
    )  # (S, P, P) px to each stroke's outline
    nearest = dist.argmin(0)
    near = dist.min(0) * canvas.mm_per_px <= radius_mm
    out = np.stack([ink * ((nearest == s) & near) for s in range(len(masks))])
    return torch.from_numpy(out.astype(np.float32))


def recover_trajectory(character, simulated: np.ndarray, app, writer=None):
    """A trajectory that paints ``simulated`` (another simulation of the character) under
    this project's model: the optimiser aiming at its strokes.

    Args:
        character: the :class:`~torchcalli.chars.Character`.
        simulated: (H, W) ink of the other simulation (the character box's framing).
        app: the :class:`~torchcalli.config.AppConfig`.
    Returns:
        The :class:`~torchcalli.optimize.Result` and the registration of ``simulated``
        onto the glyph.
    """
    from torchcalli.optimize import optimize_loaded, setup

    su = setup(app)
    glyph = composite(character.stroke_masks(su.canvas)).numpy()
    small = resample(np.asarray(simulated, dtype=np.float64), su.canvas.pixels)
    reg = register(small, glyph, su.canvas.size_mm, character=character.char)
    refs = stroke_references(reg.aligned, character, su.canvas)
    return optimize_loaded([character], su, writer, references=[refs])[0], reg
