"""The MyBot arm task of the paper (Sec. IV) as a :class:`~optimizers.problem.TrajectoryProblem`.

Dynamics and cost are the environment's own, not copies: the step is
:func:`mybot_env.dynamics.step` (eqs. 15-16, torque held over the step, MuJoCo RK4) and the cost
is :class:`mybot_env.cost.TrackingCost` (eq. 7) around the reference of Sec. III. So the DDP's
cost of a control sequence is exactly minus the environment's return for it.

Derivatives: the dynamics Jacobians (and, for full DDP, Hessians) come from a
:class:`~mybot.planning.derivatives.DynamicsDerivativeProvider`: by default
:class:`~mybot.planning.analytic_derivatives.AnalyticRK4Provider` (compiled analytic derivatives of
the RK4 step, MuJoCo's finite differences of eq. 13 at the steps where a joint limit acts) where
it models the arm, or
:class:`~mybot.planning.derivatives.FiniteDifferenceProvider` (eq. 13 everywhere, the paper's way,
and the default for a plant with friction loss: :func:`mybot.planning.presets.default_provider`);
the cost gradients are analytic, from
:meth:`mybot_env.kinematics.ArmKinematics.trajectory_derivatives` and
:meth:`mybot_env.cost.TrackingCost.derivatives`. The cost Hessian l_xx is that module's
Gauss-Newton one for iLQR and the full one for DDP (``second_order=True``): DDP's expansion
(eq. 11) is then a consistent second-order one. Mixing the exact dynamics curvature V_x F_xx
with the Gauss-Newton cost curvature is neither Newton nor Gauss-Newton; on the paper task it
made DDP converge linearly (8 iterations, actual / expected reduction about 0.5) where the full
Hessian gives quadratic convergence (3 iterations, the same optimum).

The joint-range term of the cost (:mod:`mybot_env.joint_range_cost`, on unless the task's
``joint_range_weight`` is 0) is offered to the solver as soft state bounds
(:meth:`MyBotProblem.soft_state_bounds`), so that its line search stops a step that the model,
blind to a barrier the nominal trajectory has not reached, sends deep into it.

An optional quadratic ``terminal_cost`` (:class:`~optimizers.problem.QuadraticTerminalCost`)
adds to the last state's cost: a planning device for receding-horizon windows (a model of the
cost-to-go beyond the window's end, as an MPC controller uses). It enters the problem's cost and
derivatives alike, so the solver's J includes it; the environment's reward is eq. (7) alone and
never sees it.

While :func:`~mybot.planning.joint_range_constraint.solve_within_ranges` holds a plan inside
the joint ranges, ``range_multipliers`` (a
:class:`~mybot.planning.joint_range_constraint.RangeMultipliers`) adds its augmented-Lagrangian
term to the cost and its derivatives in the same way; it is ``None`` otherwise.

:func:`mybot.planning.plan.plan` builds the problem of a task and solves it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import mujoco
import numpy as np

from mybot.optimizers.problem import Derivatives, QuadraticTerminalCost, StateBounds
from mybot.planning.derivatives import DynamicsDerivativeProvider
from mybot.planning.joint_range_constraint import RangeMultipliers
from mybot.planning.presets import default_provider
from mybot_env import dynamics
from mybot_env.cost import TrackingCost, trajectory_cost
from mybot_env.joint_range_cost import ONSET
from mybot_env.kinematics import ArmKinematics, position_hessians
from mybot_env.model import CONTROL_DIM, STATE_DIM
from mybot_env.reference import ReferenceTrajectory
from mybot_env.task import CostWeights


@dataclass(frozen=True)
class DerivativeTimes:
    """Seconds spent by one :meth:`MyBotProblem.derivatives` call, by part."""

    jacobians: float
    """Dynamics Jacobians F_x, F_u from the provider."""
    second_order: float
    """Dynamics Hessians F_xx, F_ux, F_uu (0 when not requested)."""
    cost: float
    """Kinematics and cost derivatives l_x, l_u, l_xx, l_uu, l_ux (full l_xx for DDP)."""


class MyBotProblem:
    """The paper's optimal-control problem: minimize eq. (7) subject to eqs. (15)-(16).

    Parameters
    ----------
    model : mujoco.MjModel
        The arm (:func:`mybot_env.model.load_model`), with ``opt.timestep`` equal to the
        reference task's Ts.
    reference : ReferenceTrajectory
        The reference of Sec. III (:func:`mybot_env.reference.compute_reference`): the cost
        tracks its poses and pose velocities, and it supplies the initial state and controls
        of eq. (9).
    weights : CostWeights, optional
        W1, W2, W3 of eq. (7); the reference task's (eq. 17 for the paper task) by default.
    provider : DynamicsDerivativeProvider, optional
        Source of the dynamics derivatives; :func:`~mybot.planning.presets.default_provider`'s
        for ``model`` by default (an :class:`AnalyticRK4Provider` where its compiled step is
        the model's); a :class:`FiniteDifferenceProvider` gives Table II's finite differences.
    terminal_cost : QuadraticTerminalCost, optional
        A quadratic term V(x_N) added to l_N (see the module docstring): to :meth:`cost` and to
        l_x, l_xx of step N in :meth:`derivatives` (and :meth:`cost_hessian`). ``None``
        (default): J is eq. (7) alone.
    initial_state : array_like, shape (21,), optional
        The fixed x_0; the reference's x*_0 by default. A perturbed plant starts elsewhere: the
        env holds the true arm at x*_0's posture with its own gravity torque, while the cost
        tracks the nominal reference.

    Attributes
    ----------
    state_dim, control_dim, horizon : int
        21, 7 and the reference's N.
    cost_model : TrackingCost
        Eq. (7) around the reference.
    terminal_cost : QuadraticTerminalCost or None
    range_multipliers : RangeMultipliers or None
        The joint ranges' augmented-Lagrangian term of a constrained solve (module docstring);
        ``None`` (default) leaves J as eq. (7) (plus the terminal cost).
    derivative_times : list of DerivativeTimes
        One entry per :meth:`derivatives` call, for profiling.
    """

    state_dim: int = STATE_DIM
    control_dim: int = CONTROL_DIM

    def __init__(
        self,
        model: mujoco.MjModel,
        reference: ReferenceTrajectory,
        weights: CostWeights | None = None,
        provider: DynamicsDerivativeProvider | None = None,
        terminal_cost: QuadraticTerminalCost | None = None,
        initial_state: np.ndarray | None = None,
    ) -> None:
        if not np.isclose(model.opt.timestep, reference.task.timestep, rtol=0, atol=1e-15):
            raise ValueError(
                f"model timestep {model.opt.timestep} differs from the reference's Ts "
                f"{reference.task.timestep}; load the model with "
                "load_model(timestep=task.timestep)"
            )
        horizon = reference.task.horizon
        if reference.states.shape != (horizon + 1, STATE_DIM) or reference.actions.shape != (
            horizon,
            CONTROL_DIM,
        ):
            raise ValueError(
                f"reference has states {reference.states.shape} and actions "
                f"{reference.actions.shape}, expected {(horizon + 1, STATE_DIM)} and "
                f"{(horizon, CONTROL_DIM)} for its task's horizon N = {horizon}"
            )
        self.model = model
        self.reference = reference
        self.horizon = horizon
        self.cost_model = TrackingCost.for_reference(reference, weights)
        self.kinematics = ArmKinematics(model)
        if provider is not None and not isinstance(provider, DynamicsDerivativeProvider):
            raise TypeError(
                f"provider must have jacobians(X, U) and second_order(X, U), got {provider!r}"
            )
        self.provider = provider if provider is not None else default_provider(model)
        if terminal_cost is not None and not (
            isinstance(terminal_cost, QuadraticTerminalCost)
            and terminal_cost.state_dim == STATE_DIM
        ):
            described = (
                f"one of {terminal_cost.state_dim} states"
                if isinstance(terminal_cost, QuadraticTerminalCost)
                else f"a {type(terminal_cost).__name__}"
            )
            raise ValueError(
                f"terminal_cost must be a QuadraticTerminalCost of {STATE_DIM} states, got "
                f"{described}"
            )
        self.terminal_cost = terminal_cost
        self.range_multipliers: RangeMultipliers | None = None
        start = reference.states[0] if initial_state is None else initial_state
        start = np.array(start, dtype=float)
        if start.shape != (STATE_DIM,) or not np.all(np.isfinite(start)):
            raise ValueError(
                f"initial_state must be {STATE_DIM} finite numbers [q, qdot, tau], got shape "
                f"{start.shape}"
            )
        self._initial_state = start
        self.derivative_times: list[DerivativeTimes] = []
        self._data = mujoco.MjData(model)

    @property
    def initial_state(self) -> np.ndarray:
        """x_0, shape (21,): x*_0 of eq. (9) unless the constructor was given another."""
        return self._initial_state.copy()

    def initial_controls(self) -> np.ndarray:
        """u_i = (tau*_{i+1} - tau*_i) / Ts of eq. (9), shape (N, 7): they reproduce x*."""
        return self.reference.actions.copy()

    def step(self, i: int, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """x_{i+1} = F(x_i, u_i) by :func:`mybot_env.dynamics.step` (eqs. 15-16), shape (21,).

        A function of ``(x, u)`` alone (the dynamics are time-invariant; ``i`` only has to be a
        step of the horizon), so calls may come in any order: each starts from a reset
        ``MjData`` holding ``x``, as :meth:`rollout` starts its first step. :meth:`rollout`
        and :meth:`closed_loop_rollout` (the environment's way) then carry MuJoCo's
        constraint-solver warm start from one step to the next, so ``step`` called along their
        trajectory reproduces them bit for bit at steps where no joint limit is active, and to
        round-off where one is. Use :meth:`rollout` for a whole trajectory (one compiled loop).

        Raises
        ------
        ValueError
            If ``i`` is not in ``0..N-1``.
        """
        if not 0 <= i < self.horizon:
            raise ValueError(f"step index i must be in 0..{self.horizon - 1}, got {i!r}")
        mujoco.mj_resetData(self.model, self._data)
        dynamics.set_state(self._data, x)
        dynamics.step(self.model, self._data, u)
        return dynamics.get_state(self._data)

    def closed_loop_rollout(
        self,
        X: np.ndarray,
        feedforward: np.ndarray,
        K: np.ndarray,
        u_min: np.ndarray | None,
        u_max: np.ndarray | None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """The solver's forward pass (:class:`~optimizers.problem.ClosedLoopRollout`): states
        (N+1, 21) and controls (N, 7) of u_i = feedforward_i + K_i (x_i - X_i) (eq. 14),
        clipped into [u_min, u_max] where given, from X_0, by
        :func:`mybot_env.dynamics.closed_loop_rollout` (the steps of :meth:`step` in one
        compiled loop around MuJoCo's mj_step, as :meth:`rollout`)."""
        return dynamics.closed_loop_rollout(self.model, self._data, X, feedforward, K, u_min, u_max)

    def rollout(self, x0: np.ndarray, U: np.ndarray) -> np.ndarray:
        """States (N+1, 21) from ``x0`` under ``U`` (N, 7): :func:`mybot_env.dynamics.rollout`."""
        U = self._check_controls(U)
        x0 = np.asarray(x0, dtype=float)
        if x0.shape != (STATE_DIM,) or not np.all(np.isfinite(x0)):
            raise ValueError(f"x0 must be {STATE_DIM} finite numbers, got shape {x0.shape}: {x0}")
        return dynamics.rollout(self.model, x0, U, data=self._data)

    def cost(self, X: np.ndarray, U: np.ndarray) -> float:
        """J of eq. (7): :func:`mybot_env.cost.trajectory_cost` of ``X`` (N+1, 21), ``U`` (N, 7),
        plus the terminal cost V(x_N) if there is one."""
        X, U = self._check_trajectory(X, U)
        total = trajectory_cost(self.cost_model, self.kinematics, X, U).total
        if self.terminal_cost is not None:
            total += self.terminal_cost.value(X[-1])
        if self.range_multipliers is not None:
            total += self.range_multipliers.value(X[:, : self.model.nv])
        return total

    def soft_state_bounds(self) -> StateBounds | None:
        """The joint-range term's thresholds on q (none on qdot and tau) at the depth
        ``ONSET / 2``, halfway into the term's onset, where its curvature has reached half its
        full value: deep enough for the next model to see it, and about where the optima of
        random reaches settle (1-5 mrad past a threshold). ``None`` without the term."""
        barrier = self.cost_model.joint_range
        if barrier is None:
            return None
        lower, upper = np.full(STATE_DIM, -np.inf), np.full(STATE_DIM, np.inf)
        lower[: len(barrier.lower)], upper[: len(barrier.upper)] = barrier.lower, barrier.upper
        return StateBounds(lower=lower, upper=upper, depth=0.5 * ONSET)

    def derivatives(self, X: np.ndarray, U: np.ndarray, second_order: bool) -> Derivatives:
        """Derivatives of eqs. (7) and (15)-(16) along ``X`` (N+1, 21), ``U`` (N, 7).

        F_x, F_u (eq. 13) and, if ``second_order``, F_xx, F_ux, F_uu (``None`` = zero) come from
        the provider; the cost's derivatives from :meth:`cost_derivatives`. The time of each
        part is appended to :attr:`derivative_times`.
        """
        X, U = self._check_trajectory(X, U)
        start = time.perf_counter()
        fx, fu = self.provider.jacobians(X, U)
        after_jacobians = time.perf_counter()
        fxx = fux = fuu = None
        if second_order:
            fxx, fux, fuu = self.provider.second_order(X, U)
        after_second_order = time.perf_counter()
        cost = self.cost_derivatives(X, U, second_order)
        end = time.perf_counter()
        self.derivative_times.append(
            DerivativeTimes(
                jacobians=after_jacobians - start,
                second_order=after_second_order - after_jacobians,
                cost=end - after_second_order,
            )
        )
        return Derivatives(fx=fx, fu=fu, fxx=fxx, fux=fux, fuu=fuu, **cost)

    def cost_derivatives(
        self, X: np.ndarray, U: np.ndarray, second_order: bool = False
    ) -> dict[str, np.ndarray]:
        """l_x (N+1, 21), l_u (N, 7), l_xx (N+1, 21, 21), l_uu (N, 7, 7), l_ux (N, 7, 21) of
        eq. (7) along ``X``, ``U``, with the terminal cost's in row N of l_x, l_xx and the range
        multipliers' term (where set) in the q block of every row.

        l_x, l_u, l_uu = Ts W3 and l_ux = 0 are analytic; l_xx is the Gauss-Newton Hessian of
        :meth:`TrackingCost.derivatives`, or, if ``second_order``, the full Hessian
        (:meth:`cost_hessian`).
        """
        X, U = self._check_trajectory(X, U)
        cost = self._cost_derivatives(X, U)
        if second_order:
            cost["lxx"] = self.cost_hessian(X, U)
        elif self.terminal_cost is not None:
            cost["lxx"][-1] += self.terminal_cost.hessian
        if self.terminal_cost is not None:
            cost["lx"][-1] += self.terminal_cost.derivative(X[-1])
        if self.range_multipliers is not None:
            positions, diagonal = X[:, : self.model.nv], np.arange(self.model.nv)
            cost["lx"][:, diagonal] += self.range_multipliers.gradient(positions)
            if not second_order:
                cost["lxx"][:, diagonal, diagonal] += self.range_multipliers.hessian_diagonal(
                    positions
                )
        return cost

    def residual_curvature(self, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        """The curvature of eq. (7)'s hand-position residuals that the Gauss-Newton l_xx
        leaves out, shape (N+1, 21, 21): ``sum_k Ts W1_k r_k d^2 p_k / dq^2`` in the q block,
        with r = p - p* the position errors (:func:`mybot_env.kinematics.position_hessians`).

        Of the residuals' curvature it is the part that shortens the solver's slow tails: on
        random reaches the position part alone cut about as many iterations as the whole
        (Euler angles and pose velocities included, by central differences), and the Euler
        angles' part none. Zero elsewhere, so ``l_xx + residual_curvature`` is l_xx with the
        position residuals' exact Hessian.
        """
        X, U = self._check_trajectory(X, U)
        nv = self.model.nv
        frames = self.kinematics.frames(X[:, :nv])
        cost = self.cost_model
        errors = frames.site_position - cost.reference_poses[:, :3]  # p - p*, as pose_errors
        weighted_errors = cost.timestep * cost.weights.pose[:3] * errors
        curvature = np.zeros((self.horizon + 1, STATE_DIM, STATE_DIM))
        curvature[:, :nv, :nv] = np.einsum(
            "tabk,tk->tab", position_hessians(frames), weighted_errors
        )
        return curvature

    def cost_hessian(self, X: np.ndarray, U: np.ndarray, step_size: float = 1e-6) -> np.ndarray:
        """Full Hessians d^2 l_i / dx_i^2 (N+1, 21, 21) of eq. (7), residual curvature included.

        Central differences of the analytic gradient l_x with step ``step_size``: since l_i
        depends on x_i alone, shifting component a of every state at once gives column a of
        every l_xx,i, so 28 gradient evaluations of the whole trajectory suffice (the 14 q and
        qdot components; the cost does not depend on tau). The result is symmetrized; unlike the
        Gauss-Newton Hessian it need not be positive semidefinite. The terminal cost's Hessian
        (exact, it is quadratic) is added to step N.
        """
        X, U = self._check_trajectory(X, U)
        if not (np.isfinite(step_size) and step_size > 0):
            raise ValueError(f"step_size must be a positive finite number, got {step_size!r}")
        hessian = np.zeros((self.horizon + 1, STATE_DIM, STATE_DIM))
        for a in range(2 * self.model.nv):
            shift = np.zeros(STATE_DIM)
            shift[a] = step_size
            plus = self._cost_derivatives(X + shift, U)["lx"]
            minus = self._cost_derivatives(X - shift, U)["lx"]
            hessian[:, :, a] = (plus - minus) / (2 * step_size)
        hessian = 0.5 * (hessian + np.swapaxes(hessian, 1, 2))
        if self.terminal_cost is not None:
            hessian[-1] += self.terminal_cost.hessian
        if self.range_multipliers is not None:
            diagonal = np.arange(self.model.nv)
            hessian[:, diagonal, diagonal] += self.range_multipliers.hessian_diagonal(
                X[:, : self.model.nv]
            )
        return hessian

    def _cost_derivatives(self, X: np.ndarray, U: np.ndarray) -> dict[str, np.ndarray]:
        """l_x, l_u, l_uu, l_ux and Gauss-Newton l_xx of :meth:`TrackingCost.derivatives`
        (eq. 7 alone, without the terminal cost)."""
        nv = self.model.nv
        kinematics = self.kinematics.trajectory_derivatives(X[:, :nv], X[:, nv : 2 * nv])
        return self.cost_model.derivatives(kinematics, U, X[:, :nv])

    def _check_controls(self, U: np.ndarray) -> np.ndarray:
        U = np.asarray(U, dtype=float)
        if U.shape != (self.horizon, CONTROL_DIM):
            raise ValueError(
                f"U has shape {U.shape}, expected (N, {CONTROL_DIM}) = "
                f"{(self.horizon, CONTROL_DIM)}"
            )
        if not np.all(np.isfinite(U)):
            raise ValueError(
                f"U is not finite, first at U{np.argwhere(~np.isfinite(U))[0].tolist()}"
            )
        return U

    def _check_trajectory(self, X: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        U = self._check_controls(U)
        X = np.asarray(X, dtype=float)
        if X.shape != (self.horizon + 1, STATE_DIM):
            raise ValueError(
                f"X has shape {X.shape}, expected (N+1, {STATE_DIM}) = "
                f"{(self.horizon + 1, STATE_DIM)}"
            )
        if not np.all(np.isfinite(X)):
            raise ValueError(
                f"X is not finite, first at X{np.argwhere(~np.isfinite(X))[0].tolist()}"
            )
        return X, U
