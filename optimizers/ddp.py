"""Discrete-time differential dynamic programming (DDP) and iLQR: :func:`solve`.

The solver minimizes ``sum_i l_i(x_i, u_i) + l_N(x_N)`` subject to ``x_{i+1} = F_i(x_i, u_i)``
for any :class:`~optimizers.problem.TrajectoryProblem` by the paper's iteration (eqs. 8-14;
Jacobson and Mayne 1970; Tassa, Erez and Todorov, IROS 2012). Each iteration

1. evaluates the derivatives along the nominal trajectory ``(X, U)`` (the problem's
   ``derivatives``; skipped after a rejected step, whose nominal trajectory is unchanged),
2. runs the backward pass from ``V_N = l_N`` (eq. 12) down to step 0: the expansion ``Q`` of
   eq. (11), the gains ``k``, ``K`` of ``Q_uu + mu I`` and the value update of eq. (10)
   (:func:`~optimizers.backward_pass.backward_pass`), raising the regularization ``mu`` until
   ``Q_uu + mu I`` is positive definite (:func:`regularized_backward_pass`),
3. checks the stopping rules (:func:`stopping_criteria`),
4. runs the line search of the forward pass ``u_i = clip(U_i + alpha k_i + K_i (x_i - X_i))``
   (eq. 14) through the dynamics (:func:`~optimizers.line_search.line_search`; shortened to
   the problem's soft state bounds where it has them), and
5. on an accepted step makes its trajectory the nominal one and lowers ``mu``, else raises
   ``mu`` (:mod:`optimizers.regularization`) and retries the backward pass on the same
   derivatives.

The parts live in :mod:`optimizers.backward_pass`, :mod:`optimizers.line_search` and
:mod:`optimizers.regularization`; the settings in :mod:`optimizers.ddp_options` and the result
types in :mod:`optimizers.ddp_result`, re-exported here.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from mybot.optimizers.backward_pass import BackwardPass, Expansion, backward_pass, expand
from mybot.optimizers.ddp_options import DDPOptions, control_bounds
from mybot.optimizers.ddp_result import DDPResult, DDPStatus, IterationLog
from mybot.optimizers.line_search import (
    SearchContext,
    Trial,
    closed_loop_rollout_of,
    line_search,
)
from mybot.optimizers.problem import (
    ResidualCurvature,
    SoftStateBounds,
    TrajectoryProblem,
    check_problem,
    validate_trajectory,
)
from mybot.optimizers.regularization import (
    MAX_REGULARIZATION_AT_CONVERGENCE,
    decrease_regularization,
    increase_regularization,
    regularization_floor,
)

__all__ = ["DDPOptions", "DDPResult", "DDPStatus", "IterationLog", "solve"]


def initial_trajectory(
    problem: TrajectoryProblem,
    x0: np.ndarray,
    U: np.ndarray,
    u_min: np.ndarray | None,
    u_max: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray, float]:
    """The first nominal trajectory: ``U`` clipped into the limits, its rollout from ``x0`` and
    its cost.

    Raises
    ------
    ValueError
        If the rollout or the cost is not finite.
    """
    if u_min is not None:
        U = np.clip(U, u_min, u_max)
    X = np.array(problem.rollout(x0, U), dtype=float)
    if not np.isfinite(X).all():
        first = int(np.argmax(~np.isfinite(X).all(axis=1)))
        raise ValueError(
            f"the initial rollout is not finite (first at X[{first}]); choose another U0 or x0"
        )
    cost = float(problem.cost(X, U))
    if not np.isfinite(cost):
        raise ValueError(f"the cost of the initial trajectory is {cost}; choose another U0 or x0")
    return X, U, cost


def step_bounds(
    U: np.ndarray, u_min: np.ndarray | None, u_max: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray] | tuple[None, None]:
    """The bounds ``u_min - U <= du <= u_max - U`` of the backward pass's control step, or
    ``(None, None)`` without control limits."""
    return (None, None) if u_min is None else (u_min - U, u_max - U)


def regularized_backward_pass(
    expansion: Expansion,
    U: np.ndarray,
    reg: float,
    delta: float,
    floor: float,
    u_min: np.ndarray | None,
    u_max: np.ndarray | None,
    o: DDPOptions,
) -> tuple[BackwardPass | None, float, float]:
    """The backward pass with the smallest ``mu`` of the schedule, from ``reg``, for which
    ``Q_uu + mu I`` is positive definite at every step; ``None`` (with the ``mu`` beyond
    ``o.reg_max`` that ended the search) if there is none; ``mu`` rises to at least ``floor``
    (:func:`~optimizers.regularization.regularization_floor`). Controls are bounded by
    ``u_min - U <= du <= u_max - U`` (:func:`step_bounds`). Returns the pass and the new
    ``(mu, delta)``."""
    lower, upper = step_bounds(U, u_min, u_max)
    while (backward := backward_pass(expansion, reg, lower, upper)) is None:
        reg, delta = increase_regularization(reg, delta, o, floor)
        if reg > o.reg_max:
            break
    return backward, reg, delta


CURVATURE_FRACTIONS = (1.0, 0.5, 0.25)
"""The fractions of the problem's residual curvature :func:`curved_backward_pass` tries."""
CURVATURE_MIN_STEP = 0.5
"""An accepted step shorter than this on a model with residual curvature makes the next
iteration a Gauss-Newton one: that model was poor along its own step (nearly singular where
the residual curvature cancels the Gauss-Newton one), and it would keep predicting a long
step that the line search cuts, so that its expected reduction never meets the stopping test
(a random reach crawled through 80 iterations at steps of 1e-3)."""


def curved_backward_pass(
    expansion: Expansion,
    curvature: np.ndarray | None,
    U: np.ndarray,
    reg: float,
    delta: float,
    floor: float,
    u_min: np.ndarray | None,
    u_max: np.ndarray | None,
    o: DDPOptions,
) -> tuple[BackwardPass | None, float, float, Expansion]:
    """The backward pass on ``l_xx`` plus the largest of :data:`CURVATURE_FRACTIONS` times
    ``curvature`` for which ``Q_uu + mu I`` is positive definite at the current ``mu``; where
    none is (or without ``curvature``), :func:`regularized_backward_pass` on the Gauss-Newton
    expansion. Returns the pass, ``(mu, delta)`` and the expansion it ran on.

    The residuals' curvature turns the Gauss-Newton model's linear convergence near an optimum
    with nonzero residuals into Newton's, but it is indefinite: used whole, it made Q_uu
    indefinite, kept mu above the convergence test's limit and stopped random reaches at
    ``max_iterations``. Scaled down until the pass needs no more regularization than the
    Gauss-Newton one, it keeps the model's curvature where it is safe and drops it where not.
    """
    if curvature is not None:
        lower, upper = step_bounds(U, u_min, u_max)
        for fraction in CURVATURE_FRACTIONS:
            curved = dataclasses.replace(expansion, lxx=expansion.lxx + fraction * curvature)
            backward = backward_pass(curved, reg, lower, upper)
            if backward is not None:
                return backward, reg, delta, curved
    backward, reg, delta = regularized_backward_pass(
        expansion, U, reg, delta, floor, u_min, u_max, o
    )
    return backward, reg, delta, expansion


def gradient_norm(k: np.ndarray, U: np.ndarray) -> float:
    """``max_i,j |k_ij| / (|U_ij| + 1)``: the feedforward step relative to the controls, Tassa
    2012's gradient criterion in maximum form (0 at a stationary point)."""
    return float(np.max(np.abs(k) / (np.abs(U) + 1.0)))


def stopping_criteria(
    backward: BackwardPass, gradient: float, reg: float, cost: float, o: DDPOptions
) -> DDPStatus | None:
    """The status to stop with after a backward pass, or ``None`` to go on.

    Only while ``mu < 1e-5`` and without ``fixed_step``: converged when ``gradient`` (the
    :func:`gradient_norm`) is below ``tol_gradient``, or when the full-step expected reduction
    ``-(dV1 + dV2)`` is below ``tol_expected_reduction * |cost|``.
    """
    if o.fixed_step is not None or not reg < MAX_REGULARIZATION_AT_CONVERGENCE:
        return None
    if gradient < o.tol_gradient:
        return DDPStatus.CONVERGED_GRADIENT
    if backward.expected_reduction(1.0) < o.tol_expected_reduction * abs(cost):
        return DDPStatus.CONVERGED_EXPECTED_REDUCTION
    return None


def solve(
    problem: TrajectoryProblem,
    x0: np.ndarray,
    U0: np.ndarray,
    options: DDPOptions | None = None,
) -> DDPResult:
    """Optimize the controls of ``problem`` from ``x0`` with DDP or iLQR (module docstring).

    Parameters
    ----------
    problem : TrajectoryProblem
        If it also implements :class:`~optimizers.problem.ClosedLoopRollout`, the forward
        pass uses its ``closed_loop_rollout``; else N calls of its ``step``.
    x0 : array_like, shape (nx,)
        Initial state.
    U0 : array_like, shape (N, nu)
        Initial control sequence; clipped into the control limits if there are any.
    options : DDPOptions, optional

    Returns
    -------
    DDPResult
        Its trajectory is always finite. Numerical trouble (an indefinite ``Q_uu``, non-finite
        trial trajectories) raises the regularization; when that exceeds ``reg_max`` the solver
        stops with status ``"regularization_exceeded"`` (backward pass) or
        ``"line_search_failed"`` (forward pass).

    Raises
    ------
    TypeError
        If ``problem`` lacks a member of :class:`~optimizers.problem.TrajectoryProblem`.
    ValueError
        For inputs of the wrong shape or with non-finite values, control limits that do not
        match ``problem.control_dim``, or a non-finite initial rollout or cost.
    """
    o = options if options is not None else DDPOptions()
    start = time.perf_counter()
    check_problem(problem)
    rollout = closed_loop_rollout_of(problem)
    x0, U = validate_trajectory(problem, x0, U0)
    u_min, u_max = control_bounds(o, problem.control_dim)
    X, U, cost = initial_trajectory(problem, x0, U, u_min, u_max)
    bounds = problem.soft_state_bounds() if isinstance(problem, SoftStateBounds) else None
    curved = o.residual_curvature and o.method == "ilqr" and isinstance(problem, ResidualCurvature)

    n, nu, nx = problem.horizon, problem.control_dim, problem.state_dim
    second_order = o.method == "ddp"
    k, K = np.zeros((n, nu)), np.zeros((n, nu, nx))
    Vx, Vxx, X_expansion = np.zeros((n + 1, nx)), np.zeros((n + 1, nx, nx)), X
    reg, delta = o.reg_init, 1.0
    expansion = curvature = None
    paused = False  # the next expansion leaves out the residual curvature
    cost_history, log = [cost], []
    timings = {"derivatives": 0.0, "backward": 0.0, "forward": 0.0}
    status = DDPStatus.FIXED_STEP if o.fixed_step is not None else DDPStatus.MAX_ITERATIONS
    if o.verbose:
        print(f"{'iter':>4} {'cost':>14} {'expected':>10} {'actual':>10} {'step':>8} {'reg':>8}")

    for iteration in range(o.max_iterations):
        t0 = time.perf_counter()
        if expansion is None:
            expansion = expand(problem.derivatives(X, U, second_order), nx, nu, n, second_order)
            curvature = problem.residual_curvature(X, U) if curved and not paused else None
            floor = regularization_floor(expansion.luu, o)
        t1 = time.perf_counter()
        backward, reg, delta, model = curved_backward_pass(
            expansion, curvature, U, reg, delta, floor, u_min, u_max, o
        )
        t2 = time.perf_counter()
        timings["derivatives"] += t1 - t0
        timings["backward"] += t2 - t1
        if backward is None:
            status = DDPStatus.REGULARIZATION_EXCEEDED
            break
        k, K, Vx, Vxx, X_expansion = backward.k, backward.K, backward.Vx, backward.Vxx, X
        gradient = gradient_norm(k, U)

        converged = stopping_criteria(backward, gradient, reg, cost, o)
        if converged is None:
            context = SearchContext(
                problem, rollout, X, U, cost, backward, u_min, u_max, model, bounds
            )
            search = line_search(context, o)
            trial, accepted, rollouts = search.trial, search.accepted, search.rollouts
        else:
            trial = Trial(0.0, backward.expected_reduction(1.0), 0.0, None, None, cost)
            accepted, rollouts = False, 0
        t3 = time.perf_counter()
        timings["forward"] += t3 - t2

        entry = IterationLog(
            iteration=iteration,
            cost=trial.cost if accepted else cost,
            expected_reduction=trial.expected_reduction,
            actual_reduction=trial.actual_reduction,
            step=trial.alpha,
            regularization=reg,
            gradient_norm=gradient,
            accepted=accepted,
            time_derivatives=t1 - t0,
            time_backward=t2 - t1,
            time_forward=t3 - t2,
            rollouts=rollouts,
        )
        log.append(entry)
        if o.verbose:
            print(
                f"{iteration:4d} {entry.cost:14.6e} {entry.expected_reduction:10.3e} "
                f"{entry.actual_reduction:10.3e} {entry.step:8.2e} {reg:8.1e}"
            )
        if o.callback is not None:
            o.callback(entry)

        if converged is not None:
            status = converged
            break
        if accepted:
            paused = model is not expansion and trial.alpha < CURVATURE_MIN_STEP
            X, U, cost = trial.X, trial.U, trial.cost
            cost_history.append(cost)
            expansion = None
            reg, delta = decrease_regularization(reg, delta, o, floor)
        else:
            reg, delta = increase_regularization(reg, delta, o, floor)
            if reg > o.reg_max:
                status = DDPStatus.LINE_SEARCH_FAILED
                break

    timings["total"] = time.perf_counter() - start
    return DDPResult(
        X=X,
        U=U,
        k=k,
        K=K,
        value_gradient=Vx,
        value_hessian=Vxx,
        expansion_X=X_expansion,
        cost=cost,
        cost_history=cost_history,
        log=log,
        status=status,
        iterations=len(log),
        timings=timings,
    )
