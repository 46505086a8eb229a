"""The model with candidate effects: a batch of hypotheses, each writing the whole character.

Every (hypothesis, fold) problem has its own values of all catalog parameters,
laid out side by side in one vector ``theta`` (B, P) (:class:`Layout`); the
parameters of effects a hypothesis does not include sit at their identity and
are held there by the solver, so one forward pass serves every hypothesis:

    theta (B, P) -> per stroke: points effects -> brush -> footprint effects
        -> rasteriser -> strokes composited -> image effects -> ink (B, H, W)
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, replace

import torch
from torch import Tensor

from torchcalli.canvas import Canvas
from torchcalli.effects import CATALOG, Effect, Marks, Written
from torchcalli.errors import TorchcalliError
from torchcalli.footprint import Footprint
from torchcalli.imaging import composite
from torchcalli.render import (
    SplatConfig,
    Splats,
    as_splat_config,
    footprint_splats,
    rasterize,
    render_footprint,
)
from torchcalli.robot.config import RobotConfig
from torchcalli.schedule import Schedule
from torchcalli.simulate import simulate

__all__ = ["Layout", "Scene", "check_dipped", "render"]

_FIELDS = ("root", "direction", "width", "length")
#: Density scale of the faint drawing that weighs lightness (a mark's peak density
#: is about 1e5, so its faint density stays far below 1).
FAINT = 1e-12


def check_dipped(schedule: Schedule) -> None:
    """Refuse, in one line, a schedule that carries the brush from stroke to stroke: the
    model writes every stroke from a freshly dipped brush (carried ink 0)."""
    carried = [s + 1 for s, dipped in enumerate(schedule.dipped) if not dipped]
    if carried:
        strokes = ", ".join(map(str, carried[:5])) + (", ..." if len(carried) > 5 else "")
        which = f"strokes {strokes} carry" if len(carried) > 1 else f"stroke {strokes} carries"
        raise TorchcalliError(
            f"{which} the brush of the stroke before "
            "(schedule.dip_every is 0 or above 1), and the diagnosis model dips before "
            "every stroke: optimise the character again with schedule.dip_every=1 to "
            "diagnose it"
        )


@dataclass(frozen=True)
class Layout:
    """Where each catalog effect's parameters sit in ``theta``."""

    effects: tuple[Effect, ...]
    slices: tuple[slice, ...]

    @classmethod
    def of(cls, names=None) -> Layout:
        names = list(CATALOG) if names is None else list(names)
        effects, slices, at = [], [], 0
        for name in names:
            effect = CATALOG[name]
            effects.append(effect)
            slices.append(slice(at, at + len(effect.params)))
            at += len(effect.params)
        return cls(tuple(effects), tuple(slices))

    @property
    def size(self) -> int:
        return self.slices[-1].stop if self.slices else 0

    def index(self, name: str) -> int:
        return [e.name for e in self.effects].index(name)

    def column(self, attr: str) -> Tensor:
        """(P,) float64 of a Param attribute (identity, start, lower, upper, scale)."""
        return torch.tensor(
            [getattr(p, attr) for e in self.effects for p in e.params], dtype=torch.float64
        )

    def mask(self, names) -> Tensor:
        """(P,) bool: the parameters of the named effects."""
        out = torch.zeros(self.size, dtype=torch.bool)
        for name in names:
            out[self.slices[self.index(name)]] = True
        return out

    def values(self, theta: Tensor, name: str) -> Tensor:
        """(..., k) the named effect's columns."""
        return theta[..., self.slices[self.index(name)]]


@dataclass(frozen=True)
class Scene:
    """What the model writes and how, for the diagnosis.

    Attributes:
        trajectory: (S, M, 3) mm, the commanded dense trajectory.
        schedule: dips and writing speed.
        brush: the run's brush object.
        canvas: the diagnosis raster.
        splat: rasteriser settings.
        lift_speed_mm_s: the program's approach speed, onto the paper and off it.
        robot: the workcell that writes (None: the default Panda).
    """

    trajectory: Tensor
    schedule: Schedule
    brush: object
    canvas: Canvas
    splat: SplatConfig | None = None
    lift_speed_mm_s: float = 10.0
    robot: RobotConfig | None = None

    @functools.cached_property
    def identity_marks(self) -> Footprint:
        """The model's marks of every stroke, (S, M) fields."""
        with torch.no_grad():
            return self.brush.footprints(self.trajectory)[0]

    @functools.cached_property
    def identity_strokes(self) -> Tensor:
        """(S, H, W) the model's stroke images, no effect."""
        with torch.no_grad():
            return simulate(
                self.trajectory, self.brush, self.canvas, splat=self.splat, schedule=self.schedule
            )


def render(
    scene: Scene,
    layout: Layout,
    theta: Tensor,
    active: Tensor | None = None,
    strokes: Tensor | None = None,
) -> Tensor:
    """The character as each problem's effects write it.

    Only what a problem's active effects change is recomputed: a problem without
    points effects reuses the model's marks, one without points or footprint
    effects the model's stroke images (cached on the scene).

    Args:
        scene: the trajectory and the model.
        layout: the parameter layout of ``theta``.
        theta: (B, P) parameter values.
        active: (B, P) bool, the parameters each problem varies (None: all).
        strokes: (B, S) bool, the strokes each problem writes (None: all).
    Returns:
        (B, H, W) ink in [0, 1].
    """
    b, s = theta.shape[0], scene.trajectory.shape[0]
    active = torch.ones_like(theta, dtype=torch.bool) if active is None else active
    strokes = torch.ones(b, s, dtype=torch.bool) if strokes is None else strokes
    stage = {
        name: torch.stack(
            [
                active[:, sl].any(1)
                for e, sl in zip(layout.effects, layout.slices, strict=True)
                if e.stage == name
            ]
            or [torch.zeros(b, dtype=torch.bool)]
        ).any(0)
        for name in ("points", "footprint")
    }
    redo = (stage["points"] | stage["footprint"]).tolist()
    images = scene.identity_strokes.to(theta)[None].expand(b, -1, -1, -1)
    rows = [i for i in range(b) if redo[i]]
    if rows:
        idx = torch.tensor(rows)
        pairs = strokes[idx].nonzero()  # (n, 2): (row among idx, stroke)
        drawn = _strokes(
            scene, layout, theta[idx[pairs[:, 0]]], pairs[:, 1], stage["points"][idx[pairs[:, 0]]]
        )
        fresh = torch.zeros(len(rows), s, *scene.canvas.shape, dtype=theta.dtype)
        fresh = fresh.index_put((pairs[:, 0], pairs[:, 1]), drawn)
        images = torch.cat(
            [fresh[rows.index(i)][None] if redo[i] else images[i][None] for i in range(b)]
        )
    keep = strokes.to(theta)[:, :, None, None]
    ink = composite(images * keep, dim=1)  # the drawn strokes only
    for effect, sl in zip(layout.effects, layout.slices, strict=True):
        if effect.stage == "image":
            ink = effect.image(ink, theta[:, sl], scene.canvas.mm_per_px)
    return ink


def _strokes(scene: Scene, layout: Layout, theta: Tensor, stroke: Tensor, moved: Tensor) -> Tensor:
    """(n, H, W) images of strokes ``stroke`` (n,) with parameters theta (n, P)."""
    check_dipped(scene.schedule)
    points = scene.trajectory.to(theta)[stroke]  # (n, M, 3)
    written = Written(
        scene.schedule.write_speed_mm_s,
        torch.zeros(len(stroke), dtype=theta.dtype),  # every stroke freshly dipped: above
        scene.canvas.size_mm,
        scene.lift_speed_mm_s,
        scene.robot,
        scene.schedule.write_acceleration_mm_s2,
    )
    for effect, sl in zip(layout.effects, layout.slices, strict=True):
        if effect.stage == "points":
            points = effect.points(points, theta[:, sl], written)
    cached = scene.identity_marks  # the model's own marks, where the path is the model's
    fields = [getattr(cached, k)[stroke].to(theta) for k in _FIELDS]
    if bool(moved.any()):
        fresh, _ = scene.brush.footprints(points[moved])
        for i, k in enumerate(_FIELDS):
            fields[i] = fields[i].index_put((moved.nonzero().flatten(),), getattr(fresh, k))
    fp = Footprint(cached.shape, *fields)
    for effect, sl in zip(layout.effects, layout.slices, strict=True):
        if effect.stage == "footprint":
            fp = effect.footprint(fp, points, theta[:, sl], written)
    # one stroke's rows at a time: the rasteriser sizes every window by the batch's
    # largest mark, and a stroke's marks are alike
    order = torch.argsort(stroke, stable=True)
    light = fp.lightness if isinstance(fp, Marks) else None
    images = []
    for rows in order.split(torch.bincount(stroke[order]).tolist()):
        if len(rows):
            marks = Footprint(fp.shape, *(getattr(fp, k)[rows] for k in _FIELDS))
            image = render_footprint(marks, scene.canvas, scene.splat)
            if light is not None:
                image = image * _lightness(marks, light[rows], scene.canvas, scene.splat)
            images.append(image)
    return torch.cat(images)[torch.argsort(order)]


def _lightness(marks: Footprint, lightness: Tensor, canvas: Canvas, splat) -> Tensor:
    """(n, H, W) the lightness of marks (n, M) at each pixel: the marks' lightness
    weighted by their ink density there. The marks are drawn a second time, faint
    enough (their density times FAINT) that Beer-Lambert stays linear, and once
    more with each density times its mark's lightness."""
    cfg = as_splat_config(splat)
    faint = replace(cfg, cutoff=cfg.cutoff * FAINT)  # the same windows
    splats = footprint_splats(marks, cfg)
    per_mark = splats.amplitude.shape[1] // marks.width.shape[1]
    weight = lightness.repeat_interleave(per_mark, dim=1)

    def density(scale: Tensor) -> Tensor:
        amp = splats.amplitude * FAINT * scale
        ink = rasterize(Splats(splats.means, splats.axis, splats.sigma, amp), canvas, faint)
        return -torch.log1p(-ink)

    total = density(torch.ones_like(weight))
    return torch.where(total > 0, density(weight) / total.clamp_min(1e-300), 1.0)
