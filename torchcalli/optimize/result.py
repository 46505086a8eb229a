"""The optimised character (:class:`Result`) and its file format (``result.pt``)."""

from __future__ import annotations

import copy
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from torchcalli.brush import brush_config
from torchcalli.errors import TorchcalliError
from torchcalli.io import atomic_write, check_complete, load_torch
from torchcalli.schedule import Schedule, saved_schedule
from torchcalli.traj import ONE_PIECE, check_breaks, piece_columns

__all__ = ["Result"]


@dataclass(frozen=True)
class Result:
    """The optimised character, as tensors on the configured device.

    Attributes:
        char: the character.
        orders: (S,) long, chosen polynomial order per stroke.
        nodes: (S, 3, K) mm, CGL node values of the chosen order (padded columns 0); K
            is Nmax + 1, or the widest stroke's P N + 1 where one is in pieces.
        initial_nodes: (S, 3, K) mm, the nodes the optimisation started from.
        trajectory: (S, M, 3) mm, dense commanded brush trajectory in the paper frame
            (``M = draw_samples``), what :func:`torchcalli.simulate` takes.
        times: (S, M) s, time stamps of ``trajectory`` from the schedule (3-D arc
            length at the writing speed, as the robot writes it).
        states: (S, M, 7) brush states (x, y, z, w, d, o, theta) along ``trajectory``.
        reference, initial, optimized: (S, H, W) stroke images on the optimisation canvas.
        cost: (B, T+1) LM cost history of every (stroke, order) problem.
        problem_stroke, problem_order: (B,) long, which stroke and order each problem is.
        metrics: plain-JSON summary (IoU, pixel errors, iterations, timings).
        breaks: per stroke, the breaks of its pieces (:mod:`torchcalli.traj`; a stroke
            of P pieces has P ``orders`` polynomials on P N + 1 node columns); ``()``,
            as read from a result written before pieces: every stroke one polynomial.
        brush: the brush config dataclass the strokes were optimised with (a calibrated
            brush's coefficients included); None, as read from a result written before
            brushes were saved, gives the defaults of ``metrics["brush"]``'s kind.
        schedule: the writing schedule the strokes were optimised for; None, as read from
            a result written before schedules were saved, gives ``metrics["schedule"]``,
            or every stroke dipped where that is absent too.
    """

    char: str
    orders: Tensor
    nodes: Tensor
    initial_nodes: Tensor
    trajectory: Tensor
    times: Tensor
    states: Tensor
    reference: Tensor
    initial: Tensor
    optimized: Tensor
    cost: Tensor
    problem_stroke: Tensor
    problem_order: Tensor
    metrics: dict
    breaks: tuple[tuple[float, ...], ...] = ()
    brush: Any = None
    schedule: Schedule | None = None

    def __post_init__(self) -> None:
        brush = self.brush if self.brush is not None else self.metrics.get("brush")
        object.__setattr__(self, "brush", brush_config(copy.deepcopy(brush)))
        schedule = saved_schedule({"schedule": self.schedule, "metrics": self.metrics})
        if schedule is None:  # a result written before schedules: dipped always
            schedule = Schedule(dipped=(True,) * len(self.orders))
        object.__setattr__(self, "schedule", schedule)

    def stroke_breaks(self) -> list[tuple[float, ...]]:
        """Per stroke, its breaks (``ONE_PIECE`` where the result has none)."""
        return list(self.breaks) or [ONE_PIECE] * len(self.orders)

    def node_list(self) -> list[Tensor]:
        """Per stroke, its (3, N_s+1) node values."""
        return [
            self.nodes[s, :, : piece_columns(int(n), cut)]
            for s, (n, cut) in enumerate(zip(self.orders, self.stroke_breaks(), strict=True))
        ]

    def to_dict(self) -> dict:
        return {f: getattr(self, f) for f in self.__dataclass_fields__}

    def save(self, path: str | Path) -> Path:
        """Write the result as a ``torch.save`` dict of tensors and plain values (atomically):
        ``brush`` and ``schedule`` as dicts, so that ``weights_only`` loading reads them."""
        data = {
            k: v.detach().cpu() if isinstance(v, Tensor) else v for k, v in self.to_dict().items()
        }
        data["brush"] = asdict(self.brush)
        data["schedule"] = self.schedule.to_dict()
        return atomic_write(path, lambda p: torch.save(data, p))

    @classmethod
    def load(cls, path: str | Path, map_location: str | torch.device = "cpu") -> Result:
        """Read a result written by :meth:`save`; refused in a run marked ``INCOMPLETE``.

        A file written before ``breaks``, ``brush`` or ``schedule`` were saved loads
        with their fallbacks (see the attributes)."""
        check_complete(Path(path).parent)
        data = load_torch(path, map_location)
        if not isinstance(data, dict):
            raise TorchcalliError(f"{path} is not a torchcalli result (not a dict)")
        missing = set(cls.__dataclass_fields__) - set(data) - set(_OPTIONAL)
        if missing:
            raise TorchcalliError(f"{path} is not a torchcalli result (missing {sorted(missing)})")
        _check_fields(data, path)
        try:
            schedule = saved_schedule(data)
            brush = brush_config(data["brush"]) if "brush" in data else None
            if brush is not None:
                brush.check()
            if schedule is not None:
                schedule.check_strokes(len(data["orders"]))
        except TorchcalliError as exc:
            raise TorchcalliError(f"{path} is not a torchcalli result: {exc}") from None
        fields = {k: data[k] for k in cls.__dataclass_fields__ if k in data}
        return cls(**{**fields, "brush": brush, "schedule": schedule})


#: Fields a result file written by an older version lacks (their fallbacks: :class:`Result`).
_OPTIONAL = ("breaks", "brush", "schedule")


#: The tensors of a result file and their dimensions: a letter is a size that fields
#: share (S strokes, K node columns, M samples, H W pixels, B problems, T iterations).
_SHAPES = {
    "orders": "S",
    "nodes": "S3K",
    "initial_nodes": "S3K",
    "trajectory": "SM3",
    "times": "SM",
    "states": "SM7",
    "reference": "SHW",
    "initial": "SHW",
    "optimized": "SHW",
    "cost": "BT",
    "problem_stroke": "B",
    "problem_order": "B",
}


def _check_fields(data: dict, path) -> None:
    """Refuse a result file whose fields have the wrong type, shape or values, in one
    line naming the key: a damaged or hand-edited file fails here, not deep in a reader."""

    def bad(key: str, why: str) -> TorchcalliError:
        return TorchcalliError(f"{path} is not a torchcalli result: {key!r} {why}")

    if not isinstance(data["char"], str) or not data["char"]:
        raise bad("char", f"must be the character, got {data['char']!r}")
    if not isinstance(data["metrics"], dict):
        raise bad("metrics", f"must be a dict, got {type(data['metrics']).__name__}")
    sizes: dict[str, int] = {}
    for key, dims in _SHAPES.items():
        x = data[key]
        if not isinstance(x, Tensor):
            raise bad(key, f"must be a tensor, got {type(x).__name__}")
        ok = x.dim() == len(dims) and all(
            n == int(d) if d.isdigit() else sizes.setdefault(d, n) == n
            for d, n in zip(dims, x.shape, strict=False)
        )
        if not ok:
            raise bad(key, f"has shape {tuple(x.shape)}, not ({', '.join(dims)}) as the others")
        if key in ("orders", "problem_stroke", "problem_order") and x.is_floating_point():
            raise bad(key, f"must hold whole numbers, got {x.dtype}")
        if x.is_floating_point() and key != "cost" and not bool(torch.isfinite(x).all()):
            raise bad(key, "contains NaN or infinite values")
    if bool((data["times"].diff(dim=1) < 0).any()):
        raise bad("times", "must not decrease along a stroke")
    breaks = data.get("breaks", ())
    if not isinstance(breaks, (list, tuple)) or (breaks and len(breaks) != sizes["S"]):
        raise bad("breaks", f"must hold the breaks of each of the {sizes['S']} strokes")
    for s, b in enumerate(breaks):
        try:
            check_breaks(b)
        except (TorchcalliError, TypeError, ValueError):
            raise bad(
                "breaks", f"of stroke {s + 1} must rise strictly from 0 to 1, got {b!r}"
            ) from None
