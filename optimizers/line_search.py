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
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import partial

import numpy as np

from mybot.optimizers.backward_pass import BackwardPass
from mybot.optimizers.ddp_options import DDPOptions
from mybot.optimizers.problem import ClosedLoopRollout, TrajectoryProblem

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
    reduction, and the control bounds."""

    problem: TrajectoryProblem
    rollout: Rollout
    X: np.ndarray
    U: np.ndarray
    cost: float
    backward: BackwardPass
    u_min: np.ndarray | None
    u_max: np.ndarray | None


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
    """Outcome of :func:`line_search`: the last trial and whether it was accepted."""

    trial: Trial
    accepted: bool


def line_search(context: SearchContext, options: DDPOptions) -> LineSearch:
    """Try the steps of ``options.trial_steps`` in order (:func:`try_step`) until one
    :func:`accepts`; the last trial if none does. After an accepted step ``alpha`` whose
    :func:`interpolated_step` ``a`` (capped at ``max_extrapolation * alpha``) lies outside
    ``[overshoot_ratio * alpha, alpha / overshoot_ratio]``, step ``a`` is tried too and the
    cheaper of the two trials is taken (not with ``fixed_step``)."""
    for alpha in options.trial_steps:
        trial = try_step(context, alpha)
        if accepts(trial, options):
            slope = context.backward.dV1
            other = min(interpolated_step(slope, trial), options.max_extrapolation * alpha)
            ratio = options.overshoot_ratio
            if options.fixed_step is None and ratio > 0 and not ratio <= other / alpha <= 1 / ratio:
                second = try_step(context, other)
                if second.finite and second.cost < trial.cost:
                    trial = second
            return LineSearch(trial, accepted=True)
    return LineSearch(trial, accepted=False)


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
