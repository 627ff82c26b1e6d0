"""The expert's plans: DDP solutions indexed by the episode's own steps (paper Sec. IV).

A plan of :class:`~mybot.agents.expert.DDPExpert` solves the problem of one reference
(Sec. III) over steps start..stop of its horizon N: the whole episode for a nominal plan, its
tail i..N or an MPC window i..M, M < N, for a re-plan from step i. This module holds what
such a plan is and what it needs, independent of the policy that uses it:

* :func:`reference_tail` restricts a reference to steps start..stop, so that
  :class:`~mybot.planning.problem.MyBotProblem` on it has the cost of eq. (7) on those
  steps only (a window ending at M < N closes with eq. 7's terminal form at M);
* :class:`Plan` holds a solver result's states X, torque rates U and feedback gains K under
  the absolute step indices of the episode, and applies them (eq. 14 at eps = 0);
* :class:`CostToGo` turns the nominal plan's value function (eqs. 10-12) into the terminal
  cost of a window that ends before N;
* :class:`NominalPlan` keeps a reference's nominal plan with its cost-to-go, and
  :data:`NOT_CONVERGED` says why a plan's status means it did not converge;
* :class:`SolveRecord` logs one solver call of the expert.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from mybot.optimizers.ddp import DDPResult, DDPStatus
from mybot.optimizers.problem import QuadraticTerminalCost
from mybot.planning.problem import MyBotProblem
from mybot_env.reference import MinimumJerkPath, ReferenceTrajectory

__all__ = ["NOT_CONVERGED", "CostToGo", "NominalPlan", "Plan", "SolveRecord", "reference_tail"]

NOT_CONVERGED: dict[DDPStatus, str] = {
    DDPStatus.REGULARIZATION_EXCEEDED: "Q_uu stayed indefinite up to the largest regularization",
    DDPStatus.LINE_SEARCH_FAILED: (
        "no step reduced the cost up to the largest regularization (the derivatives do not "
        "predict the step)"
    ),
    DDPStatus.MAX_ITERATIONS: "the iteration limit (options.max_iterations) was reached",
}
"""Statuses of a plan that did not converge, and why (for the expert's warning)."""


def reference_tail(
    reference: ReferenceTrajectory, start: int, stop: int | None = None
) -> ReferenceTrajectory:
    """The reference restricted to steps ``start``..``stop`` (N by default), as a reference
    of horizon stop - start.

    Its cost (eq. 7 around its poses and pose velocities, same Ts and weights) is the tail
    l_start + ... + l_N of the full problem's: stage j of the tail is stage start + j of the
    full reference. With ``stop`` < N it is l_start + ... + l_{stop-1} plus the terminal form
    of eq. 7 at step ``stop`` (its pose and pose-velocity terms, no torque-rate term). Times
    keep their absolute values. The task's via points strictly between ``start`` and ``stop``
    move with the window (the via-point term of :mod:`mybot_env.cost` on the same steps); one
    at ``start`` (a constant: x_start is given) or at ``stop`` (where the window's task cannot
    hold one) is left out of the window's cost.

    Raises
    ------
    ValueError
        Unless 0 <= start < stop <= N.
    """
    horizon = reference.task.horizon
    if not 0 <= start < horizon:
        raise ValueError(f"start must be in [0, N) = [0, {horizon}), got {start!r}")
    stop = horizon if stop is None else stop
    if not start < stop <= horizon:
        raise ValueError(f"stop must be in (start, N] = ({start}, {horizon}], got {stop!r}")
    if start == 0 and stop == horizon:
        return reference
    desired = reference.desired
    window = slice(start, stop + 1)
    return replace(
        reference,
        task=replace(
            reference.task,
            horizon=stop - start,
            via_points=tuple(
                replace(point, time=(step - start) * reference.task.timestep)
                for step, point in zip(
                    reference.task.via_steps, reference.task.via_points, strict=True
                )
                if start < step < stop
            ),
        ),
        states=reference.states[window],
        actions=reference.actions[start:stop],
        poses=reference.poses[window],
        pose_velocities=reference.pose_velocities[window],
        times=reference.times[window],
        desired=MinimumJerkPath(
            desired.positions[window], desired.velocities[window], desired.accelerations[window]
        ),
    )


@dataclass(frozen=True)
class Plan:
    """A DDP solution over steps ``start``..``stop`` of one reference (stop = N unless an
    MPC window ends earlier).

    ``X`` (H+1, 21), ``U`` (H, 7) and ``K`` (H, 7, 21), H = stop - start, hold the states,
    torque rates and feedback gains of steps start, start+1, ...; ``cost`` is the solver's J
    of the (tail or window) problem, a window's terminal cost included.
    """

    start: int
    X: np.ndarray
    U: np.ndarray
    K: np.ndarray
    cost: float
    status: DDPStatus

    @classmethod
    def from_result(cls, start: int, result: DDPResult) -> Plan:
        """The plan of a solver result for the problem that starts at step ``start``."""
        return cls(start, result.X, result.U, result.K, result.cost, result.status)

    @property
    def stop(self) -> int:
        """The step the plan ends at (its last state's), start + H."""
        return self.start + len(self.U)

    def torque_rate(self, i: int, x: np.ndarray, feedback: bool) -> np.ndarray:
        """u_i = U_i (+ K_i (x - X_i) with ``feedback``), for start <= i < stop."""
        j = i - self.start
        if feedback:
            return self.U[j] + self.K[j] @ (x - self.X[j])
        return self.U[j]


@dataclass(frozen=True)
class CostToGo:
    """The nominal plan's cost-to-go beyond the stage cost of each step, as quadratic models.

    Row j is the model V_j - l_j of eqs. (10)-(12) around ``states[j]`` (the expansion_X of
    the nominal plan's last backward pass): ``gradient[j]`` = V_x,j - l_x,j and
    ``hessian[j]`` = V_xx,j - l_xx,j, where l_j is eq. 7's stage cost at step j (its state
    part: pose and pose-velocity terms). Row N is zero (V_N = l_N).

    The backward pass gives V_j(x) ~ V_j + V_x,j dx + 0.5 dx' V_xx,j dx, dx = x - X_j, the
    quadratic model of l_j + ... + l_N from x at step j
    (:attr:`~mybot.optimizers.ddp.DDPResult.value_gradient`, ``value_hessian``, around its
    ``expansion_X``), and l_j's derivatives are taken at the same X_j with the solver's own
    l_xx (Gauss-Newton for iLQR, full for DDP). A window ending at M < N keeps l_M's pose and
    pose-velocity terms exactly, so it adds only row M (:meth:`terminal_cost`, a
    :class:`~mybot.optimizers.problem.QuadraticTerminalCost`): its terminal cost then has
    V_M's gradient and Hessian at X_M, and no term is counted twice.
    """

    states: np.ndarray
    gradient: np.ndarray
    hessian: np.ndarray

    @classmethod
    def of_plan(cls, problem: MyBotProblem, result: DDPResult, second_order: bool) -> CostToGo:
        """From the nominal ``result`` of ``problem``, with ``problem``'s l_xx as the solver
        used it (full if ``second_order``, Gauss-Newton otherwise)."""
        states = result.expansion_X
        cost = problem.cost_derivatives(states, result.U, second_order)  # l_x, l_xx: x only
        return cls(states, result.value_gradient - cost["lx"], result.value_hessian - cost["lxx"])

    def terminal_cost(self, step: int) -> QuadraticTerminalCost:
        """The cost-to-go beyond l_step, as the terminal cost of a window ending at ``step``."""
        return QuadraticTerminalCost(self.states[step], self.gradient[step], self.hessian[step])


@dataclass(frozen=True)
class NominalPlan:
    """A reference's nominal plan (steps 0..N from x*_0) and, for MPC windows that end with
    the cost-to-go (``window_terminal="value"``), its :class:`CostToGo`; None otherwise."""

    reference: ReferenceTrajectory
    plan: Plan
    cost_to_go: CostToGo | None


@dataclass(frozen=True)
class SolveRecord:
    """One solver call of the expert: a nominal plan (``nominal``) or an MPC re-plan."""

    step: int
    """The step i the plan starts at (0 for a nominal plan)."""
    horizon: int
    """The plan's number of steps: N - i, or min(mpc_horizon, N - i) for a windowed re-plan."""
    iterations: int
    seconds: float
    cost: float
    status: DDPStatus
    nominal: bool
