"""The catalog of candidate unmodelled effects: each a differentiable augmentation of the model.

An effect acts at one stage of the model's writing of a character:

    points (what the brush handle does) -> brush -> footprints (the marks)
        -> rasteriser -> ink image

``points`` effects change the executed handle path (``tracking_lag``,
``height_offset``), ``footprint`` effects the marks (``width_scale``,
``ink_depletion``, ``brush_response``, ``touch_down``, ``lift``, ``mark_shift``) and
``image`` effects the ink on the page or its scan (``paper_bleed``, ``registration``). Each
has a few parameters with an identity value (no effect), a value to start a fit
from and box bounds. A new effect is one new module here that subclasses
:class:`Effect` and calls :func:`catalogued`; the diagnosis fits every catalogued
effect and :class:`EffectBrush` plugs the fitted ones into the optimiser.

Parameters arrive batched: ``theta`` (N, k), one row per stroke problem (N = B S
in the diagnosis, where every (hypothesis, fold) problem has its own values).
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import torch
from torch import Tensor

from torchcalli.checks import is_number
from torchcalli.errors import TorchcalliError, first_line
from torchcalli.footprint import Footprint
from torchcalli.robot.config import RobotConfig
from torchcalli.schedule import sample_times

__all__ = [
    "CATALOG",
    "STAGES",
    "Effect",
    "EffectBrush",
    "Marks",
    "Param",
    "Written",
    "fitted_effects",
    "get",
    "load_effects",
    "catalogued",
    "save_effects",
]

STAGES = ("points", "footprint", "image")


@dataclass(frozen=True)
class Param:
    """One parameter of an effect.

    Attributes:
        name: as written in ``diagnosis.json`` and ``effects.yaml``.
        identity: the value at which the effect does nothing.
        start: where a fit starts (not the identity where the gradient vanishes there).
        lower, upper: box bounds.
        scale: a typical size of the parameter, for the fit's weak prior.
        unit: for reports.
    """

    name: str
    identity: float
    start: float
    lower: float
    upper: float
    scale: float
    unit: str = ""


@dataclass(frozen=True)
class Marks(Footprint):
    """Marks whose ink may be lighter than solid, for effects that thin the ink.

    Attributes:
        lightness: (N, M) the ink of each mark as a share of solid (None: solid).
            Only the diagnosis model draws it; the optimiser's brush cannot make up
            for it.
    """

    lightness: Tensor | None = None


@dataclass(frozen=True)
class Written:
    """What the stroke problems know about their strokes, for effects that need it.

    Attributes:
        speed_mm_s: the schedule's writing speed (sample times: :meth:`times`).
        carried_mm2: (N,) mm^2 of paper inked since the last dip before each stroke
            (0 for a freshly dipped stroke).
        size_mm: side of the character box.
        lift_speed_mm_s: how fast the program lowers the brush onto a stroke's first
            sample and lifts it after the last (the robot's approach speed).
        robot: the workcell that writes (None: the default Panda), for effects of the arm.
        acceleration_mm_s2: the schedule's acceleration cap on the tip while writing
            (None: the constant speed throughout).
    """

    speed_mm_s: float
    carried_mm2: Tensor
    size_mm: float
    lift_speed_mm_s: float = 10.0
    robot: RobotConfig | None = None
    acceleration_mm_s2: float | None = None

    def times(self, points: Tensor) -> Tensor:
        """(N, M) s, the sample times of strokes (N, M, 3) mm, as the schedule gives them."""
        return sample_times(points, self.speed_mm_s, self.acceleration_mm_s2)


class Effect:
    """One candidate effect. Subclasses set ``name``, ``stage``, ``params``, ``doc``
    and override the hook of their stage; ``restarts`` are other starts of the fit
    (``{parameter: value}``), for effects whose fit has more than one basin."""

    name: ClassVar[str]
    stage: ClassVar[str]
    params: ClassVar[tuple[Param, ...]]
    doc: ClassVar[str] = ""
    restarts: ClassVar[tuple[dict, ...]] = ()

    def points(self, points: Tensor, theta: Tensor, written: Written) -> Tensor:
        """(N, M, 3) mm handle path -> the executed one; theta (N, k)."""
        raise NotImplementedError

    def footprint(self, fp: Footprint, points: Tensor, theta: Tensor, written: Written):
        """Marks (N, M) fields -> the marks laid; points (N, M, 3) mm; theta (N, k)."""
        raise NotImplementedError

    def image(self, ink: Tensor, theta: Tensor, mm_per_px: float) -> Tensor:
        """(B, H, W) character ink -> the observed; theta (B, k)."""
        raise NotImplementedError

    def spent(self, fp: Footprint, points: Tensor, theta: Tensor, written: Written):
        """(N, M) mm^2 of the brush's load used by each sample since the dip
        (``written.carried_mm2`` included), carried into a stroke not dipped; None: the
        effect carries nothing from stroke to stroke (the default)."""
        return None

    def prepare(self, robot: RobotConfig | None) -> None:
        """Compute once what the effect needs of the workcell ``robot``, before it runs
        (inside the optimiser's ``jvp`` it cannot build models); default: nothing."""

    def compensate_reference(self, reference: Tensor, values: Tensor, mm_per_px: float) -> Tensor:
        """The reference (S, H, W) the optimiser should aim for so that, once the
        effect acts, the ink matches the original; default: unchanged."""
        return reference

    def plans(self, values: Tensor, mm_per_px: float) -> bool:
        """Whether the optimiser plans differently for the effect at ``values`` on a
        canvas of ``mm_per_px``: effects of the path and the brush always, effects of
        the image when they change the reference aimed at (default: not)."""
        return self.stage != "image"

    @property
    def identity(self) -> Tensor:
        return torch.tensor([p.identity for p in self.params], dtype=torch.float64)

    def describe(self, values) -> dict:
        return {p.name: float(v) for p, v in zip(self.params, values, strict=True)}


#: name -> effect, in registration order (the modules of this package).
CATALOG: dict[str, Effect] = {}

_MODULES = (
    "tracking_lag",
    "path_lag",
    "height_offset",
    "ink_depletion",
    "paper_bleed",
    "width_scale",
    "registration",
    "brush_response",
    "touch_down",
    "lift",
    "mark_shift",
)


def catalogued(effect_cls: type[Effect]) -> type[Effect]:
    """Class decorator: put an effect into the catalog."""
    effect = effect_cls()
    if effect.stage not in STAGES:
        raise TypeError(f"effect {effect.name}: stage must be one of {STAGES}")
    CATALOG[effect.name] = effect
    return effect_cls


for _m in _MODULES:
    importlib.import_module(f"torchcalli.effects.{_m}")


def get(name: str) -> Effect:
    """The effect of that name; an unknown name is a user error."""
    if name not in CATALOG:
        raise TorchcalliError(f"unknown effect {name!r}: the catalog has {', '.join(CATALOG)}")
    return CATALOG[name]


def fitted_effects(spec) -> list[tuple[Effect, Tensor]]:
    """``[{"name": ..., "params": {...}}, ...]`` -> [(effect, values (k,))], checked."""
    if not isinstance(spec, (list, tuple)):
        raise TorchcalliError("effects must be a list of {name: ..., params: {...}}")
    out = []
    for item in spec:
        if not isinstance(item, dict) or "name" not in item:
            raise TorchcalliError(f"an effect needs a name and its params, got {item!r}")
        effect = get(str(item["name"]))
        params = item.get("params") or {}
        if not isinstance(params, dict):
            raise TorchcalliError(
                f"effect {effect.name}: params must be a mapping of name: value, got {params!r}"
            )
        known = [p.name for p in effect.params]
        unknown = sorted(set(params) - set(known))
        if unknown:
            raise TorchcalliError(
                f"effect {effect.name} has no parameter {unknown[0]!r}: it has {', '.join(known)}"
            )
        values = []
        for p in effect.params:
            v = params.get(p.name, p.identity)
            # a quoted "0.3", or 1e308 (YAML 1.1 reads a float without a dot as a string)
            if not is_number(v):
                raise TorchcalliError(
                    f"effect {effect.name}.{p.name} must be a number, got {v!r}: write it "
                    "unquoted, with a decimal point (1.0e+3)"
                )
            if not p.lower <= v <= p.upper:
                raise TorchcalliError(
                    f"effect {effect.name}.{p.name} = {v} is outside [{p.lower}, {p.upper}]"
                )
            values.append(float(v))
        out.append((effect, torch.tensor(values, dtype=torch.float64)))
    return out


def load_effects(path: str | Path) -> list[tuple[Effect, Tensor]]:
    """Read an ``effects.yaml`` written by the diagnosis (``{effects: [...]}``)."""
    import yaml

    path = Path(path)
    if not path.is_file():
        raise TorchcalliError(f"effects file {path} does not exist: run scripts/diagnose.py")
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        raise TorchcalliError(f"{path} is not valid YAML: {first_line(exc)}") from None
    if not isinstance(data, dict) or "effects" not in data:
        raise TorchcalliError(f"{path} must hold 'effects: [{{name: ..., params: {{...}}}}]'")
    try:
        return fitted_effects(data["effects"] or [])
    except TorchcalliError as exc:  # name the file
        raise TorchcalliError(f"{path}: {exc}") from None


def save_effects(effects: list[tuple[Effect, Tensor]]) -> str:
    """The YAML text of fitted effects, as :func:`load_effects` reads it."""
    import yaml

    doc = {"effects": [{"name": e.name, "params": e.describe(v.tolist())} for e, v in effects]}
    return yaml.safe_dump(doc, sort_keys=False, allow_unicode=True)


class EffectBrush:
    """A brush with fitted effects: the world as the diagnosis found it.

    Follows the brush protocol (``kind``, ``initial_state``, ``footprints``), so it
    plugs into ``simulate``, the objective and its fast Jacobian unchanged:
    ``points`` effects act on the commanded path before the brush, ``footprint``
    effects on its marks. ``image`` effects act on the reference instead
    (:meth:`Effect.compensate_reference`).
    """

    def __init__(
        self,
        brush,
        effects: list[tuple[Effect, Tensor]],
        speed_mm_s: float,
        size_mm: float,
        lift_speed_mm_s: float = 10.0,
        robot: RobotConfig | None = None,
        acceleration_mm_s2: float | None = None,
    ):
        self.brush = brush
        self.kind = brush.kind
        self.effects = [(e, v) for e, v in effects if e.stage in ("points", "footprint")]
        self.speed_mm_s = float(speed_mm_s)
        self.size_mm = float(size_mm)
        self.lift_speed_mm_s = float(lift_speed_mm_s)
        self.robot = robot
        self.acceleration_mm_s2 = acceleration_mm_s2
        for effect, _ in self.effects:
            effect.prepare(robot)

    def initial_state(self, points: Tensor) -> Tensor:
        """The brush's freshly dipped state and, last, the load used (0)."""
        inner = self.brush.initial_state(points)
        return torch.cat((inner, inner.new_zeros(inner.shape[0], 1)), dim=1)

    def _split(self, points: Tensor, init_state: Tensor | None) -> tuple[Tensor | None, Written]:
        """The brush's own start state and what the strokes have written since the dip:
        the state carries the load used in its last column."""
        zero = torch.zeros(points.shape[0], dtype=points.dtype, device=points.device)
        carried = zero if init_state is None else init_state[:, -1].to(zero)
        inner = None if init_state is None else init_state[:, :-1]
        written = Written(
            self.speed_mm_s,
            carried,
            self.size_mm,
            self.lift_speed_mm_s,
            self.robot,
            self.acceleration_mm_s2,
        )
        return inner, written

    def _executed(self, points: Tensor, written: Written) -> Tensor:
        """The handle path the ``points`` effects make of the commanded one."""
        for effect, values in self.effects:
            if effect.stage == "points":
                theta = values.to(points)[None].expand(points.shape[0], -1)
                points = effect.points(points, theta, written)
        return points

    def _laid(self, fp: Footprint, executed: Tensor, written: Written, spend: bool = False):
        """The marks the ``footprint`` effects make of the brush's and, with ``spend``, the
        load used by each sample since the dip (the carried load where no effect spends
        any; None without): the derivatives need the marks only."""
        spent = written.carried_mm2[:, None].expand(executed.shape[:2]) if spend else None
        for effect, values in self.effects:
            if effect.stage == "footprint":
                theta = values.to(executed)[None].expand(executed.shape[0], -1)
                used = effect.spent(fp, executed, theta, written) if spend else None
                spent = spent if used is None else used
                fp = effect.footprint(fp, executed, theta, written)
        return fp, spent

    def footprints(self, points: Tensor, init_state: Tensor | None = None):
        """The marks (N, M) and the states (N, M, k + 1): the brush's, then the load used."""
        inner, written = self._split(points, init_state)
        executed = self._executed(points, written)
        fp, states = self.brush.footprints(executed, inner)
        fp, spent = self._laid(fp, executed, written, spend=True)
        return fp, torch.cat((states, spent[..., None].to(states)), dim=-1)

    def footprint_tangents(
        self, points: Tensor, tangents: Tensor, init_state: Tensor | None = None
    ) -> tuple[Footprint, Footprint]:
        """The marks and their derivative along each of ``tangents`` (T, N, M, 3): the
        effects by forward mode, the brush by its own tangents where it writes them out
        (the dynamic brush), so planning with effects keeps the fast Jacobian."""
        from torch.func import jvp, vmap

        inner, written = self._split(points, init_state)
        fields = ("root", "direction", "width", "length")

        def along(fn, primals, tangents_t):  # fn's value and its tangents, T at once
            return vmap(lambda *t: jvp(fn, primals, t), out_dims=(None, 0))(*tangents_t)

        if not hasattr(self.brush, "footprint_tangents"):
            shape = []

            def marks_of(p: Tensor):
                executed = self._executed(p, written)
                fp = self._laid(self.brush.footprints(executed, inner)[0], executed, written)[0]
                shape.append(fp.shape)
                return tuple(getattr(fp, f) for f in fields)

            value, tangent = along(marks_of, (points,), (tangents,))
            return Footprint(shape[0], *value), Footprint(shape[0], *tangent)
        if any(e.stage == "points" for e, _ in self.effects):
            executed, d_executed = along(
                lambda p: self._executed(p, written), (points,), (tangents,)
            )
        else:
            executed, d_executed = points, tangents
        fp, dfp = self.brush.footprint_tangents(executed, d_executed, inner)
        if not any(e.stage == "footprint" for e, _ in self.effects):
            return fp, dfp

        def laid(root: Tensor, direction: Tensor, width: Tensor, length: Tensor, p: Tensor):
            out = self._laid(Footprint(fp.shape, root, direction, width, length), p, written)[0]
            return tuple(getattr(out, f) for f in fields)

        primals = (*(getattr(fp, f) for f in fields), executed)
        value, tangent = along(laid, primals, (*(getattr(dfp, f) for f in fields), d_executed))
        return Footprint(fp.shape, *value), Footprint(fp.shape, *tangent)
