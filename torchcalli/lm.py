"""Batched Levenberg-Marquardt for many small independent least-squares problems.

The solver knows nothing of brushes: a problem is a residual function of its
variables. B problems of P variables each are solved together, every problem
with its own damping, acceptance and stopping; a problem that has stopped gets
no further residual or Jacobian calls, so the caller pays only for the problems
still running.

Cost convention: ``cost = 0.5 * ||r||^2`` per problem (as GTSAM's error and
scipy's ``least_squares(...).cost``).

Each iteration: linearise where the last step was accepted, solve the damped
normal equations with Marquardt scaling (paper Sec. V-E; Nocedal & Wright 10.3)

    (J^T J + lambda * D) delta = -J^T r,    D = max(diag(J^T J), diag_floor),

holding the variables that a bound blocks; project the trial point onto the
box bounds, evaluate its cost, accept it when the cost decreases (a NaN or Inf
step or cost is a rejection), and adapt lambda to the gain ratio.
Only J^T J (B, P, P) and J^T r (B, P) are kept between iterations, never J, so
a rejected step reuses the last linearisation at no cost. A caller's ``restart``
may give a problem that stopped with iterations left one new start (the
optimiser's: a lower order's solution of the same stroke), taken only where it
costs less than where the problem stopped.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import torch
from torch import Tensor

from torchcalli.checks import check_ranges
from torchcalli.errors import TorchcalliError

__all__ = [
    "REASONS",
    "JacobianFn",
    "LMConfig",
    "LMInfo",
    "ResidualFn",
    "RestartFn",
    "autograd_jacobian",
    "finite_difference_jacobian",
    "solve",
]

#: Why a problem stopped; ``LMInfo.reason`` holds indices into this tuple.
REASONS = (
    "running",  # not stopped (never in a returned LMInfo)
    "cost_tol",  # actual and predicted relative decrease <= cost_tol
    "step_tol",  # trial step small relative to |x|
    "grad_tol",  # scaled projected gradient <= grad_tol
    "max_iters",  # iteration budget spent
    "lambda_max",  # damping grew past lambda_max: no decrease found
    "bad_start",  # residual not finite at x0
)
RUNNING, COST_TOL, STEP_TOL, GRAD_TOL, MAX_ITERS, LAMBDA_MAX, BAD_START = range(len(REASONS))
_CONVERGED = (COST_TOL, STEP_TOL, GRAD_TOL)

#: residual(x (b, P), index (b,) long) -> r (b, R): the problems ``index`` at x.
ResidualFn = Callable[[Tensor, Tensor], Tensor]
#: jacobian(x (b, P), index (b,) long) -> (r (b, R), J (b, R, P)).
JacobianFn = Callable[[Tensor, Tensor], tuple[Tensor, Tensor]]
#: restart(x (B, P), cost (B,), rows (b,) long) -> (rows (c,) long, x (c, P)): new starts
#: for some of the problems ``rows``, which stopped before their iteration budget was spent.
RestartFn = Callable[[Tensor, Tensor, Tensor], tuple[Tensor, Tensor]]


@dataclass
class LMConfig:
    """Settings of :func:`solve`.

    Attributes:
        max_iters: iterations per problem; every trial step counts, accepted or not.
        lambda_init: initial damping (the paper's code used 1e3).
        lambda_up: factor on lambda after a rejected step, or an accepted one
            with gain ratio rho < 0.25 (> 1).
        lambda_down: factor on lambda after an accepted step with rho > 0.75
            (in (0, 1)); lambda is kept for 0.25 <= rho <= 0.75 (Marquardt's rule
            with Fletcher's 1971 thresholds).
        nielsen: Nielsen's update instead of fixed factors (Madsen, Nielsen &
            Tingleff 2004, eq. (2.21)): after an accepted step with gain ratio rho,
            lambda *= max(1/3, 1 - (2 rho - 1)^3) and nu = 2; after a rejection
            lambda *= nu and nu *= 2 (``lambda_up`` and ``lambda_down`` unused).
        lambda_min: lower clamp of lambda.
        lambda_max: a problem whose lambda would exceed this stops (``"lambda_max"``).
        cost_tol: stop when a trial step changes the cost by at most
            ``cost_tol * cost`` and the quadratic model predicted no more than that
            (MINPACK's ftol test, accepted or rejected step alike).
        step_tol: stop when a trial step has ``|delta| <= step_tol * (|x| + step_tol)``
            (Euclidean norms, as MINPACK's xtol).
        grad_tol: stop when ``max_i |g_i| / (|J_i| |r|) <= grad_tol``, g = J^T r
            with components blocked by an active bound removed, J_i the i-th column
            (MINPACK's scaled gradient, the cosine between r and a column of J).
        diag_floor: lower clamp of diag(J^T J) in the Marquardt scaling, so a
            variable the residual ignores still gets damped.

    The tolerances are relative; in float32 the cost of many residuals carries
    rounding noise of about 1e-6 relative, and tolerances of 1e-6 or more spare
    a tail of rejected steps before a problem stops.
    """

    max_iters: int = 50
    lambda_init: float = 1e-2
    lambda_up: float = 10.0
    lambda_down: float = 0.1
    nielsen: bool = False
    lambda_min: float = 1e-10
    lambda_max: float = 1e10
    cost_tol: float = 1e-8
    step_tol: float = 1e-8
    grad_tol: float = 1e-8
    diag_floor: float = 1e-6

    def __post_init__(self) -> None:
        self.check("LMConfig")

    def check(self, prefix: str = "solver") -> None:
        """Raise a one-line :class:`TorchcalliError` naming ``<prefix>.<field>``."""
        check_ranges(
            prefix,
            self,
            {
                "max_iters": (1, 100_000, True, True),
                "lambda_max": (0.0, 1e30, False, True),
                "lambda_min": (0.0, lambda c: c.lambda_max, False, True, "(up to lambda_max)"),
                "lambda_init": (
                    lambda c: c.lambda_min,
                    lambda c: c.lambda_max,
                    True,
                    True,
                    "([lambda_min, lambda_max])",
                ),
                "lambda_up": (1.0, 1e6, False, True),
                "lambda_down": (0.0, 1.0, False, False),
                "cost_tol": (0.0, 1.0, True, False),
                "step_tol": (0.0, 1.0, True, False),
                "grad_tol": (0.0, 1.0, True, False),
                "diag_floor": (0.0, 1e6, False, True),
            },
            integers=("max_iters",),
        )


@dataclass(frozen=True)
class LMInfo:
    """What happened to each problem, batch first; T = iterations of the batch.

    Attributes:
        cost: (B, T+1) cost 0.5 |r|^2 after each iteration; entry 0 is the initial
            cost; after a problem stops, its later entries repeat its final cost
            (``inf`` throughout for a ``"bad_start"`` problem).
        iterations: (B,) long, iterations run by each problem.
        converged: (B,) bool, stopped by ``cost_tol``, ``step_tol`` or ``grad_tol``.
        reason: (B,) long, index into :data:`REASONS`.
        lambda_: (B,) final damping.
        accepted: (B,) long, number of accepted steps.
        restarts: (B,) long, new starts taken from ``solve``'s ``restart`` (0 or 1).
    """

    cost: Tensor
    iterations: Tensor
    converged: Tensor
    reason: Tensor
    lambda_: Tensor
    accepted: Tensor
    restarts: Tensor

    def reason_names(self) -> list[str]:
        """The stopping reason of each problem as a string, length B."""
        return [REASONS[i] for i in self.reason.tolist()]


def finite_difference_jacobian(
    residual: ResidualFn, x: Tensor, index: Tensor, eps: float
) -> tuple[Tensor, Tensor]:
    """Central-difference Jacobian, for tests and benchmarks.

    Row i of the residual must depend on row i of ``x`` only (independent
    problems), so one perturbed call per direction serves the whole batch:
    2 P + 1 residual calls.

    Args:
        residual: residual(x (b, P), index (b,)) -> (b, R).
        x: (b, P) variables.
        index: (b,) long, rows of the full batch.
        eps: absolute step, in the units of x.
    Returns:
        r: (b, R) residual at x. J: (b, R, P), J[i, :, p] ~ d r_i / d x_ip.
    """
    r = residual(x, index)
    columns = []
    for p in range(x.shape[1]):
        dx = torch.zeros_like(x)
        dx[:, p] = eps
        columns.append((residual(x + dx, index) - residual(x - dx, index)) / (2 * eps))
    return r, torch.stack(columns, dim=-1)


def autograd_jacobian(residual: ResidualFn, *, chunk_size: int | None = None) -> JacobianFn:
    """Forward-mode Jacobian of ``residual``: the default of :func:`solve`.

    One ``torch.func.jvp`` per variable, vectorised over the P tangents with
    ``torch.func.vmap``. Row i of the residual must depend on row i of ``x`` only,
    so the tangent e_p set in every row at once gives column p of every
    problem's Jacobian. The primal pass runs once and is not batched, so code
    branching on values (masks, ``nonzero``) is fine.

    Args:
        residual: residual(x (b, P), index (b,)) -> (b, R).
        chunk_size: tangents per vectorised pass (None: all P at once); smaller
            uses less memory.
    Returns:
        jacobian(x (b, P), index (b,)) -> (r (b, R), J (b, R, P)).
    """
    if chunk_size is not None and (int(chunk_size) != chunk_size or chunk_size < 1):
        raise TorchcalliError(f"chunk_size={chunk_size}: use None or an integer >= 1")

    def jacobian(x: Tensor, index: Tensor) -> tuple[Tensor, Tensor]:
        def column(tangent: Tensor) -> tuple[Tensor, Tensor]:
            return torch.func.jvp(lambda xx: residual(xx, index), (x,), (tangent.expand_as(x),))

        basis = torch.eye(x.shape[1], dtype=x.dtype, device=x.device)
        step = basis.shape[0] if chunk_size is None else chunk_size
        # chunked by hand: vmap's own chunk_size cannot return the unbatched r
        parts = [
            torch.func.vmap(column, out_dims=(None, 0))(basis[i : i + step])
            for i in range(0, basis.shape[0], step)
        ]
        r = parts[0][0]
        _check_outputs(r, None, x.shape[0], x.shape[1])
        cols = torch.cat([c for _, c in parts], dim=0)
        return r, cols.permute(1, 2, 0)  # (P, b, R) -> (b, R, P)

    return jacobian


@dataclass
class _State:
    """Mutable per-problem state of one :func:`solve` call, all (B, ...)."""

    x: Tensor  # (B, P)
    cost: Tensor  # (B,)
    lam: Tensor  # (B,)
    nu: Tensor  # (B,) Nielsen's growth factor
    hess: Tensor  # (B, P, P) J^T J at x
    grad: Tensor  # (B, P) J^T r at x
    stale: Tensor  # (B,) bool, x moved since the last linearisation
    reason: Tensor  # (B,) long
    iterations: Tensor  # (B,) long
    accepted: Tensor  # (B,) long
    restarts: Tensor  # (B,) long
    offered: Tensor  # (B,) bool, given to the caller's restart once stopped
    history: list[Tensor] = field(default_factory=list)


def _bound(value: Tensor | None, fill: float, shape: torch.Size, like: Tensor, name: str) -> Tensor:
    """A (P,) or (B, P) bound or mask, broadcast to (B, P)."""
    if value is None:
        return torch.full(shape, fill, dtype=like.dtype, device=like.device)
    value = torch.as_tensor(value, device=like.device)
    if value.shape not in (shape, shape[1:]):
        raise TorchcalliError(
            f"{name} has shape {tuple(value.shape)}; use ({shape[1]},) or {tuple(shape)} "
            "to match x0"
        )
    return value.to(like.dtype).expand(shape)


def _check_inputs(
    x0: Tensor,
    lower: Tensor | None,
    upper: Tensor | None,
    active: Tensor | None,
) -> tuple[Tensor, Tensor, Tensor]:
    """Boundary checks; returns lower, upper (B, P) and active (B, P) bool."""
    if not isinstance(x0, Tensor) or x0.dim() != 2 or not x0.is_floating_point():
        raise TorchcalliError("x0 must be a floating-point tensor of shape (B, P)")
    if x0.shape[0] == 0 or x0.shape[1] == 0:
        raise TorchcalliError(f"x0 has shape {tuple(x0.shape)}; use B >= 1 and P >= 1")
    if not torch.isfinite(x0).all():
        raise TorchcalliError("x0 contains NaN or Inf; start every problem at finite values")
    lo = _bound(lower, -float("inf"), x0.shape, x0, "lower")
    hi = _bound(upper, float("inf"), x0.shape, x0, "upper")
    if torch.isnan(lo).any() or torch.isnan(hi).any():
        raise TorchcalliError("lower/upper contain NaN; use +-inf for no bound")
    if (lo > hi).any():
        raise TorchcalliError("lower > upper for some variables; use lower <= upper")
    if active is None:
        mask = torch.ones(x0.shape, dtype=torch.bool, device=x0.device)
    else:
        active = torch.as_tensor(active, device=x0.device)
        if active.dtype != torch.bool:
            raise TorchcalliError(f"active must be a bool tensor, got {active.dtype}")
        if active.shape not in (x0.shape, x0.shape[1:]):
            raise TorchcalliError(
                f"active has shape {tuple(active.shape)}; use ({x0.shape[1]},) or "
                f"{tuple(x0.shape)} to match x0"
            )
        mask = active.expand(x0.shape)
    return lo, hi, mask


def _project(x: Tensor, lo: Tensor, hi: Tensor, active: Tensor, keep: Tensor) -> Tensor:
    """x projected onto the box [lo, hi] where ``active``, ``keep`` elsewhere (padding)."""
    return torch.where(active, torch.maximum(torch.minimum(x, hi), lo), keep)


def _cost(r: Tensor) -> Tensor:
    """(b,) 0.5 |r|^2 of residuals (b, R), the module's cost convention."""
    return 0.5 * (r * r).sum(-1)


def _check_outputs(r: Tensor, jac: Tensor | None, b: int, p: int) -> None:
    """Checks the first residual (and Jacobian) returned by the caller's functions."""
    if not isinstance(r, Tensor) or r.dim() != 2 or r.shape[0] != b:
        shape = tuple(r.shape) if isinstance(r, Tensor) else type(r).__name__
        raise TorchcalliError(f"residual returned {shape}; it must return (b, R) for x (b, P)")
    if jac is not None and (not isinstance(jac, Tensor) or tuple(jac.shape) != (b, r.shape[1], p)):
        shape = tuple(jac.shape) if isinstance(jac, Tensor) else type(jac).__name__
        raise TorchcalliError(
            f"jacobian returned J of shape {shape}; it must be (b, R, P) = {(b, r.shape[1], p)}"
        )


def _damped_step(hess: Tensor, grad: Tensor, lam: Tensor, diag_floor: float) -> Tensor:
    """Solves (A + lam D) delta = -g, D = max(diag(A), floor), batched.

    Args:
        hess: (b, P, P) J^T J. grad: (b, P) J^T r. lam: (b,).
    Returns:
        (b, P) step; rows whose system cannot be solved hold NaN (a rejection).
    """
    # Nocedal & Wright 10.3: Marquardt scaling makes the step invariant to the
    # units of each variable; the floor keeps ignored variables damped.
    scale = hess.diagonal(dim1=-2, dim2=-1).clamp_min(diag_floor)
    system = hess + torch.diag_embed(lam[:, None] * scale)
    # LU with partial pivoting, not Cholesky: as fast at these sizes (P <= 48), and it
    # also solves a system that rounding made indefinite, with no host-side test for
    # a fallback; a singular row becomes NaN (a rejection)
    step, info = torch.linalg.solve_ex(system, -grad)
    return torch.where((info == 0)[:, None], step, torch.nan)


def _linearise(
    jacobian: JacobianFn,
    state: _State,
    rows: Tensor,
    active: Tensor,
    first: bool,
) -> None:
    """Stores J^T J and J^T r at x for ``rows``; sets the cost on the first call."""
    r, jac = jacobian(state.x[rows], rows)
    if first:
        _check_outputs(r, jac, rows.numel(), state.x.shape[1])
    r, jac = r.detach().to(state.x.dtype), jac.detach().to(state.x.dtype)
    act = active[rows].to(jac.dtype)
    # inactive variables: masking J^T J and J^T r equals zeroing J's columns
    # without a pass over J; a unit diagonal keeps the system nonsingular and
    # the zero gradient keeps their step exactly zero
    hess = torch.bmm(jac.mT, jac) * (act[:, :, None] * act[:, None, :])
    state.hess[rows] = hess + torch.diag_embed(1 - act)
    state.grad[rows] = torch.bmm(jac.mT, r[..., None])[..., 0] * act
    state.stale[rows] = False
    if first:
        cost = _cost(r)
        state.cost[rows] = cost
        bad = ~torch.isfinite(cost)
        state.cost[rows[bad]] = float("inf")
        state.reason[rows[bad]] = BAD_START


def _gradient_test(state: _State, rows: Tensor, lo: Tensor, hi: Tensor, tol: float) -> None:
    """Stops the problems ``rows`` whose scaled gradient is at most ``tol``."""
    if rows.numel():
        small = _scaled_gradient(state, rows, lo, hi) <= tol
        state.reason[rows] = torch.where(small, GRAD_TOL, state.reason[rows])


def _scaled_gradient(state: _State, rows: Tensor, lo: Tensor, hi: Tensor) -> Tensor:
    """MINPACK's gtol measure max_i |g_i| / (|J_i| |r|), bound-blocked g_i removed; (b,)."""
    x, g = state.x[rows], state.grad[rows]
    # a component pushing the descent direction -g out of the box cannot be reduced
    blocked = ((x <= lo[rows]) & (g > 0)) | ((x >= hi[rows]) & (g < 0))
    g = torch.where(blocked, torch.zeros_like(g), g)
    col_norm = state.hess[rows].diagonal(dim1=-2, dim2=-1).clamp_min(0).sqrt()
    r_norm = (2 * state.cost[rows]).clamp_min(0).sqrt()
    denom = col_norm * r_norm[:, None]
    ratio = torch.where(denom > 0, g.abs() / denom, torch.zeros_like(g))
    return ratio.amax(-1)


def solve(
    residual: ResidualFn,
    x0: Tensor,
    *,
    jacobian: JacobianFn | None = None,
    lower: Tensor | None = None,
    upper: Tensor | None = None,
    active: Tensor | None = None,
    cfg: LMConfig | None = None,
    callback: Callable[[int, Tensor, Tensor, Tensor], None] | None = None,
    restart: RestartFn | None = None,
) -> tuple[Tensor, LMInfo]:
    """Minimises 0.5 |r_b(x_b)|^2 for every problem b of a batch, independently.

    Args:
        residual: residual(x (b, P), index (b,) long) -> r (b, R), the residuals of
            the problems ``index`` (rows of the full batch) at x. Row i of r must
            depend on row i of x only. Called only for problems still running.
        x0: (B, P) initial variables (projected onto the bounds).
        jacobian: jacobian(x (b, P), index (b,)) -> (r (b, R), J (b, R, P)); None:
            :func:`autograd_jacobian` of ``residual`` (forward mode).
        lower, upper: (P,) or (B, P) box bounds, +-inf for none; trial points
            are projected onto the box.
        active: (P,) or (B, P) bool; False variables never move (padding).
        cfg: solver settings.
        callback: callback(iteration, x (B, P), cost (B,), running (B,) bool),
            called after each iteration (1, 2, ...) with copies of the state.
        restart: restart(x (B, P), cost (B,), rows) -> (rows', x'), called after an
            iteration, before its linearisation, with the batch's state and the
            problems ``rows`` that have stopped since the last call with iterations
            left (by a tolerance or ``lambda_max``; each problem once): new starts x'
            for the problems rows' among them. A new start whose cost is below the
            problem's goes on from there with a fresh lambda and the iterations left;
            the others stay stopped, so no problem's cost rises. Adds one wait for
            the device an iteration (which problems stopped).
    Returns:
        x: (B, P) solution, detached. info: :class:`LMInfo`.
    """
    cfg = LMConfig() if cfg is None else cfg
    lo, hi, act = _check_inputs(x0, lower, upper, active)
    jacobian = autograd_jacobian(residual) if jacobian is None else jacobian
    n_prob, n_var = x0.shape
    dev, dt = x0.device, x0.dtype
    x = _project(x0.detach(), lo, hi, act, x0.detach())
    state = _State(
        x=x.clone(),
        cost=torch.zeros(n_prob, dtype=dt, device=dev),
        lam=torch.full((n_prob,), cfg.lambda_init, dtype=dt, device=dev),
        nu=torch.full((n_prob,), 2.0, dtype=dt, device=dev),
        hess=torch.zeros(n_prob, n_var, n_var, dtype=dt, device=dev),
        grad=torch.zeros(n_prob, n_var, dtype=dt, device=dev),
        stale=torch.ones(n_prob, dtype=torch.bool, device=dev),
        reason=torch.zeros(n_prob, dtype=torch.long, device=dev),
        iterations=torch.zeros(n_prob, dtype=torch.long, device=dev),
        accepted=torch.zeros(n_prob, dtype=torch.long, device=dev),
        restarts=torch.zeros(n_prob, dtype=torch.long, device=dev),
        offered=torch.zeros(n_prob, dtype=torch.bool, device=dev),
    )
    _linearise(jacobian, state, torch.arange(n_prob, device=dev), act, first=True)
    _gradient_test(state, (state.reason == RUNNING).nonzero()[:, 0], lo, hi, cfg.grad_tol)
    state.history.append(state.cost.clone())
    for it in range(1, cfg.max_iters + 1):
        rows = (state.reason == RUNNING).nonzero()[:, 0]
        if rows.numel() == 0:
            break
        with torch.no_grad():
            _iterate(residual, state, rows, lo, hi, act, cfg, check=it == 1)
        running = state.reason == RUNNING
        if it == cfg.max_iters:
            state.reason[running] = MAX_ITERS
        else:
            if restart is not None:  # a restarted problem is linearised with the others
                _restart(restart, residual, state, (lo, hi, act), cfg)
                running = state.reason == RUNNING
            # linearise only where a step was accepted and the problem goes on
            moved = (running & state.stale).nonzero()[:, 0]
            if moved.numel():
                _linearise(jacobian, state, moved, act, first=False)
                _gradient_test(state, moved, lo, hi, cfg.grad_tol)
        state.history.append(state.cost.clone())
        if callback is not None:
            callback(it, state.x.clone(), state.cost.clone(), state.reason == RUNNING)
    converged = torch.zeros(n_prob, dtype=torch.bool, device=dev)
    for code in _CONVERGED:
        converged |= state.reason == code
    info = LMInfo(
        cost=torch.stack(state.history, dim=1),
        iterations=state.iterations,
        converged=converged,
        reason=state.reason,
        lambda_=state.lam,
        accepted=state.accepted,
        restarts=state.restarts,
    )
    return state.x, info


def _restart(
    restart: RestartFn,
    residual: ResidualFn,
    state: _State,
    box: tuple[Tensor, Tensor, Tensor],
    cfg: LMConfig,
) -> None:
    """Offers the problems that stopped with iterations left, each once, to ``restart``;
    a new start below a problem's cost runs on from there (linearised by the caller:
    it is marked stale)."""
    lo, hi, act = box
    fresh = (state.reason != RUNNING) & (state.reason != BAD_START) & ~state.offered
    stopped = fresh.nonzero()[:, 0]
    if stopped.numel() == 0:
        return
    state.offered[stopped] = True
    rows, x_new = restart(state.x.clone(), state.cost.clone(), stopped)
    if rows.numel() == 0:
        return
    if not bool(torch.isin(rows, stopped).all()) or tuple(x_new.shape) != (len(rows),) + tuple(
        state.x.shape[1:]
    ):
        raise TorchcalliError(
            f"restart returned rows {rows.tolist()} and x of shape {tuple(x_new.shape)}; "
            f"it must return some of the stopped rows {stopped.tolist()} and x (c, "
            f"{state.x.shape[1]}) for them"
        )
    x_old = state.x[rows]
    x_new = x_new.detach().to(x_old)
    x_new = _project(x_new, lo[rows], hi[rows], act[rows], x_old)
    with torch.no_grad():
        r = residual(x_new, rows).detach().to(x_old.dtype)
    cost = _cost(r)
    better = (torch.isfinite(cost) & (cost < state.cost[rows])).nonzero()[:, 0]
    if better.numel() == 0:
        return
    rows = rows[better]
    state.x[rows] = x_new[better]
    state.cost[rows] = cost[better]
    state.lam[rows] = cfg.lambda_init
    state.nu[rows] = 2.0
    state.reason[rows] = RUNNING
    state.restarts[rows] += 1
    state.stale[rows] = True


def _iterate(
    residual: ResidualFn,
    state: _State,
    rows: Tensor,
    lo: Tensor,
    hi: Tensor,
    act: Tensor,
    cfg: LMConfig,
    check: bool,
) -> None:
    """One trial step for the running problems ``rows``; updates ``state`` in place."""
    x, cost, lam = state.x[rows], state.cost[rows], state.lam[rows]
    hess, grad = state.hess[rows], state.grad[rows]
    # Bertsekas (1982) projected Newton: a variable on a bound that the descent
    # direction -g pushes outward is held for this step, so the clipped
    # coordinate does not distort the step of the others
    blocked = ((x <= lo[rows]) & (grad > 0)) | ((x >= hi[rows]) & (grad < 0))
    free = ~blocked
    hess_free = hess * (free[:, :, None] & free[:, None, :]) + torch.diag_embed(blocked.to(x.dtype))
    delta = _damped_step(hess_free, grad * free, lam, cfg.diag_floor)
    trial = _project(x + delta, lo[rows], hi[rows], act[rows], x)
    step = trial - x
    step_ok = torch.isfinite(step).all(-1)
    # a NaN step is evaluated at x (never at NaN) and then rejected
    trial = torch.where(step_ok[:, None], trial, x)
    r = residual(trial, rows)
    if check:
        _check_outputs(r, None, rows.numel(), x.shape[1])
    r = r.detach().to(x.dtype)
    trial_cost = _cost(r)
    ok = step_ok & torch.isfinite(trial_cost) & (trial_cost < cost)

    # gain ratio rho = actual / predicted decrease of the quadratic model, for
    # Nielsen's update (Madsen, Nielsen & Tingleff 2004, eq. (2.18))
    model = (grad * step).sum(-1) + 0.5 * (step[:, None, :] @ hess @ step[..., None])[:, 0, 0]
    predicted = -model
    rho = torch.where(predicted > 0, (cost - trial_cost) / predicted, torch.zeros_like(cost))
    nu = state.nu[rows]
    if cfg.nielsen:
        down = lam * torch.clamp(1 - (2 * rho - 1) ** 3, min=1.0 / 3.0)
        up = lam * nu
        new_nu = torch.where(ok, torch.full_like(nu, 2.0), 2 * nu)
    else:
        # Marquardt's rule with Fletcher's (1971) thresholds: an accepted step
        # whose gain ratio is poor still raises lambda, so a narrow valley does
        # not make lambda flip between too small and too large every step
        factor = torch.where(rho > 0.75, cfg.lambda_down, torch.ones_like(lam))
        factor = torch.where(rho < 0.25, cfg.lambda_up, factor)
        down, up, new_nu = lam * factor, lam * cfg.lambda_up, nu
    new_lam = torch.where(ok, down.clamp(cfg.lambda_min, cfg.lambda_max), up)
    too_damped = ~ok & (new_lam > cfg.lambda_max)
    new_lam = new_lam.clamp_max(cfg.lambda_max)

    new_cost = torch.where(ok, trial_cost, cost)
    state.x[rows] = torch.where(ok[:, None], trial, x)
    state.cost[rows] = new_cost
    state.lam[rows] = new_lam
    state.nu[rows] = new_nu
    state.stale[rows] = ok
    state.iterations[rows] += 1
    state.accepted[rows] += ok.long()

    # stopping tests; a later one takes precedence where several hold
    x_norm = torch.linalg.vector_norm(x, dim=-1)
    small_step = torch.linalg.vector_norm(step, dim=-1) <= cfg.step_tol * (x_norm + cfg.step_tol)
    # MINPACK's ftol test: neither the actual nor the predicted decrease is
    # worth another step (the rho bound guards a model that is far off)
    small_decrease = (
        step_ok
        & ((cost - trial_cost).abs() <= cfg.cost_tol * cost)
        & (predicted <= cfg.cost_tol * cost)
        & (rho <= 2)
    )
    reason = torch.full_like(rows, RUNNING)
    reason = torch.where(too_damped, torch.full_like(reason, LAMBDA_MAX), reason)
    reason = torch.where(small_step & step_ok, torch.full_like(reason, STEP_TOL), reason)
    reason = torch.where(small_decrease, torch.full_like(reason, COST_TOL), reason)
    state.reason[rows] = reason
