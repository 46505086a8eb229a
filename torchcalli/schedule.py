"""The writing schedule: when the brush is dipped, and the time of every sample.

One fact, read by everyone who needs it: the optimiser (which strokes start from
a freshly dipped brush and which carry the previous stroke's brush state), the
simulation, the robot's writing program (where it goes to the ink stone, how fast
it writes) and the writing twin. Times follow the 3-D path of the brush tip at
the writing speed (paper, "Improving the Sim2Real Gap": a slow, constant
end-effector speed), as the robot's 1 kHz stream writes it: from rest to rest, the
tip's acceleration along the path and around its turns at most the schedule's, so
the optimiser's brush sees the speeds the robot writes at.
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


def sample_times(
    points: Tensor, speed_mm_s: float, acceleration_mm_s2: float | None = None
) -> Tensor:
    """Time stamps of dense samples written at a tip speed of at most ``speed_mm_s``.

    Args:
        points: (..., M, 3) mm.
        speed_mm_s: tip speed along the 3-D path.
        acceleration_mm_s2: None: the constant speed throughout. Else the path starts
            and ends at rest and the tip's acceleration along the path, and its
            centripetal acceleration v^2 theta / ds at each turn of theta over the
            steps ds beside it, are at most this: the time-optimal speed under both
            caps (the forward-backward pass of velocity profiles, as cumulative minima).
    Returns:
        (..., M) s from the first sample, each step at least MIN_STEP_MM long (the
        robot's writing program times its strokes by the same rule).
    """
    delta = points[..., 1:, :] - points[..., :-1, :]
    step = delta.norm(dim=-1).clamp_min(MIN_STEP_MM)
    zero = torch.zeros_like(step[..., :1])
    arc = torch.cat((zero, step.cumsum(-1)), dim=-1)
    if acceleration_mm_s2 is None:
        return arc / speed_mm_s
    a, v2 = float(acceleration_mm_s2), float(speed_mm_s) ** 2
    # v^2 cap per sample: the speed, the turns', and rest at both ends
    before, after = delta[..., :-1, :], delta[..., 1:, :]
    cross = torch.linalg.cross(before, after).norm(dim=-1)
    turn = torch.atan2(cross, (before * after).sum(-1))  # (..., M - 2) rad
    half = 0.5 * (step[..., :-1] + step[..., 1:])
    inner = (a * half / turn.clamp_min(1e-9)).clamp_max(v2)
    cap = torch.cat((zero, inner, zero), dim=-1)
    # v_i^2 <= min_j cap_j + 2 a |s_i - s_j|: from every sample before and every after
    ahead = 2 * a * arc + torch.cummin(cap - 2 * a * arc, dim=-1).values
    back = (cap + 2 * a * arc).flip(-1)
    behind = torch.cummin(back, dim=-1).values.flip(-1) - 2 * a * arc
    at = torch.minimum(ahead, behind).clamp_min(1e-18)  # v^2 at each sample
    sq0, sq1 = at[..., :-1], at[..., 1:]
    # each step at full acceleration up to its peak speed, then cruise, then down
    top = (0.5 * (sq0 + sq1) + a * step).clamp(1e-18, v2).sqrt()
    cruise = step - (2 * top**2 - sq0 - sq1) / (2 * a)
    dt = (2 * top - sq0.sqrt() - sq1.sqrt()) / a + cruise.clamp_min(0.0) / top
    return torch.cat((zero, dt.cumsum(-1)), dim=-1)


@dataclass
class ScheduleConfig:
    """``schedule:`` of every entry point.

    Attributes:
        dip_every: dip the brush in ink before every ``dip_every``-th stroke (1: before
            each stroke, the paper's practice; 0: only before the first, so every
            later stroke starts from the previous stroke's final brush state).
        write_speed_mm_s: speed of the brush tip along its 3-D path while writing
            (the paper: "relatively slow end-effector velocity").
        write_acceleration_mm_s2: the tip's acceleration while writing, from rest at a
            stroke's start, around its turns and to rest at its end (see
            :func:`sample_times`); the robot's stream holds strokes to it, so its
            joint servo follows the stops and sharp corners. null: the constant speed
            from the first sample to the last (what a result of an older version holds).
    """

    dip_every: int = 1
    write_speed_mm_s: float = 20.0
    write_acceleration_mm_s2: float | None = 100.0

    def check(self) -> None:
        """Raise a one-line :class:`TorchcalliError` naming ``schedule.<field>``; the
        Panda's tip moves at most 1.7 m/s (datasheet): 1000 mm/s bounds the writing."""
        check_ranges(
            "schedule",
            self,
            {
                "dip_every": (0, 10_000, True, True, "strokes (0: dip once)"),
                "write_speed_mm_s": (0.0, 1000.0, False, True, "mm/s"),
                "write_acceleration_mm_s2": (0.0, 1e5, False, True, "mm/s^2"),
            },
            integers=("dip_every",),
            optional=("write_acceleration_mm_s2",),
        )


@dataclass(frozen=True)
class Schedule:
    """The schedule of one character's S strokes.

    Attributes:
        dipped: S booleans, the brush is dipped in ink right before stroke s
            (always True for the first stroke: the brush starts loaded).
        write_speed_mm_s: tip speed along the 3-D path while writing.
        write_acceleration_mm_s2: the tip's acceleration cap (None: constant speed).
    """

    dipped: tuple[bool, ...]
    write_speed_mm_s: float = 20.0
    write_acceleration_mm_s2: float | None = None

    @classmethod
    def build(cls, strokes: int, cfg: ScheduleConfig | None = None) -> Schedule:
        """The schedule a config gives a character of ``strokes`` strokes."""
        cfg = ScheduleConfig() if cfg is None else cfg
        cfg.check()
        every = int(cfg.dip_every)
        dipped = tuple(s == 0 or (every > 0 and s % every == 0) for s in range(int(strokes)))
        accel = cfg.write_acceleration_mm_s2
        return cls(
            dipped=dipped,
            write_speed_mm_s=float(cfg.write_speed_mm_s),
            write_acceleration_mm_s2=None if accel is None else float(accel),
        )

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
            (S, M) s: :func:`sample_times` at the writing speed and acceleration; the
            robot's writing program uses the same rule.
        """
        return sample_times(points, self.write_speed_mm_s, self.write_acceleration_mm_s2)

    def to_dict(self) -> dict:
        """Plain JSON: ``{"dipped": [...], "write_speed_mm_s": v,
        "write_acceleration_mm_s2": a or None}``."""
        return {
            "dipped": list(self.dipped),
            "write_speed_mm_s": self.write_speed_mm_s,
            "write_acceleration_mm_s2": self.write_acceleration_mm_s2,
        }

    @classmethod
    def from_dict(cls, data: dict) -> Schedule:
        """The inverse of :meth:`to_dict`."""
        try:
            dipped = tuple(bool(v) for v in data["dipped"])
            speed = float(data["write_speed_mm_s"])
            accel = data.get("write_acceleration_mm_s2")  # older results: constant speed
            accel = None if accel is None else float(accel)
        except (KeyError, TypeError, ValueError, AttributeError):
            raise TorchcalliError(f"not a writing schedule: {data!r}") from None
        good = [speed] if accel is None else [speed, accel]
        if not dipped or not all(math.isfinite(v) and v > 0 for v in good):
            raise TorchcalliError(f"not a writing schedule: {data!r}")
        return cls(dipped=dipped, write_speed_mm_s=speed, write_acceleration_mm_s2=accel)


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
