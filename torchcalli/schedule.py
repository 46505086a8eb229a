"""The writing schedule: when the brush is dipped, and the time of every sample.

One fact, read by everyone who needs it: the optimiser (which strokes start from
a freshly dipped brush and which carry the previous stroke's brush state), the
simulation, the robot's writing program (where it goes to the ink stone, how fast
it writes) and the writing twin. Times follow the 3-D path of the brush tip at
the writing speed, as the robot executes it (paper, "Improving the Sim2Real Gap":
a slow, constant end-effector speed).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from torchcalli.checks import check_ranges
from torchcalli.errors import TorchcalliError

__all__ = ["MIN_STEP_MM", "Schedule", "ScheduleConfig", "sample_times", "saved_schedule"]

#: A step shorter than this takes the time of this distance, so time always advances.
MIN_STEP_MM = 1e-3


def sample_times(points: Tensor, speed_mm_s: float) -> Tensor:
    """Time stamps of dense samples written at a constant tip speed.

    Args:
        points: (..., M, 3) mm.
        speed_mm_s: tip speed along the 3-D path.
    Returns:
        (..., M) s from the first sample: 3-D arc length, each step at least
        MIN_STEP_MM, over the speed (the robot's writing program uses the same rule).
    """
    step = (points[..., 1:, :] - points[..., :-1, :]).norm(dim=-1).clamp_min(MIN_STEP_MM)
    zero = torch.zeros_like(step[..., :1])
    return torch.cat((zero, step.cumsum(-1)), dim=-1) / speed_mm_s


@dataclass
class ScheduleConfig:
    """``schedule:`` of every entry point.

    Attributes:
        dip_every: dip the brush in ink before every ``dip_every``-th stroke (1: before
            each stroke, the paper's practice; 0: only before the first, so every
            later stroke starts from the previous stroke's final brush state).
        write_speed_mm_s: speed of the brush tip along its 3-D path while writing
            (the paper: "relatively slow end-effector velocity").
    """

    dip_every: int = 1
    write_speed_mm_s: float = 20.0

    def check(self) -> None:
        """Raise a one-line :class:`TorchcalliError` naming ``schedule.<field>``; the
        Panda's tip moves at most 1.7 m/s (datasheet): 1000 mm/s bounds the writing."""
        check_ranges(
            "schedule",
            self,
            {
                "dip_every": (0, 10_000, True, True, "strokes (0: dip once)"),
                "write_speed_mm_s": (0.0, 1000.0, False, True, "mm/s"),
            },
            integers=("dip_every",),
        )


@dataclass(frozen=True)
class Schedule:
    """The schedule of one character's S strokes.

    Attributes:
        dipped: S booleans, the brush is dipped in ink right before stroke s
            (always True for the first stroke: the brush starts loaded).
        write_speed_mm_s: tip speed along the 3-D path while writing.
    """

    dipped: tuple[bool, ...]
    write_speed_mm_s: float = 20.0

    @classmethod
    def build(cls, strokes: int, cfg: ScheduleConfig | None = None) -> Schedule:
        """The schedule a config gives a character of ``strokes`` strokes."""
        cfg = ScheduleConfig() if cfg is None else cfg
        cfg.check()
        every = int(cfg.dip_every)
        dipped = tuple(s == 0 or (every > 0 and s % every == 0) for s in range(int(strokes)))
        return cls(dipped=dipped, write_speed_mm_s=float(cfg.write_speed_mm_s))

    def __len__(self) -> int:
        return len(self.dipped)

    @property
    def all_dipped(self) -> bool:
        """Every stroke starts from a freshly dipped brush: strokes are independent."""
        return all(self.dipped)

    def check_strokes(self, strokes: int) -> None:
        """Raise :class:`TorchcalliError` unless the schedule covers ``strokes`` strokes."""
        if len(self) != strokes:
            raise TorchcalliError(
                f"the schedule covers {len(self)} strokes but the trajectory has {strokes}"
            )

    def times(self, points: Tensor) -> Tensor:
        """Time stamps of the samples of each stroke, from its first sample.

        Args:
            points: (S, M, 3) mm dense trajectory.
        Returns:
            (S, M) s: 3-D arc length (each step at least MIN_STEP_MM) over the
            writing speed; the robot's writing program uses the same rule.
        """
        return sample_times(points, self.write_speed_mm_s)

    def to_dict(self) -> dict:
        """Plain JSON: ``{"dipped": [...], "write_speed_mm_s": v}``."""
        return {"dipped": list(self.dipped), "write_speed_mm_s": self.write_speed_mm_s}

    @classmethod
    def from_dict(cls, data: dict) -> Schedule:
        """The inverse of :meth:`to_dict`."""
        try:
            dipped = tuple(bool(v) for v in data["dipped"])
            speed = float(data["write_speed_mm_s"])
        except (KeyError, TypeError, ValueError):
            raise TorchcalliError(f"not a writing schedule: {data!r}") from None
        if not dipped or not (math.isfinite(speed) and speed > 0):
            raise TorchcalliError(f"not a writing schedule: {data!r}")
        return cls(dipped=dipped, write_speed_mm_s=speed)


def saved_schedule(data: dict) -> Schedule | None:
    """The writing schedule of a result's fields (a ``result.pt`` dict): ``schedule``,
    or ``metrics["schedule"]`` where a file written before schedules were saved has
    only that; None without either."""
    schedule = data.get("schedule")
    if isinstance(schedule, Schedule):
        return schedule
    if schedule is not None:
        return Schedule.from_dict(schedule)
    metrics = data.get("metrics")
    if isinstance(metrics, dict) and "schedule" in metrics:
        return Schedule.from_dict(metrics["schedule"])
    return None
