"""The DDP forward pass and its line search on the step size ``alpha``.

A trial step rolls the dynamics out in closed loop under the paper's control update (eq. 14,
with eps = ``alpha``; Tassa, Erez and Todorov 2012, eq. 12),

    u_i = clip(U_i + alpha k_i + K_i (x_i - X_i)),   x_0 = X_0,   x_{i+1} = F_i(x_i, u_i)

(eqs. 15-16 for the paper's arm), and compares the actual cost reduction with the one the
backward pass predicts, ``-(alpha dV1 + alpha**2 dV2)`` (Tassa 2012, eq. 13). The line search
takes the first step of :attr:`DDPOptions.trial_steps` whose ratio of the two exceeds
:attr:`DDPOptions.accept_ratio` (an Armijo condition), and where the cost along the accepted
step says that the model's curvature is off, also the minimizer of the quadratic interpolant
(:func:`interpolated_step`), keeping the cheaper; with ``fixed_step`` it takes that step
whenever its trajectory is finite.

A barrier term on the states (a problem with :class:`~optimizers.problem.SoftStateBounds`) is
invisible to the quadratic model of a nominal trajectory that keeps inside its thresholds: the
model's step may then run deep into the barrier, be rejected, and the halving schedule
approaches the thresholds only geometrically, one iteration per halving of the distance. After
a rejected full step the search therefore tries the step that the linearized dynamics carry
just ``depth`` past the nearest threshold (:func:`step_to_bounds`, Nocedal and Wright's
fraction to the boundary, Sec. 19.2, for a soft bound), so that the next model sees the
barrier's curvature.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import partial

import numba
import numpy as np

from mybot.optimizers.backward_pass import BackwardPass, Expansion
from mybot.optimizers.ddp_options import DDPOptions
from mybot.optimizers.problem import ClosedLoopRollout, StateBounds, TrajectoryProblem

Rollout = Callable[
    [np.ndarray, np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None],
    tuple[np.ndarray, np.ndarray],
]
"""``(X, feedforward, K, u_min, u_max) -> (X_new, U_new)``, as
:meth:`ClosedLoopRollout.closed_loop_rollout`."""


def closed_loop_rollout_of(problem: TrajectoryProblem) -> Rollout:
    """The forward pass's rollout for ``problem``: its own
    :meth:`~ClosedLoopRollout.closed_loop_rollout` where it implements
    :class:`ClosedLoopRollout`, else :func:`step_by_step_rollout` over its ``step``."""
    if isinstance(problem, ClosedLoopRollout):
        return problem.closed_loop_rollout
    return partial(step_by_step_rollout, problem)


def step_by_step_rollout(
    problem: TrajectoryProblem,
    X: np.ndarray,
    feedforward: np.ndarray,
    K: np.ndarray,
    u_min: np.ndarray | None,
    u_max: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray]:
    """The closed-loop rollout of the module docstring by N calls of ``problem.step`` in order
    (for problems without :class:`ClosedLoopRollout`)."""
    X_new, U_new = np.empty_like(X), np.empty_like(feedforward)
    X_new[0] = X[0]
    x = X_new[0]
    for i in range(feedforward.shape[0]):
        u = feedforward[i] + K[i] @ (x - X[i])
        if u_min is not None:
            u = np.clip(u, u_min, u_max)
        U_new[i] = u
        X_new[i + 1] = problem.step(i, x, u)
        x = X_new[i + 1]
    return X_new, U_new


def forward_pass(
    rollout: Rollout,
    X: np.ndarray,
    U: np.ndarray,
    k: np.ndarray,
    K: np.ndarray,
    alpha: float,
    u_min: np.ndarray | None,
    u_max: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray] | None:
    """States and controls of the update of the module docstring (eq. 14) for step ``alpha``;
    ``None`` if a state is not finite (checked once, after the rollout)."""
    X_new, U_new = rollout(X, U + alpha * k, K, u_min, u_max)
    return (X_new, U_new) if np.isfinite(X_new).all() else None


@dataclass(frozen=True)
class Trial:
    """One forward trial of :func:`try_step`.

    Attributes
    ----------
    alpha : float
        Its step size.
    expected_reduction : float
        ``-(alpha dV1 + alpha**2 dV2)``.
    actual_reduction : float
        Nominal cost minus the trial's cost; ``-inf`` if the trial is not finite.
    X, U : ndarray or None
        Its trajectory; ``None`` if a state is not finite.
    cost : float
        Its cost; ``inf`` if it is not finite.
    """

    alpha: float
    expected_reduction: float
    actual_reduction: float
    X: np.ndarray | None
    U: np.ndarray | None
    cost: float

    @property
    def finite(self) -> bool:
        """Whether the trajectory and its cost are finite."""
        return bool(np.isfinite(self.cost))


@dataclass(frozen=True)
class SearchContext:
    """What every trial of one iteration's line search shares: the problem and its rollout,
    the nominal trajectory ``X, U`` and its ``cost``, the backward pass's gains and expected
    reduction, and the control bounds; for :func:`step_to_bounds`, the expansion whose
    linearized dynamics the gains were computed on and the problem's soft state bounds."""

    problem: TrajectoryProblem
    rollout: Rollout
    X: np.ndarray
    U: np.ndarray
    cost: float
    backward: BackwardPass
    u_min: np.ndarray | None
    u_max: np.ndarray | None
    expansion: Expansion | None = None
    bounds: StateBounds | None = None


def try_step(context: SearchContext, alpha: float) -> Trial:
    """Roll out step ``alpha`` (:func:`forward_pass`) and measure its cost reduction against
    the backward pass's prediction."""
    c, backward = context, context.backward
    expected = backward.expected_reduction(alpha)
    trajectory = forward_pass(c.rollout, c.X, c.U, backward.k, backward.K, alpha, c.u_min, c.u_max)
    trial_cost = np.inf if trajectory is None else float(c.problem.cost(*trajectory))
    if not np.isfinite(trial_cost):
        return Trial(alpha, expected, -np.inf, None, None, np.inf)
    return Trial(alpha, expected, c.cost - trial_cost, *trajectory, trial_cost)


def accepts(trial: Trial, options: DDPOptions) -> bool:
    """The acceptance test of the module docstring: a finite trial whose actual / expected
    reduction exceeds ``accept_ratio`` (any finite trial with ``fixed_step``). Where the
    model predicts no decrease the ratio is the sign of the actual reduction."""
    if not trial.finite:
        return False
    if options.fixed_step is not None:
        return True
    expected, actual = trial.expected_reduction, trial.actual_reduction
    ratio = actual / expected if expected > 0 else np.sign(actual)
    return bool(ratio > options.accept_ratio)


@dataclass(frozen=True)
class LineSearch:
    """Outcome of :func:`line_search`: the last trial, whether it was accepted, and how many
    distinct trials it rolled out."""

    trial: Trial
    accepted: bool
    rollouts: int


def line_search(context: SearchContext, options: DDPOptions) -> LineSearch:
    """Try the steps of ``options.trial_steps`` in order (:func:`try_step`) until one
    :func:`accepts`; the last trial if none does. After a rejected first (full) step, the
    :func:`step_to_bounds` is tried next where it is shorter than the schedule's next step, and
    the schedule goes on below it (``options.step_to_bounds``, not with ``fixed_step``). After
    an accepted step ``alpha`` whose :func:`interpolated_step` ``a`` (capped at
    ``max_extrapolation * alpha``) lies outside ``[overshoot_ratio * alpha, alpha /
    overshoot_ratio]``, step ``a`` is tried too (unless it was, e.g. the rejected step twice
    as long) and the cheaper of the two trials is taken (not with ``fixed_step``)."""
    schedule = list(options.trial_steps)
    trials: dict[float, Trial] = {}

    def trial_of(alpha: float) -> Trial:
        if alpha not in trials:
            trials[alpha] = try_step(context, alpha)
        return trials[alpha]

    bounded_next = options.fixed_step is None and options.step_to_bounds
    while schedule:
        trial = trial_of(schedule.pop(0))
        if accepts(trial, options):
            if options.fixed_step is None and options.overshoot_ratio > 0:
                trial = _with_interpolated_step(context, trial, trial_of, options)
            return LineSearch(trial, accepted=True, rollouts=len(trials))
        if bounded_next:
            bounded_next = False
            bounded = step_to_bounds(context)
            if bounded is not None and schedule and bounded < schedule[0]:
                schedule = [bounded] + [a for a in schedule if a < bounded]
    return LineSearch(trial, accepted=False, rollouts=len(trials))


def _with_interpolated_step(
    context: SearchContext,
    trial: Trial,
    trial_of: Callable[[float], Trial],
    options: DDPOptions,
) -> Trial:
    """The accepted ``trial`` or, where the :func:`interpolated_step` lies outside the
    overshoot band and its trial is cheaper, that one (:func:`line_search`)."""
    alpha, ratio = trial.alpha, options.overshoot_ratio
    other = min(interpolated_step(context.backward.dV1, trial), options.max_extrapolation * alpha)
    if ratio <= other / alpha <= 1 / ratio:
        return trial
    second = trial_of(other)
    return second if second.finite and second.cost < trial.cost else trial


def step_to_bounds(context: SearchContext) -> float | None:
    """The step ``alpha`` in (0, 1) whose linearized trajectory reaches ``depth`` past a soft
    state bound first, where the full step's would run deeper (module docstring); ``None``
    without bounds or expansion, or where no state crosses deeper than ``depth``.

    The linearized trajectory of step ``alpha`` is ``X + alpha dX`` with ``dX`` the states of
    ``dx_{i+1} = f_x dx_i + f_u (k_i + K_i dx_i)``, ``dx_0 = 0`` (the backward pass's model, to
    first order in ``alpha``; control bounds are ignored). Each state ``j`` at step ``i`` whose
    penetration ``p`` (:meth:`~optimizers.problem.StateBounds.penetration`) rises from
    ``p0 <= 0`` (inside the thresholds, where the model sees no barrier) to ``p1 > depth``
    over the full step reaches ``depth`` at ``(depth - p0) / (p1 - p0)``; the step is the
    smallest of these. A state already past a threshold is left out: the model carries the
    barrier's curvature there."""
    bounds, expansion = context.bounds, context.expansion
    if bounds is None or expansion is None:
        return None
    backward = context.backward
    dX = _linearized_step(
        expansion.fx,
        expansion.fu,
        np.ascontiguousarray(backward.k),
        np.ascontiguousarray(backward.K),
    )
    before = bounds.penetration(context.X)
    after = bounds.penetration(context.X + dX)
    crossing = (before <= 0.0) & (after > bounds.depth)
    if not crossing.any():
        return None
    return float(np.min((bounds.depth - before[crossing]) / (after[crossing] - before[crossing])))


@numba.njit(cache=True)
def _linearized_step(fx, fu, k, K):
    """dX (N+1, nx) of :func:`step_to_bounds`: the full step through the linearized dynamics."""
    n, nx = fx.shape[0], fx.shape[1]
    dX = np.zeros((n + 1, nx))
    for i in range(n):
        du = k[i] + K[i] @ dX[i]
        dX[i + 1] = fx[i] @ dX[i] + fu[i] @ du
    return dX


def interpolated_step(slope: float, trial: Trial) -> float:
    """The minimizer of the quadratic ``phi(a) = J + slope a + c a**2`` through the nominal
    cost ``J`` with the exact initial slope ``slope`` = dV1 (the directional derivative of the
    cost along the step at ``a = 0``) and the trial's cost at ``a = trial.alpha`` (Nocedal and
    Wright, Numerical Optimization, Sec. 3.5); ``inf`` if that quadratic is not convex.

    With the backward pass's own curvature dV2 in place of ``c`` this is the full step
    ``a = 1`` of a Newton step (dV1 = -2 dV2). A trial that reduces the cost by less than the
    model predicts has a larger ``c`` and a shorter minimizer (the step overshot the minimum
    along its path), one that reduces it by more a longer one; either way the model's step
    leaves the fraction ``|1 - alpha / a|`` of the distance to that minimum for the next
    iteration, a linear rate that the interpolated step removes. A concave interpolant (the
    cost falls faster than linearly) gives ``inf``, which :func:`line_search` caps.
    """
    a = trial.alpha
    curvature = (-trial.actual_reduction - slope * a) / a**2
    return -slope / (2.0 * curvature) if curvature > 0 else np.inf
