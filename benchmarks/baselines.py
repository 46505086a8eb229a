"""Sequential least-squares baselines: the paper's GTSAM way and scipy's MINPACK.

Generic: a problem is a numpy residual function and a start,
``(residual_np: (P,) -> (R,), x0: (P,))``, solved one after another, as the
paper's code optimised one stroke at a time. Any benchmark (a synthetic batch,
or whole-character optimisation) can hand its problems to these.

Cost convention (as :mod:`torchcalli.lm`): ``final_cost = 0.5 * ||r(x)||^2``,
recomputed here from the returned x, so every solver is scored the same way.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

__all__ = [
    "BaselineResult",
    "Problem",
    "central_difference",
    "solve_gtsam_sequential",
    "solve_scipy_sequential",
]

#: (residual_np: x (P,) -> r (R,), x0 (P,)).
Problem = tuple[Callable[[np.ndarray], np.ndarray], np.ndarray]


@dataclass(frozen=True)
class BaselineResult:
    """One problem solved by a baseline.

    Attributes:
        x: (P,) solution.
        final_cost: 0.5 * ||r(x)||^2.
        iterations: GTSAM: LM outer iterations (``optimizer.iterations()``, each
            may hold several lambda trials); scipy: MINPACK's ``nfev``.
        evaluations: residual calls, those of the numerical Jacobian included.
        seconds: wall time of this problem.
    """

    x: np.ndarray
    final_cost: float
    iterations: int
    evaluations: int
    seconds: float


class _Counted:
    """A residual function that counts its calls."""

    def __init__(self, fn: Callable[[np.ndarray], np.ndarray]) -> None:
        self.fn, self.calls = fn, 0

    def __call__(self, x: np.ndarray) -> np.ndarray:
        self.calls += 1
        return np.asarray(self.fn(x), dtype=np.float64)


def _cost(residual_np: Callable[[np.ndarray], np.ndarray], x: np.ndarray) -> float:
    r = np.asarray(residual_np(x), dtype=np.float64)
    return 0.5 * float(r @ r)


def central_difference(
    residual_np: Callable[[np.ndarray], np.ndarray], x: np.ndarray, step: float
) -> np.ndarray:
    """Central-difference Jacobian (R, P) of ``residual_np`` at x (P,), absolute step."""
    columns = []
    for p in range(x.shape[0]):
        dx = np.zeros_like(x)
        dx[p] = step
        columns.append((residual_np(x + dx) - residual_np(x - dx)) / (2 * step))
    return np.stack(columns, axis=1)


def solve_gtsam_sequential(
    problems: Sequence[Problem],
    *,
    lambda_init: float = 1e3,
    max_iters: int = 100,
    rel_tol: float = 1e-5,
    abs_tol: float = 1e-5,
    fd_step: float = 1e-6,
    lambda_max: float = 1e5,
    diagonal_damping: bool = False,
) -> list[BaselineResult]:
    """The paper's way: GTSAM's LevenbergMarquardtOptimizer, one problem at a time.

    Each problem is one ``gtsam.CustomFactor`` on a single vector-valued key with
    a unit noise model (the authors' isotropic sigma 1), its Jacobian by central
    differences inside the factor's error function, as the authors'
    ``numericalDerivative11``.

    Args:
        problems: (residual_np, x0) pairs, x0 (P,), r (R,).
        lambda_init: ``setlambdaInitial`` (the authors' parameters.yaml: 1e3).
        max_iters: ``setMaxIterations`` (GTSAM counts outer iterations).
        rel_tol, abs_tol: ``setRelativeErrorTol`` / ``setAbsoluteErrorTol`` on the
            decrease of GTSAM's error 0.5 ||r||^2 (GTSAM's defaults: 1e-5).
        fd_step: absolute central-difference step, in the units of x (the
            authors' ``deltaOptimizer`` was 1 in their pixel-scaled units).
        lambda_max: ``setlambdaUpperBound`` (GTSAM's default 1e5).
        diagonal_damping: GTSAM's ``setDiagonalDamping``; False, GTSAM's default
            and the authors' setting, damps with lambda * I rather than the
            Marquardt lambda * diag(J^T J).
    Returns:
        One :class:`BaselineResult` per problem, in order.
    """
    import gtsam  # optional dependency (pyproject extra "bench")

    results = []
    for residual_np, x0 in problems:
        counted = _Counted(residual_np)
        x0 = np.asarray(x0, dtype=np.float64)

        def error(factor, values, jacobians, counted=counted):
            x = values.atVector(factor.keys()[0])
            if jacobians is not None:
                jacobians[0] = central_difference(counted, x, fd_step)
            return counted(x)

        start = time.perf_counter()
        n_res = counted(x0).shape[0]
        graph = gtsam.NonlinearFactorGraph()
        graph.add(gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(n_res), [0], error))
        values = gtsam.Values()
        values.insert(0, x0)
        params = gtsam.LevenbergMarquardtParams()
        params.setlambdaInitial(lambda_init)
        params.setlambdaUpperBound(lambda_max)
        params.setMaxIterations(max_iters)
        params.setRelativeErrorTol(rel_tol)
        params.setAbsoluteErrorTol(abs_tol)
        params.setDiagonalDamping(diagonal_damping)
        optimizer = gtsam.LevenbergMarquardtOptimizer(graph, values, params)
        x = np.array(optimizer.optimize().atVector(0))
        seconds = time.perf_counter() - start
        results.append(
            BaselineResult(
                x=x,
                final_cost=_cost(residual_np, x),
                iterations=int(optimizer.iterations()),
                evaluations=counted.calls,
                seconds=seconds,
            )
        )
    return results


def solve_scipy_sequential(
    problems: Sequence[Problem],
    *,
    max_nfev: int | None = None,
    ftol: float = 1e-8,
    xtol: float = 1e-8,
    gtol: float = 1e-8,
) -> list[BaselineResult]:
    """scipy's ``least_squares(method='lm', jac='2-point')`` one problem at a time.

    MINPACK's lmdif: forward-difference Jacobian, Marquardt scaling
    (``x_scale='jac'``, set explicitly as older scipy defaulted to 1).

    Args:
        problems: (residual_np, x0) pairs, x0 (P,), r (R,).
        max_nfev: scipy's budget of residual calls (None: scipy's default).
        ftol, xtol, gtol: MINPACK's relative cost, step and scaled-gradient
            tolerances.
    Returns:
        One :class:`BaselineResult` per problem, in order.
    """
    from scipy.optimize import least_squares

    results = []
    for residual_np, x0 in problems:
        counted = _Counted(residual_np)
        start = time.perf_counter()
        sol = least_squares(
            counted,
            np.asarray(x0, dtype=np.float64),
            jac="2-point",
            method="lm",
            x_scale="jac",
            ftol=ftol,
            xtol=xtol,
            gtol=gtol,
            max_nfev=max_nfev,
        )
        seconds = time.perf_counter() - start
        results.append(
            BaselineResult(
                x=sol.x,
                final_cost=_cost(residual_np, sol.x),
                iterations=int(sol.nfev),
                evaluations=counted.calls,
                seconds=seconds,
            )
        )
    return results
