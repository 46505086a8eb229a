"""Tests of the batched Levenberg-Marquardt solver (torchcalli.lm)."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.optimize import least_squares

from tests.conftest import host_reads
from torchcalli.errors import TorchcalliError
from torchcalli.lm import (
    REASONS,
    LMConfig,
    autograd_jacobian,
    finite_difference_jacobian,
    solve,
)

F64 = torch.float64

# ---------------------------------------------------------------- problems


class Rosenbrock:
    """r = [a - x, sqrt(b) (y - x^2)]: minimum 0 at (a, a^2); (B,) a and b."""

    def __init__(self, a, b, dtype=F64, device="cpu"):
        self.a = torch.as_tensor(a, dtype=dtype, device=device)
        self.b = torch.as_tensor(b, dtype=dtype, device=device)

    def __call__(self, x, index):
        a, b = self.a[index], self.b[index]
        return torch.stack([a - x[:, 0], b.sqrt() * (x[:, 1] - x[:, 0] ** 2)], dim=-1)

    def jacobian(self, x, index):
        b = self.b[index].sqrt()
        jac = torch.zeros(x.shape[0], 2, 2, dtype=x.dtype, device=x.device)
        jac[:, 0, 0] = -1
        jac[:, 1, 0] = -2 * b * x[:, 0]
        jac[:, 1, 1] = b
        return self(x, index), jac


class DecayFit:
    """Fits y = A exp(-k t) + c to noisy samples, one problem per true (A, k, c)."""

    def __init__(self, truth, n_samples=40, noise=0.02, seed=0, dtype=F64, device="cpu"):
        gen = np.random.default_rng(seed)
        self.t_np = np.linspace(0.0, 5.0, n_samples)
        truth = np.asarray(truth, dtype=np.float64)
        clean = truth[:, :1] * np.exp(-truth[:, 1:2] * self.t_np) + truth[:, 2:3]
        self.y_np = clean + noise * gen.standard_normal(clean.shape)
        self.t = torch.as_tensor(self.t_np, dtype=dtype, device=device)
        self.y = torch.as_tensor(self.y_np, dtype=dtype, device=device)

    def __call__(self, x, index):
        return x[:, :1] * torch.exp(-x[:, 1:2] * self.t) + x[:, 2:3] - self.y[index]

    def jacobian(self, x, index):
        e = torch.exp(-x[:, 1:2] * self.t)
        jac = torch.stack([e, -x[:, :1] * self.t * e, torch.ones_like(e)], dim=-1)
        return self(x, index), jac

    def scipy_solution(self, b, x0, fixed=None):
        """Independent golden value: MINPACK LM, optionally with variables fixed."""
        t, y = self.t_np, self.y_np[b]
        free = [i for i in range(3) if fixed is None or i not in fixed]

        def fun(z):
            p = np.array(x0, dtype=np.float64)
            if fixed:
                for i, v in fixed.items():
                    p[i] = v
            p[free] = z
            return p[0] * np.exp(-p[1] * t) + p[2] - y

        z = least_squares(fun, np.asarray(x0)[free], method="lm", xtol=1e-15, ftol=1e-15).x
        out = np.array(x0, dtype=np.float64)
        if fixed:
            for i, v in fixed.items():
                out[i] = v
        out[free] = z
        return out


TRUTH = [[2.0, 1.5, 0.1], [1.0, 0.4, -0.3], [3.0, 0.8, 0.5], [1.5, 2.0, 0.0], [0.7, 0.3, 0.2]]
TIGHT = LMConfig(max_iters=100, cost_tol=1e-14, step_tol=1e-12, grad_tol=1e-12)


def decay_start(n, dtype=F64, device="cpu"):
    return torch.tensor([[1.0, 1.0, 0.0]] * n, dtype=dtype, device=device)


# ---------------------------------------------------------------- convergence


def test_rosenbrock_batch_converges_to_known_minima():
    a = [1.0, 2.0, -1.0, 0.5, 1.0]
    prob = Rosenbrock(a, [100.0, 10.0, 50.0, 1.0, 100.0])
    x0 = torch.tensor([[-1.2, 1.0], [0.0, 0.0], [2.0, 2.0], [3.0, -3.0], [1.0, 1.0]], dtype=F64)
    x, info = solve(prob, x0, cfg=TIGHT)
    expected = torch.tensor([[v, v * v] for v in a], dtype=F64)
    assert torch.allclose(x, expected, atol=1e-8)
    assert info.converged.all()
    assert info.cost.shape == (5, int(info.iterations.max()) + 1)
    assert torch.all(info.cost[:, -1] < 1e-16)
    # the cost history never increases and starts at the initial cost
    assert torch.all(info.cost[:, 1:] <= info.cost[:, :-1])
    assert torch.allclose(info.cost[:, 0], 0.5 * (prob(x0, torch.arange(5)) ** 2).sum(-1))
    # problem 4 starts at its minimum: stopped before any step
    assert info.iterations[4] == 0 and info.reason_names()[4] == "grad_tol"


def test_decay_fits_match_scipy():
    prob = DecayFit(TRUTH)
    x0 = decay_start(len(TRUTH))
    x, info = solve(prob, x0, cfg=TIGHT)
    assert info.converged.all(), info.reason_names()
    golden = np.stack([prob.scipy_solution(b, x0[b].numpy()) for b in range(len(TRUTH))])
    assert np.allclose(x.numpy(), golden, atol=1e-7)
    # and close to the true parameters (noise 0.02)
    assert np.allclose(x.numpy(), np.asarray(TRUTH), atol=0.15)


def test_batch_equals_loop_over_single_problems():
    prob = DecayFit(TRUTH)
    x0 = decay_start(len(TRUTH))
    xb, ib = solve(prob, x0, jacobian=prob.jacobian, cfg=TIGHT)
    for b in range(len(TRUTH)):
        one = DecayFit(TRUTH)
        one.y = prob.y[b : b + 1]
        x1, i1 = solve(one, x0[b : b + 1], jacobian=one.jacobian, cfg=TIGHT)
        assert torch.allclose(xb[b], x1[0], rtol=0, atol=1e-12)
        assert ib.iterations[b] == i1.iterations[0]
        assert ib.accepted[b] == i1.accepted[0]
        assert ib.reason[b] == i1.reason[0]
        n = int(i1.iterations[0]) + 1
        assert torch.allclose(ib.cost[b, :n], i1.cost[0], rtol=1e-12, atol=0)


def test_float32_converges():
    prob = DecayFit(TRUTH, dtype=torch.float32)
    cfg = LMConfig(cost_tol=1e-7, step_tol=1e-6, grad_tol=1e-6)
    x, info = solve(prob, decay_start(len(TRUTH), torch.float32), cfg=cfg)
    assert x.dtype == torch.float32 and info.cost.dtype == torch.float32
    assert info.converged.all(), info.reason_names()
    golden = np.stack([prob.scipy_solution(b, [1.0, 1.0, 0.0]) for b in range(len(TRUTH))])
    assert np.allclose(x.numpy(), golden, atol=2e-3)


def test_large_initial_lambda_converges_with_more_iterations():
    prob = DecayFit(TRUTH)
    x0 = decay_start(len(TRUTH))
    x_small, i_small = solve(prob, x0, cfg=TIGHT)
    x_big, i_big = solve(prob, x0, cfg=LMConfig(**{**TIGHT.__dict__, "lambda_init": 1e3}))
    assert i_big.converged.all()
    assert torch.allclose(x_big, x_small, atol=1e-8)
    assert i_big.iterations.sum() > i_small.iterations.sum()


def test_nielsen_update_converges():
    prob = DecayFit(TRUTH)
    x0 = decay_start(len(TRUTH))
    x, info = solve(prob, x0, cfg=LMConfig(**{**TIGHT.__dict__, "nielsen": True}))
    xr, _ = solve(prob, x0, cfg=TIGHT)
    assert info.converged.all()
    assert torch.allclose(x, xr, atol=1e-8)


# ---------------------------------------------------------------- Jacobians


def test_autograd_equals_finite_differences_equals_analytic():
    prob = DecayFit(TRUTH[:3], n_samples=7)
    x = torch.tensor([[2.0, 1.0, 0.3], [0.5, 0.2, -1.0], [1.0, 3.0, 0.0]], dtype=F64)
    index = torch.tensor([0, 1, 2])
    r_a, j_a = autograd_jacobian(prob)(x, index)
    r_c, j_c = autograd_jacobian(prob, chunk_size=1)(x, index)
    r_f, j_f = finite_difference_jacobian(prob, x, index, 1e-6)
    r_e, j_e = prob.jacobian(x, index)
    assert j_a.shape == (3, 7, 3)
    assert torch.allclose(r_a, r_e, rtol=0, atol=1e-15) and torch.allclose(r_f, r_e)
    assert torch.allclose(j_a, j_e, rtol=1e-13, atol=1e-14)
    assert torch.allclose(j_c, j_e, rtol=1e-13, atol=1e-14) and torch.equal(r_c, r_a)
    assert torch.allclose(j_f, j_e, rtol=1e-7, atol=1e-8)
    # a per-row reference from reverse mode, with the batch index subset
    for b in range(3):
        ref = torch.autograd.functional.jacobian(
            lambda v, b=b: prob(v[None], index[b : b + 1])[0], x[b]
        )
        assert torch.allclose(j_a[b], ref, rtol=1e-13, atol=1e-14)


def test_autograd_jacobian_with_value_dependent_code():
    # branches, masks and nonzero on the primal values, as a rasteriser's
    # culling does: the primal pass is not batched, so this must work
    def residual(x, index):
        if (x.abs() > 1e6).any():
            raise AssertionError("unreachable")
        hit = torch.nonzero(x[:, 0] > 0)[:, 0]
        r = torch.zeros(x.shape[0], 3, dtype=x.dtype)
        r[:, :2] = torch.where(x > 0, x**2, -x)
        r[hit, 2] = x[hit, 0] * x[hit, 1] * (index[hit] + 1).to(x.dtype)
        return r

    x = torch.tensor([[1.5, -2.0], [-0.5, 3.0], [2.0, 0.25]], dtype=F64)
    index = torch.tensor([4, 7, 9])
    r, jac = autograd_jacobian(residual)(x, index)
    expected = torch.zeros(3, 3, 2, dtype=F64)
    for b in range(3):
        for p in range(2):
            expected[b, p, p] = 2 * x[b, p] if x[b, p] > 0 else -1.0
        if x[b, 0] > 0:
            expected[b, 2] = (index[b] + 1) * torch.stack([x[b, 1], x[b, 0]])
    assert torch.equal(r, residual(x, index))
    assert torch.allclose(jac, expected, rtol=0, atol=1e-15)


def test_damped_step_solves_indefinite_rows_and_marks_singular_rows():
    from torchcalli.lm import _damped_step

    # row 0 indefinite (LU solves it), row 1 exactly singular
    # (NaN, later rejected), row 2 positive definite
    hess = torch.tensor(
        [[[1.0, 0.0], [0.0, -5.0]], [[-1.0, 0.0], [0.0, 1.0]], [[4.0, 1.0], [1.0, 3.0]]],
        dtype=F64,
    )
    grad = torch.tensor([[1.0, 2.0], [1.0, 1.0], [1.0, -1.0]], dtype=F64)
    lam = torch.tensor([1.0, 1e6, 0.5], dtype=F64)
    step = _damped_step(hess, grad, lam, diag_floor=1e-6)
    for b in (0, 2):
        scale = hess[b].diagonal().clamp_min(1e-6)
        ref = torch.linalg.solve(hess[b] + lam[b] * torch.diag(scale), -grad[b])
        assert torch.allclose(step[b], ref, rtol=1e-12, atol=0)
    assert torch.isnan(step[1]).all()


def test_an_iteration_reads_the_device_only_for_which_problems_run():
    # two reads an iteration (the running problems, then those to linearise), none for
    # the damped solve, whose fallback once waited on a Cholesky failure flag
    prob = Rosenbrock([1.0, 2.0, 3.0], [100.0, 1e4, 1e3])
    x0 = torch.tensor([[-1.2, 1.0], [-2.0, 3.0], [3.5, -2.0]], dtype=F64)

    def reads(iters: int, restart=None) -> int:
        run = {}

        def one():
            cfg = LMConfig(max_iters=iters)
            run["info"] = solve(prob, x0, jacobian=prob.jacobian, cfg=cfg, restart=restart)[1]

        count = host_reads(one)
        assert run["info"].reason_names() == ["max_iters"] * 3  # all ran every iteration
        return count

    assert reads(5) - reads(2) == 3 * 2

    # a restart adds one: which problems stopped
    def never(x, cost, rows):
        return rows[:0], x[:0]

    assert reads(5, never) - reads(2, never) == 3 * 3


def test_default_and_explicit_jacobians_give_same_solution():
    prob = Rosenbrock([1.0, 2.0], [100.0, 10.0])
    x0 = torch.tensor([[-1.2, 1.0], [0.0, 0.0]], dtype=F64)
    x_auto, i_auto = solve(prob, x0)
    x_an, i_an = solve(prob, x0, jacobian=prob.jacobian)
    assert torch.allclose(x_auto, x_an, atol=1e-12)
    assert torch.equal(i_auto.iterations, i_an.iterations)


# ---------------------------------------------------------------- freezing


def test_stopped_problems_get_no_more_calls():
    prob = Rosenbrock([1.0, 2.0, 0.5, 1.0], [100.0, 10.0, 1.0, 100.0])
    x0 = torch.tensor([[-1.2, 1.0], [0.0, 0.0], [0.4, 0.2], [1.0, 1.0]], dtype=F64)
    res_calls = torch.zeros(4, dtype=torch.long)
    jac_calls = torch.zeros(4, dtype=torch.long)

    def residual(x, index):
        res_calls.index_add_(0, index, torch.ones_like(index))
        return prob(x, index)

    def jacobian(x, index):
        jac_calls.index_add_(0, index, torch.ones_like(index))
        return prob.jacobian(x, index)

    _, info = solve(residual, x0, jacobian=jacobian, cfg=TIGHT)
    assert info.converged.all()
    # one trial residual per iteration, one linearisation at the start and after
    # each accepted step (except a final accepted step that stopped the problem)
    assert torch.equal(res_calls, info.iterations)
    assert torch.all(jac_calls <= info.accepted + 1) and torch.all(jac_calls >= info.accepted)
    assert len(set(info.iterations.tolist())) > 1  # stopped at different iterations
    assert res_calls[3] == 0 and jac_calls[3] == 1  # at its minimum: one look, no step


def test_callback_once_per_iteration():
    prob = Rosenbrock([1.0, 2.0], [100.0, 10.0])
    x0 = torch.tensor([[-1.2, 1.0], [0.0, 0.0]], dtype=F64)
    seen = []

    def callback(it, x, cost, running):
        assert x.shape == (2, 2) and cost.shape == (2,) and running.dtype == torch.bool
        seen.append((it, cost.clone(), running.clone()))

    _, info = solve(prob, x0, cfg=TIGHT, callback=callback)
    assert [s[0] for s in seen] == list(range(1, int(info.iterations.max()) + 1))
    for it, cost, running in seen:
        assert torch.equal(cost, info.cost[:, it])
        assert torch.equal(running, info.iterations > it)


# ---------------------------------------------------------------- restarts


def two_wells(x, index):
    """r = [x^2 - 1, 0.3 (x - 1)]: the minimum 0 at x = 1, a local one near x = -1."""
    return torch.stack([x[:, 0] ** 2 - 1, 0.3 * (x[:, 0] - 1)], dim=-1)


def test_a_stopped_problem_goes_on_from_a_better_restart_only():
    x0 = torch.tensor([[-1.5], [-1.5], [-1.5]], dtype=F64)
    offers = []

    def restart(x, cost, rows):  # row 0: a start in the better well; row 1: a worse one
        offers.append(rows.tolist())
        keep = rows[rows < 2]
        return keep, torch.where(keep[:, None] == 0, 0.9, 5.0).to(x)

    cfg = LMConfig(max_iters=40, cost_tol=1e-10, step_tol=1e-10)
    plain, info0 = solve(two_wells, x0, cfg=cfg)
    assert (info0.iterations < cfg.max_iters).all()  # each stops with iterations left
    x, info = solve(two_wells, x0, cfg=cfg, restart=restart)
    assert torch.allclose(plain[:, 0], torch.full((3,), -1.0, dtype=F64), atol=0.1)
    assert x[0, 0] == pytest.approx(1.0, abs=1e-6) and info.cost[0, -1] < 1e-10
    assert torch.equal(x[1:], plain[1:])  # row 1's worse start was refused, 2 got none
    assert info.restarts.tolist() == [1, 0, 0]
    assert sorted(sum(offers, [])) == [0, 1, 2]  # each offered once, row 0 not again
    assert (info.cost.diff(dim=1) <= 0).all()  # no cost rises, not even at the restart
    # the restart runs on in the iterations left: its count goes on from the stop
    assert info0.iterations[0] < info.iterations[0] <= cfg.max_iters


def test_a_restart_that_returns_other_rows_is_refused():
    x0 = torch.tensor([[-1.5], [-1.4]], dtype=F64)

    def restart(x, cost, rows):
        return torch.tensor([5]), torch.zeros(1, 1, dtype=F64)

    with pytest.raises(TorchcalliError, match="restart returned rows"):
        solve(two_wells, x0, cfg=LMConfig(max_iters=40), restart=restart)


# ---------------------------------------------------------------- robustness


def test_nan_region_gives_rejected_steps_and_no_nan():
    # r = log(x) - log(c): the undamped Gauss-Newton step from x = 10 lands at x < 0
    c = torch.tensor([0.5, 0.2, 2.0], dtype=F64)

    def residual(x, index):
        return torch.log(x) - torch.log(c[index])[:, None]

    x0 = torch.full((3, 1), 10.0, dtype=F64)
    x, info = solve(residual, x0, cfg=LMConfig(lambda_init=1e-6, max_iters=100))
    assert torch.isfinite(x).all() and torch.isfinite(info.cost).all()
    assert torch.isfinite(info.lambda_).all()
    assert torch.allclose(x[:, 0], c, rtol=1e-6)
    assert info.converged.all()
    assert torch.all(info.accepted < info.iterations)  # some NaN trials were rejected


def test_inf_everywhere_but_start_stops_on_lambda_max():
    def residual(x, index):
        r = x - 3.0
        return torch.where(x == 1.0, r, torch.full_like(r, math.inf))

    x0 = torch.ones(2, 2, dtype=F64)

    def jacobian(x, index):
        return x - 3.0, torch.eye(2, dtype=F64).expand(2, 2, 2)

    cfg = LMConfig(lambda_max=1e3, step_tol=0.0)
    x, info = solve(residual, x0, jacobian=jacobian, cfg=cfg)
    assert torch.equal(x, x0)
    assert info.reason_names() == ["lambda_max", "lambda_max"]
    assert not info.converged.any() and torch.all(info.accepted == 0)
    assert torch.all(info.lambda_ == 1e3) and torch.isfinite(info.cost).all()


def test_nan_at_start_is_reported_not_propagated():
    def residual(x, index):
        return torch.sqrt(x)  # NaN for x < 0

    x0 = torch.tensor([[4.0], [-1.0]], dtype=F64)
    x, info = solve(residual, x0, cfg=LMConfig(max_iters=5))
    assert info.reason_names()[1] == "bad_start" and info.iterations[1] == 0
    assert torch.equal(x[1], x0[1])
    assert not torch.isnan(info.cost).any() and torch.isinf(info.cost[1]).all()
    assert not torch.isnan(x).any()


def test_bounds_are_respected():
    # Rosenbrock a=1, b=100 with x <= 0.5: the constrained minimum is (0.5, 0.25)
    prob = Rosenbrock([1.0, 1.0, 2.0], [100.0, 100.0, 10.0])
    x0 = torch.tensor([[-1.2, 1.0], [0.0, 0.0], [0.0, 0.0]], dtype=F64)
    lower = torch.tensor([[-math.inf, -math.inf], [-math.inf, -math.inf], [-math.inf, 5.0]])
    upper = torch.tensor([[0.5, math.inf], [math.inf, math.inf], [math.inf, math.inf]])
    lo, hi = lower.to(F64), upper.to(F64)
    iterates = []
    x, info = solve(
        prob,
        x0,
        lower=lower,
        upper=upper,
        cfg=TIGHT,
        callback=lambda i, x, c, r: iterates.append(x),
    )
    assert info.converged.all(), info.reason_names()
    for xi in [*iterates, x]:
        assert torch.all(xi >= lo) and torch.all(xi <= hi)
    assert torch.allclose(x[0], torch.tensor([0.5, 0.25], dtype=F64), atol=1e-8)
    assert torch.allclose(x[1], torch.tensor([1.0, 1.0], dtype=F64), atol=1e-8)
    # third: y >= 5 binds; golden from scipy's bounded solver
    golden = least_squares(
        lambda v: [2.0 - v[0], math.sqrt(10.0) * (v[1] - v[0] ** 2)],
        [0.0, 5.0],
        bounds=([-np.inf, 5.0], [np.inf, np.inf]),
        xtol=1e-15,
        ftol=1e-15,
        gtol=1e-15,
    ).x
    assert np.allclose(x[2].numpy(), golden, atol=1e-6)


def test_inactive_variables_never_move():
    prob = DecayFit(TRUTH[:3])
    x0 = decay_start(3)
    x0[1, 2] = 0.25  # a wrong value, held fixed
    active = torch.tensor([[True, True, True], [True, True, False], [False, True, True]])
    x, info = solve(prob, x0, active=active, cfg=TIGHT)
    assert info.converged.all()
    assert torch.equal(x[~active], x0[~active])  # bit-identical
    for b, fixed in [(0, None), (1, {2: 0.25}), (2, {0: 1.0})]:
        golden = prob.scipy_solution(b, x0[b].numpy(), fixed=fixed)
        assert np.allclose(x[b].numpy(), golden, atol=1e-7)


def test_padding_variable_the_residual_ignores():
    # a 4th variable no residual depends on: zero Jacobian column, active or not
    prob = DecayFit(TRUTH[:2])

    def residual(x, index):
        return prob(x[:, :3], index)

    x0 = torch.cat([decay_start(2), torch.full((2, 1), 7.0, dtype=F64)], dim=1)
    for active in (None, torch.tensor([True, True, True, False])):
        x, info = solve(residual, x0, active=active, cfg=TIGHT)
        assert info.converged.all() and torch.isfinite(x).all()
        assert torch.all(x[:, 3] == 7.0)


def test_reasons_reported():
    prob = Rosenbrock([1.0, 1.0], [100.0, 100.0])
    x0 = torch.tensor([[-1.2, 1.0], [1.0, 1.0]], dtype=F64)
    x, info = solve(prob, x0, cfg=LMConfig(max_iters=3))
    assert info.reason_names() == ["max_iters", "grad_tol"]
    assert info.iterations.tolist() == [3, 0]
    assert info.converged.tolist() == [False, True]
    assert info.cost.shape == (2, 4)
    assert torch.all(info.cost[1] == 0)
    assert REASONS[info.reason[0]] == "max_iters"
    # cost tolerance: a loose one stops a slow problem early with "cost_tol"
    _, info = solve(prob, x0[:1], cfg=LMConfig(cost_tol=0.5, step_tol=0.0, grad_tol=0.0))
    assert info.reason_names() == ["cost_tol"] and info.converged.all()
    # step tolerance: zero-residual Rosenbrock ends on a tiny step
    _, info = solve(prob, x0[:1], cfg=LMConfig(cost_tol=0.0, grad_tol=0.0, max_iters=200))
    assert info.reason_names() == ["step_tol"]


# ---------------------------------------------------------------- checks


@pytest.mark.parametrize(
    "kwargs",
    [
        {"max_iters": 0},
        {"max_iters": 2.5},
        {"lambda_init": 0.0},
        {"lambda_init": -1.0},
        {"lambda_min": 1.0, "lambda_max": 0.1, "lambda_init": 0.5},
        {"lambda_init": 1e12},
        {"lambda_up": 1.0},
        {"lambda_down": 1.0},
        {"lambda_down": 0.0},
        {"cost_tol": -1.0},
        {"step_tol": math.nan},
        {"grad_tol": math.inf},
        {"diag_floor": 0.0},
    ],
)
def test_bad_config_raises(kwargs):
    with pytest.raises(TorchcalliError, match="LMConfig"):
        LMConfig(**kwargs)


def test_bad_inputs_raise():
    prob = Rosenbrock([1.0, 1.0], [100.0, 100.0])
    x0 = torch.zeros(2, 2, dtype=F64)
    with pytest.raises(TorchcalliError, match="lower > upper"):
        solve(prob, x0, lower=torch.tensor([1.0, 0.0]), upper=torch.tensor([0.0, 1.0]))
    with pytest.raises(TorchcalliError, match="upper has shape"):
        solve(prob, x0, upper=torch.ones(3))
    with pytest.raises(TorchcalliError, match="active must be a bool"):
        solve(prob, x0, active=torch.ones(2, 2))
    with pytest.raises(TorchcalliError, match=r"\(B, P\)"):
        solve(prob, x0[0])
    with pytest.raises(TorchcalliError, match="NaN or Inf"):
        solve(prob, torch.full((2, 2), math.nan, dtype=F64))
    with pytest.raises(TorchcalliError, match="residual returned"):
        solve(lambda x, i: x.sum(), x0)
    with pytest.raises(TorchcalliError, match="jacobian returned J"):
        solve(prob, x0, jacobian=lambda x, i: (prob(x, i), torch.zeros(2, 2)))


# ---------------------------------------------------------------- baselines


def _baselines():
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "baselines.py"
    spec = importlib.util.spec_from_file_location("bench_baselines", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses resolve annotations there
    spec.loader.exec_module(module)
    return module


def test_baselines_agree_with_batched_solver():
    pytest.importorskip("gtsam")
    baselines = _baselines()
    prob = DecayFit(TRUTH[:3])
    x0 = decay_start(3)
    x, info = solve(prob, x0, cfg=TIGHT)
    problems = [
        (lambda v, b=b: v[0] * np.exp(-v[1] * prob.t_np) + v[2] - prob.y_np[b], x0[b].numpy())
        for b in range(3)
    ]
    gtsam_res = baselines.solve_gtsam_sequential(problems, rel_tol=1e-12, abs_tol=0.0)
    scipy_res = baselines.solve_scipy_sequential(problems, ftol=1e-12, xtol=1e-12, gtol=1e-12)
    for b in range(3):
        for res in (gtsam_res[b], scipy_res[b]):
            assert np.allclose(res.x, x[b].numpy(), atol=1e-6)
            assert res.final_cost == pytest.approx(float(info.cost[b, -1]), rel=1e-8)
            assert res.iterations > 0 and res.evaluations > res.iterations and res.seconds > 0


# ---------------------------------------------------------------- GPU


@pytest.mark.gpu
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_cuda_matches_cpu(dtype):
    cfg = LMConfig(cost_tol=1e-7, step_tol=1e-6, grad_tol=1e-6) if dtype == torch.float32 else TIGHT
    cpu = DecayFit(TRUTH, dtype=dtype)
    gpu = DecayFit(TRUTH, dtype=dtype, device="cuda")
    x_cpu, i_cpu = solve(cpu, decay_start(len(TRUTH), dtype), cfg=cfg)
    x_gpu, i_gpu = solve(gpu, decay_start(len(TRUTH), dtype, "cuda"), cfg=cfg)
    assert x_gpu.device.type == "cuda" and i_gpu.cost.device.type == "cuda"
    assert i_gpu.converged.all()
    atol = 2e-3 if dtype == torch.float32 else 1e-8
    assert torch.allclose(x_gpu.cpu(), x_cpu, atol=atol)
