"""One writing schedule: the optimiser, simulate and the robot read the same dips and times."""

from __future__ import annotations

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
    t = Schedule.build(1, ScheduleConfig(write_speed_mm_s=5.0)).times(pts)
    torch.testing.assert_close(t, torch.tensor([[0.0, 1.0, 1.4]]))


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
