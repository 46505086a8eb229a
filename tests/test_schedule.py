"""One writing schedule: the optimiser, simulate and the robot read the same dips and times."""

from __future__ import annotations

import math

import pytest
import torch

from tests.test_optimize import small
from torchcalli.brush import DynamicBrushConfig, build_brush
from torchcalli.errors import TorchcalliError
from torchcalli.optimize import optimize_character
from torchcalli.robot.config import RobotConfig
from torchcalli.robot.program import APPROACH, DIP, WRITE, build_program
from torchcalli.schedule import Schedule, ScheduleConfig
from torchcalli.simulate import simulate, stroke_footprints


def test_dips_from_the_config():
    assert Schedule.build(4).dipped == (True, True, True, True)
    assert Schedule.build(4, ScheduleConfig(dip_every=0)).dipped == (True, False, False, False)
    assert Schedule.build(5, ScheduleConfig(dip_every=2)).dipped == (True, False, True, False, True)
    for bad, field in [
        (ScheduleConfig(dip_every=-1), "dip_every"),
        (ScheduleConfig(write_speed_mm_s=-2.0), "write_speed"),
    ]:
        with pytest.raises(TorchcalliError, match=field):
            Schedule.build(3, bad)
    s = Schedule.build(3, ScheduleConfig(dip_every=2, write_speed_mm_s=35.0))
    assert Schedule.from_dict(s.to_dict()) == s


def test_times_are_the_3d_arc_length_at_the_writing_speed():
    pts = torch.tensor([[[0.0, 0.0, 0.0], [3.0, 4.0, 0.0], [3.0, 4.0, 2.0]]])
    constant = ScheduleConfig(write_speed_mm_s=5.0, write_acceleration_mm_s2=None)
    t = Schedule.build(1, constant).times(pts)
    torch.testing.assert_close(t, torch.tensor([[0.0, 1.0, 1.4]]))


def test_times_ramp_from_rest_and_slow_for_turns():
    """With an acceleration cap: a straight stroke takes the trapezoid's time, a turn
    of radius r is rounded at no more than sqrt(a r), and time only grows."""
    schedule = Schedule.build(1, ScheduleConfig(write_speed_mm_s=20.0))
    a = schedule.write_acceleration_mm_s2
    line = torch.zeros(1, 401, 3, dtype=torch.float64)
    line[0, :, 0] = torch.linspace(0.0, 40.0, 401)
    t = schedule.times(line)[0]
    assert float(t[-1]) == pytest.approx(40.0 / 20.0 + 20.0 / a, rel=1e-9)
    # the ramp: s = a t^2 / 2 until the writing speed
    torch.testing.assert_close(t[:11], (2 * line[0, :11, 0] / a).sqrt(), rtol=1e-9, atol=1e-12)
    # a circle of radius 2 mm: v^2 / r = a
    angle = torch.linspace(0.0, 2 * math.pi, 2001, dtype=torch.float64)
    circle = torch.stack((2 * angle.cos(), 2 * angle.sin(), torch.zeros_like(angle)), -1)[None]
    t = schedule.times(circle)[0]
    speed = (circle[0, 1:] - circle[0, :-1]).norm(dim=-1) / t.diff()
    assert float(speed[900:1100].mean()) == pytest.approx(math.sqrt(a * 2.0), rel=1e-3)
    constant = Schedule(dipped=(True,), write_speed_mm_s=20.0)
    assert bool((t >= constant.times(circle)[0] - 1e-12).all())
    # differentiable where the lag effects need it
    pts = circle.clone().requires_grad_(True)
    schedule.times(pts).sum().backward()
    assert bool(torch.isfinite(pts.grad).all())
    # a saved schedule keeps its cap; one of an older version has none (constant speed)
    assert Schedule.from_dict(schedule.to_dict()) == schedule
    old = {"dipped": [True], "write_speed_mm_s": 20.0}
    assert Schedule.from_dict(old).write_acceleration_mm_s2 is None
    with pytest.raises(TorchcalliError, match="write_acceleration_mm_s2"):
        Schedule.build(1, ScheduleConfig(write_acceleration_mm_s2=0.0))


@pytest.fixture(scope="module")
def carried():
    cfg = small()
    cfg.schedule = ScheduleConfig(dip_every=2, write_speed_mm_s=30.0)
    return optimize_character("三", cfg)


def test_optimiser_robot_and_simulate_agree(carried):
    res = carried
    schedule = res.schedule
    assert schedule.dipped == (True, False, True) and schedule.write_speed_mm_s == 30.0
    # the robot dips where the optimiser assumed a fresh brush ...
    program = build_program(list(res.trajectory), RobotConfig(), schedule=schedule)
    assert [s for _, _, seg, s in program.runs() if seg == DIP] == [0, 2]
    # ... and writes every sample at the time the result gives it
    for s in range(len(res.orders)):
        approach = [b for a, b, seg, st in program.runs() if seg == APPROACH and st == s][0]
        a, b = [(a, b) for a, b, seg, st in program.runs() if seg == WRITE and st == s][0]
        assert b - a == res.trajectory.shape[1] - 1
        t = program.t[approach - 1 : b] - program.t[approach - 1]
        torch.testing.assert_close(t.float(), res.times[s].float(), atol=1e-4, rtol=1e-5)
    # simulate with the schedule carries the brush state exactly as the optimiser did
    brush = build_brush(DynamicBrushConfig())
    _, states = stroke_footprints(res.trajectory, brush, schedule)
    torch.testing.assert_close(states, res.states)
    assert float(res.states[1, 0, 3]) > 0  # stroke 2 starts with the bent brush of stroke 1
    assert float(res.states[2, 0, 3]) == 0  # stroke 3 starts freshly dipped
    ink = simulate(res.trajectory, brush, schedule=schedule)
    by_hand = simulate(res.trajectory[1:2], brush, init_state=res.states[0:1, -1])
    torch.testing.assert_close(ink[1:2], by_hand)
    assert not torch.allclose(ink[1:2], simulate(res.trajectory[1:2], brush))
