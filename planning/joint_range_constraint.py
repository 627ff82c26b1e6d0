"""Hard joint ranges: an augmented-Lagrangian outer loop around the solve.

The joint-range term of the cost (:mod:`mybot_env.joint_range_cost`) is a barrier, not a
constraint: where tracking pays enough, a plan may ride it past a range's end (a reach that
starts with ELY exactly on its limit, the paper's q4 <= 0, is the usual case). MuJoCo then
pushes back with its limit constraint, whose force the plan did not model. Here the ranges
become constraints on the planned states x_2..x_N (x_1's positions and velocities follow from
x_0 alone: the torque tau_0 is held over the first step, eqs. 15-16),

    c_ij = q_ij - (upper_j - delta_i) <= 0,   c'_ij = (lower_j + delta_i) - q_ij <= 0,

aimed the clearance delta_i inside each range, so that the plan keeps clear of the range's
end, where MuJoCo's limit constraint switches on and the step stops being smooth. From a start
at rest the torque rate moves a joint by about u t^3 / (6 M), so a start on a range's end (the
paper's ELY) can only leave it gradually: delta_i grows as ((i - 1) / R)^3 over the first
R = :data:`CLEARANCE_RAMP` steps to delta = :data:`RANGE_CLEARANCE`. They are enforced as
ALTRO does (Howell et al., IROS 2019): each solve minimizes J plus the
Powell-Hestenes-Rockafellar term

    phi(c, lambda, rho) = (max(0, lambda + rho c)^2 - lambda^2) / (2 rho)

summed over every step, joint and side, from the last solve's controls; between solves the
multipliers move to lambda <- max(0, lambda + rho c) and the penalty rho grows by
:data:`PENALTY_GROWTH`, until every state lies at least delta_i / 2 inside its range. phi is zero
for an inactive constraint (lambda = 0, c < 0). The loop only runs for a plan that leaves a
range by more than :data:`RANGE_TOLERANCE`; any other plan (the paper's task, and most random
reaches) is returned exactly as it was solved. ``lower`` and ``upper`` are the model's ranges
widened to the start posture where that lies outside them (a state no plan can move).

Why this method: the term is smooth (C1, with the curvature rho where it acts) and diagonal in
q, so it enters l_x and l_xx like the barrier, with no change to the solver; the multipliers let
the constraint hold to any tolerance at a moderate rho, where a pure penalty would need a
weight that ruins the conditioning of the backward pass. A stagewise SQP (mim-solvers' CSQP)
holds bounds inside each iteration instead, at the price of a QP per iteration.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import TYPE_CHECKING

import mujoco
import numpy as np

from mybot.optimizers.ddp import DDPOptions, DDPResult, solve

if TYPE_CHECKING:
    from mybot.planning.problem import MyBotProblem

RANGE_TOLERANCE = 1e-7
"""The largest excursion past a range (rad) that a plan may keep without a constrained solve."""

RANGE_CLEARANCE = 1e-5
"""delta (rad): how far inside each range the constrained solve aims (module docstring)."""

CLEARANCE_RAMP = 10
"""R: the steps over which the clearance grows from 0 to :data:`RANGE_CLEARANCE`."""

FIRST_CONSTRAINED_STEP = 2
"""The first state whose positions the controls move (eqs. 15-16 hold tau_0 over step 0)."""

INITIAL_PENALTY = 100.0
"""rho of the first constrained solve. The barrier's own curvature is Ts w = 1 per step at the
default weight, so the first solve already weighs a range's end a hundred times more."""

PENALTY_GROWTH = 10.0
"""The factor by which rho grows between constrained solves."""

MAX_OUTER_ITERATIONS = 8
"""Constrained solves after the first one, at most (rho then reaches 1e9)."""


@dataclass(frozen=True)
class RangeMultipliers:
    """The augmented-Lagrangian term of the bounds ``lower``, ``upper`` (N+1, nv) on the joint
    positions of states :data:`FIRST_CONSTRAINED_STEP`..N: multipliers ``upper_multipliers``,
    ``lower_multipliers`` (N+1, nv) (the rows before stay zero) and the penalty rho."""

    lower: np.ndarray
    upper: np.ndarray
    lower_multipliers: np.ndarray
    upper_multipliers: np.ndarray
    penalty: float

    @classmethod
    def zero(
        cls, lower: np.ndarray, upper: np.ndarray, penalty: float = INITIAL_PENALTY
    ) -> RangeMultipliers:
        """All multipliers zero: the first constrained solve is a pure quadratic penalty."""
        return cls(lower, upper, np.zeros(lower.shape), np.zeros(lower.shape), float(penalty))

    def _shifted(self, positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """max(0, lambda + rho c) of each side (N+1, nv), zero before the first constrained
        step."""
        upper = np.maximum(0.0, self.upper_multipliers + self.penalty * (positions - self.upper))
        lower = np.maximum(0.0, self.lower_multipliers + self.penalty * (self.lower - positions))
        upper[:FIRST_CONSTRAINED_STEP] = lower[:FIRST_CONSTRAINED_STEP] = 0.0
        return upper, lower

    def value(self, positions: np.ndarray) -> float:
        """Sum of phi over the constrained steps, joints and sides, for joint positions
        (N+1, nv)."""
        upper, lower = self._shifted(positions)
        squares = upper**2 + lower**2 - self.upper_multipliers**2 - self.lower_multipliers**2
        return float(np.sum(squares)) / (2.0 * self.penalty)

    def gradient(self, positions: np.ndarray) -> np.ndarray:
        """d phi / dq (N+1, nv): max(0, lambda + rho c) times dc/dq = +1 (upper), -1 (lower)."""
        upper, lower = self._shifted(positions)
        return upper - lower

    def hessian_diagonal(self, positions: np.ndarray) -> np.ndarray:
        """d^2 phi / dq^2 (N+1, nv), diagonal in q: rho where a side's term acts, else 0."""
        upper, lower = self._shifted(positions)
        return self.penalty * ((upper > 0.0) | (lower > 0.0))

    def updated(self, positions: np.ndarray) -> RangeMultipliers:
        """The multipliers of the next solve, lambda <- max(0, lambda + rho c), and rho grown by
        :data:`PENALTY_GROWTH`."""
        upper, lower = self._shifted(positions)
        return dataclasses.replace(
            self,
            lower_multipliers=lower,
            upper_multipliers=upper,
            penalty=self.penalty * PENALTY_GROWTH,
        )


def model_ranges(model: mujoco.MjModel, start_positions: np.ndarray) -> tuple[np.ndarray, ...]:
    """The ranges (lower, upper) (nv,) that MuJoCo enforces on ``model``'s hinges (unlimited
    joints get infinite ones), widened to ``start_positions`` where those lie outside."""
    limited = model.jnt_limited.astype(bool)
    lower = np.where(limited, model.jnt_range[:, 0], -np.inf)
    upper = np.where(limited, model.jnt_range[:, 1], np.inf)
    return np.minimum(lower, start_positions), np.maximum(upper, start_positions)


def aimed_bounds(
    lower: np.ndarray, upper: np.ndarray, horizon: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The bounds (N+1, nv) that the constrained solve aims at, delta_i inside ``lower``,
    ``upper`` (nv,), and the clearance delta_i (N+1, 1) (module docstring)."""
    steps = np.arange(horizon + 1, dtype=float)[:, None]
    ramp = np.clip((steps - 1.0) / CLEARANCE_RAMP, 0.0, 1.0) ** 3
    clearance = RANGE_CLEARANCE * ramp
    return lower + clearance, upper - clearance, clearance


def range_excursion(positions: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> float:
    """How far (rad) the joint positions (T, nv) leave [lower, upper] at most; 0 inside."""
    beyond = np.maximum(positions - upper, lower - positions)
    return float(max(0.0, np.max(beyond)))


def solve_within_ranges(
    problem: MyBotProblem,
    result: DDPResult,
    options: DDPOptions,
    tolerance: float = RANGE_TOLERANCE,
) -> DDPResult:
    """``result`` (a solve of ``problem``) if its states keep inside the joint ranges to
    ``tolerance``; otherwise the outer loop of the module docstring, from its controls, until
    every state x_2..x_N lies at least delta / 2 inside its range.

    The returned result is the last solve's, with ``cost`` J without the augmented-Lagrangian
    term (eq. 7's, as the environment scores it), ``cost_history``, ``log`` and ``timings``
    of every solve in turn (each solve's history starts with its own first iterate, term
    included) and ``iterations`` their sum. It may still
    leave a range where the loop ran out of :data:`MAX_OUTER_ITERATIONS` (or a solve stopped
    without converging): check :func:`range_excursion` of ``X``.
    """
    nv = problem.model.nv
    lower, upper = model_ranges(problem.model, problem.initial_state[:nv])
    if range_excursion(result.X[1:, :nv], lower, upper) <= tolerance:
        return result
    aimed_lower, aimed_upper, clearance = aimed_bounds(lower, upper, problem.horizon)
    first = FIRST_CONSTRAINED_STEP
    solves = [result]
    multipliers = RangeMultipliers.zero(aimed_lower, aimed_upper)
    try:
        for _ in range(MAX_OUTER_ITERATIONS):
            problem.range_multipliers = multipliers
            result = solve(problem, problem.initial_state, result.U, options)
            solves.append(result)
            positions = result.X[first:, :nv]
            beyond = np.maximum(positions - aimed_upper[first:], aimed_lower[first:] - positions)
            if np.all(beyond <= 0.5 * clearance[first:]):
                break
            multipliers = multipliers.updated(result.X[:, :nv])
    finally:
        problem.range_multipliers = None
    timings = {key: sum(s.timings.get(key, 0.0) for s in solves) for key in result.timings}
    return dataclasses.replace(
        result,
        cost=float(problem.cost(result.X, result.U)),
        cost_history=[cost for s in solves for cost in s.cost_history],
        log=[entry for s in solves for entry in s.log],
        iterations=sum(s.iterations for s in solves),
        timings=timings,
    )
