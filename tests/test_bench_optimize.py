"""Building blocks of benchmarks/bench_optimize.py on one tiny character problem."""

from __future__ import annotations

import importlib.util
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from torchcalli.chars import load_character
from torchcalli.config import AppConfig, CanvasConfig, DataConfig, OptimizeConfig
from torchcalli.lm import LMConfig
from torchcalli.optimize import character_problems, setup


def _bench():
    path = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_optimize.py"
    spec = importlib.util.spec_from_file_location("bench_optimize", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses resolve annotations through sys.modules
    spec.loader.exec_module(module)
    return module


def _app(dtype: str = "float32") -> AppConfig:
    """三 (3 strokes) at orders 3 and 4 on a 32 px canvas, 12 samples: 6 tiny problems."""
    return AppConfig(
        device="cpu",
        tensorboard=False,
        data=DataConfig(source="embedded"),
        canvas=CanvasConfig(pixels=32, eval_pixels=48),
        optimize=OptimizeConfig(orders=[3, 4], samples=12, draw_samples=24, dtype=dtype),
        solver=LMConfig(max_iters=3),
    )


@pytest.fixture(scope="module")
def bench():
    return _bench()


@pytest.fixture(scope="module")
def problems():
    su = setup(_app())
    return su, character_problems(load_character("三", source="embedded"), su)


def test_row_problem_clamps_and_matches_the_problem_set(bench, problems):
    su, ps = problems
    rp = bench.RowProblem(ps, 1)  # stroke 1, order 4
    assert int(ps.order[1]) == 4 and rp.x0.shape == (3 * 5,)
    u = rp.x0.copy()
    u[10], u[12] = -1.0, su.opt.z_max + 3.0  # z entries (x: 0-4, y: 5-9, z: 10-14)
    x = ps.x0[1:2].clone()
    x[0, ps.active[1]] = torch.as_tensor(u, dtype=x.dtype)
    x[0, 2 * 5 + 0] = 0.0  # the two z values clamped onto their bounds
    x[0, 2 * 5 + 2] = su.opt.z_max
    expected = ps.residual(x, torch.tensor([1]))[0].double().numpy()
    assert np.array_equal(rp.residual(u), expected)
    assert np.array_equal(rp.project(u)[[10, 12]], [0.0, su.opt.z_max])

    rp3 = bench.RowProblem(ps, 0)  # order 3: 4 of the Nmax+1 = 5 node columns active
    assert int(ps.order[0]) == 3 and rp3.x0.shape == (12,)
    full = rp3.full(rp3.x0 + 0.5)
    assert torch.equal(full[0, ~ps.active[0]], ps.x0[0, ~ps.active[0]])
    assert np.array_equal(rp3.active(full[0]), (rp3.x0 + 0.5).astype(np.float32))


def test_score_and_best_order_error(bench, problems):
    su, ps = problems
    rows = bench.row_problems(ps, 4)
    us = [rp.x0 for rp in rows]
    us[2] = us[2].copy()
    us[2][-1] = -2.0  # order 3: node 3's z below the paper, projected to 0
    sc = bench.score(rows, us, 32 * 32)
    x = ps.x0[:4].clone()
    x[2, 2 * 5 + 3] = 0.0
    r = ps.residual(x, torch.arange(4)).double()
    assert np.allclose(sc.cost, 0.5 * (r * r).sum(1).numpy(), rtol=1e-6)
    assert np.allclose(sc.pixel, (r[:, : 32 * 32] ** 2).sum(1).numpy(), rtol=1e-6)
    assert sc.outside.tolist() == [False, False, True, False]
    # hand-worked: strokes 0 and 1, best orders 1.0 and 2.0
    assert bench.best_order_error(np.array([3.0, 1.0, 2.0, 5.0]), np.array([0, 0, 1, 1])) == 3.0


def test_solvers_on_one_problem_decrease_the_cost(bench, problems):
    pytest.importorskip("gtsam")
    su, ps = problems
    cfg = su.solver
    rp = bench.RowProblem(ps, 0)
    start = bench.score([rp], [rp.x0], 32 * 32)
    batch = bench.solve_batch(ps, 1, cfg)
    gtsam = bench.solve_sequential("gtsam", [rp], bench.gtsam_one(cfg, 1e-2))
    ps64 = character_problems(load_character("三", source="embedded"), setup(_app("float64")))
    scipy64 = bench.solve_sequential("scipy", [bench.RowProblem(ps64, 0)], bench.scipy_one(cfg))
    runs = [batch, gtsam, scipy64]
    scores = [bench.score([rp], run.us, 32 * 32) for run in runs]
    for run, sc in zip(runs, scores, strict=True):
        assert sc.cost[0] < start.cost[0], run.name
        assert run.iterations[0] >= 1 and run.evaluations[0] >= 1
        assert run.seconds > 0 and run.cpu_seconds > 0
    assert batch.jacobians is not None and gtsam.jacobians is None
    assert 1 <= gtsam.iterations[0] <= cfg.max_iters
    # MINPACK's budget: max_iters * (P + 1) residual calls
    assert scipy64.iterations[0] <= cfg.max_iters * (len(rp.x0) + 1)

    # MINPACK's default forward step (1.5e-8 |x|) is lost in a float32 residual:
    # the difference Jacobian is zero and the solver returns x0
    scipy32 = bench.solve_sequential("scipy", [rp], bench.scipy_one(cfg))
    assert np.array_equal(scipy32.us[0], rp.x0)

    lines = bench.comparison_table(runs, scores, start, ps.stroke[:1].numpy())
    assert len(lines) == 3 + len(runs)
    assert f"{scores[1].cost.sum():.3f}" in lines[4]
    line = bench.target_line((batch, scores[0]), (gtsam, scores[1]), bench.TARGET_GTSAM)
    assert f"speed ratio {gtsam.seconds / batch.seconds:.1f}x" in line
    assert line.startswith(f"Target (a) >= 100x faster than {gtsam.name} at equal")


def test_a_timed_again_gives_the_median_and_says_whether_it_solved_the_same(bench, problems):
    _, ps = problems
    cfg = LMConfig(max_iters=3)
    runs = [bench.solve_batch(ps, 2, cfg) for _ in range(3)]
    assert bench.same_solutions(runs)  # the solve is deterministic
    timed = [
        replace(run, seconds=s, cpu_seconds=c, load=(i, i + 0.5))
        for i, (run, s, c) in enumerate(zip(runs, (5.0, 1.0, 3.0), (2.0, 6.0, 4.0), strict=True))
    ]
    median = bench.median_run(timed)
    assert (median.seconds, median.cpu_seconds, median.load) == (3.0, 4.0, (0, 2.5))
    assert median.us is runs[0].us
    other = replace(runs[2], us=[u + 1.0 for u in runs[2].us])
    assert not bench.same_solutions([runs[0], runs[1], other])


def test_throughput_alternates_the_batch_and_the_single_runs(bench):
    lines = bench.throughput("二三", _app(), repeats=2)
    table = [line for line in lines if line.startswith("| optimize_")]
    assert [line.split(" | ")[0] for line in table] == [
        "| optimize_characters, batched by width (run 1 of 2)",
        "| optimize_character x 2 (run 1 of 2)",
        "| optimize_characters, batched by width (run 2 of 2)",
        "| optimize_character x 2 (run 2 of 2)",
        "| optimize_characters, one batch padded to its widest",
    ]
    assert all(float(line.split(" | ")[1]) > 0 for line in table)
    speed_up = next(x for x in lines if x.startswith("Batch speed-up"))
    assert "against single runs (medians of 2)" in speed_up


def test_a_on_the_first_problems_only(bench, problems):
    # a loose cost tolerance stops problems early, so the restart hook is offered some
    _, ps = problems
    run = bench.solve_batch(ps, 2, LMConfig(max_iters=10, cost_tol=0.5))
    assert len(run.us) == 2 and (run.iterations < 10).any()


@pytest.mark.parametrize("flag", ["--repeats", "--throughput-repeats"])
def test_a_bad_repeat_count_fails_before_any_work(bench, monkeypatch, capsys, flag):
    def no_work(*args, **kwargs):
        raise AssertionError("the character was loaded before the arguments were checked")

    monkeypatch.setattr(bench, "load_character", no_work)
    with pytest.raises(SystemExit) as exc:
        bench.main([flag, "0"])
    assert exc.value.code == 2
    assert "--repeats and --throughput-repeats: use 1 or more" in capsys.readouterr().err
