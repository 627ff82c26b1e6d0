"""Analytic Jacobians of the MyBot step x_{i+1} = F(x_i, u_i): compiled rigid-body derivatives.

:class:`AnalyticRK4Provider` implements
:class:`~mybot.planning.derivatives.DynamicsDerivativeProvider`
without finite differences: it differentiates exactly the step of :func:`mybot_env.dynamics.step`,

    tau held over the step (eq. 15), (q, qdot) advanced by one classical RK4 step of
    f(q, qdot; tau) = [qdot, qdd(q, qdot, tau)] (eqs. 6, 15), then tau_{i+1} = tau_i + u_i Ts
    (eq. 16),

with the analytic derivatives d qdd / dq, d qdd / dqdot and M^-1 = d qdd / dtau of the arm's
forward dynamics pushed through the four RK4 stages, all in compiled loops spread over the
cores (:mod:`mybot_env.rk4` on :mod:`mybot_env.rigid_body_dynamics`, which state the
equations). The tau rows are exact,
d tau_{i+1}/dx = [0, 0, I] and F_u = [[0], [Ts I]] (the (q, qdot) rows do not depend on u).

The arm's parameters are read from the ``mujoco.MjModel`` given to the constructor (body
frames, joint axes, masses, centres of mass, inertia tensors, armature, joint damping,
gravity), so the provider differentiates the very model that MuJoCo steps, timestep and
in-memory edits included. The constructor then checks the compiled forward dynamics against
MuJoCo's ``qacc`` at a few states inside the joint ranges (:func:`unmodelled_dynamics`) and
refuses a model whose forward dynamics differ (a feature modelled only by MuJoCo: friction
loss, which MuJoCo solves as a constraint, springs, actuator gear or bias, gravity
compensation, fluid forces, ...); :func:`mybot.planning.presets.default_provider` then gives
MuJoCo's finite differences instead. Rebuild the provider after changing the model's
parameters. Pinocchio's ``computeABADerivatives`` is the independent check of the rigid-body
derivatives in tests/planning/test_analytic_derivatives.py (they agree to about 1e-14 relative).

Where this differs from MuJoCo's step
-------------------------------------
- **Joint limits.** MuJoCo's (soft) limit constraint of a limited joint is active whenever the
  joint is outside its range, ``q < range_lo + margin`` or ``q > range_hi - margin``, at any of
  the four RK4 stage states; its force is then non-negative (zero only if the arm already moves
  back fast enough). The provider models the arm without it. Every call checks the stage states
  it computes and records in :attr:`last_limit_steps` the steps where MuJoCo's limit is active
  (the provider's stage states are MuJoCo's up to the first such stage, so no such step is
  missed): there the unconstrained arm's Jacobian may not be MuJoCo's. ``on_limit`` chooses
  what happens at those steps: by default (``"finite_differences"``) their derivatives come
  from :class:`mybot.planning.derivatives.FiniteDifferenceProvider`, which differentiates MuJoCo's
  constrained step, so the provider gives MuJoCo's derivatives everywhere; or keep the
  unconstrained ones and warn (:class:`JointLimitWarning`), raise or ignore.
- **A state on a limit.** Exactly on the boundary, or past it by round-off only (less than
  :data:`LIMIT_ROUND_OFF` at every stage; the paper's start x_0 has q4 = 0, ELY's upper limit,
  at rest, where the compiled qdd is about 1e-16 and MuJoCo's exactly 0), MuJoCo's step has a
  kink: the provider gives the derivative of the unconstrained branch, which is MuJoCo's for
  perturbations that keep the arm inside, whereas a central difference averages the two sides
  (FiniteDifferenceProvider's F_x at step 0 of the paper's reference differs from it by 0.97
  max |F_x|). Such a step is not flagged. At x_0 this is harmless in DDP: x_0 is fixed, and
  F_x^0 enters only the gain K_0, which multiplies x_0,new - x_0 = 0.
- **Divergence reset.** MuJoCo resets the simulation when an acceleration becomes non-finite or
  huge (``mjWARN_BADQACC``); the provider's values there are those of the smooth dynamics.
- Otherwise the step is MuJoCo's to round-off (within 1e-15 along the paper's reference): the
  same RK4 tableau and the same rigid-body dynamics.

Second order
------------
:meth:`AnalyticRK4Provider.second_order` returns F_xx by central differences of the analytic
Jacobians (error O(h^2) + O(eps / h), about 1e-9 relative at h = 1e-5, instead of the
O(eps / h^2) of second differences of F), batched over all 42 N perturbed states; F_ux and F_uu
are exactly zero (the control enters only through the linear tau rows).

Cost
----
One call evaluates the forward dynamics and its derivatives 4 N times (each RK4 stage of each
step) and the chain rule; ``python benchmarks/bench_derivatives.py`` times it side by side with
FiniteDifferenceProvider's central differences. The work is split over ``threads`` threads (by
default the cores this process may run on, ``os.sched_getaffinity``: under ``taskset -c 0``
one).
"""

from __future__ import annotations

import copy
import os
import warnings
from typing import Literal

import mujoco
import numpy as np

from mybot.planning.derivatives import (
    FiniteDifferenceProvider,
    check_finite,
    check_trajectory,
    step_hessians,
    step_jacobians,
)
from mybot_env.chain import SerialChain, serial_chain
from mybot_env.model import CONTROL_DIM, STATE_DIM
from mybot_env.rigid_body_dynamics import forward_dynamics
from mybot_env.rk4 import rk4_step

NV = STATE_DIM // 3
"""Joints of the arm: x = [q, qdot, tau] has 3 NV components."""
_ON_LIMIT = ("finite_differences", "warn", "raise", "ignore")
LIMIT_ROUND_OFF = 1e-12
"""rad: a stage state past a joint limit by less than this is on the limit, not outside it (the
compiled and MuJoCo's accelerations differ by round-off, about 1e-16, in sign too)."""


class JointLimitWarning(UserWarning):
    """Some steps leave a joint range: MuJoCo's limit constraint, not modelled here, is active."""


class AnalyticRK4Provider:
    """Exact Jacobians of :func:`mybot_env.dynamics.step` from compiled rigid-body derivatives.

    See the module docstring for the equations, how the Pinocchio model is made and where it
    differs from MuJoCo's step.

    Parameters
    ----------
    model : mujoco.MjModel
        The arm: a tree of bodies with one hinge each, integrator actuators
        (x = [qpos, qvel, act], nq = nv = na = nu = 7), a serial chain, and the RK4
        integrator; its
        ``opt.timestep`` is Ts, read at every call.
    on_limit : {"finite_differences", "warn", "raise", "ignore"}
        What to do at the steps of a trajectory where a joint leaves its range at an RK4 stage,
        so that MuJoCo's limit constraint is active and the unconstrained arm's derivatives may
        not be MuJoCo's: take MuJoCo's finite differences there (a
        :class:`~mybot.planning.derivatives.FiniteDifferenceProvider` with its defaults, made on
        first need; release its threads with :meth:`close`), or keep the unconstrained
        derivatives and warn with a :class:`JointLimitWarning`, raise ``ValueError``, or only
        record the steps in :attr:`last_limit_steps`.
    second_order_step_size : float
        Perturbation h of the central differences of the Jacobians in :meth:`second_order`.
    threads : int, optional
        Threads of numba's parallel layer that share each batch of steps; by default the
        number of cores this process may run on (a forked child runs on one:
        :func:`mybot_env.rk4.rk4_step`).

    Attributes
    ----------
    chain : mybot_env.chain.SerialChain
        The arm's parameters as the compiled kernels read them.
    last_limit_steps : ndarray of int
        Steps i of the last :meth:`jacobians` or :meth:`second_order` call (rows of the last
        :meth:`step` call) at which MuJoCo's joint-limit constraint is active.

    Raises
    ------
    ValueError
        If the model is not such an arm, or the compiled forward dynamics of it differ from
        MuJoCo's.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        on_limit: Literal["finite_differences", "warn", "raise", "ignore"] = "finite_differences",
        second_order_step_size: float = 1e-5,
        threads: int | None = None,
    ) -> None:
        if on_limit not in _ON_LIMIT:
            raise ValueError(f"on_limit must be one of {_ON_LIMIT}, got {on_limit!r}")
        if not (np.isfinite(second_order_step_size) and second_order_step_size > 0):
            raise ValueError(
                f"second_order_step_size must be a positive finite number, "
                f"got {second_order_step_size!r}"
            )
        if threads is None:
            threads = len(os.sched_getaffinity(0))
        if not (isinstance(threads, int | np.integer) and threads >= 1):
            raise ValueError(f"threads must be a positive integer, got {threads!r}")
        self.threads = int(threads)
        self.model = model
        self.on_limit = on_limit
        self.second_order_step_size = float(second_order_step_size)
        self.chain = _chain_model(model)
        limited = model.jnt_limited.astype(bool)
        if model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_LIMIT:
            limited[:] = False
        # MuJoCo's limit is active where dist = q - lo (or hi - q) < margin; a stage state past
        # the boundary by round-off only is "on the limit" (module docstring).
        lower = model.jnt_range[:, 0] + model.jnt_margin - LIMIT_ROUND_OFF
        upper = model.jnt_range[:, 1] - model.jnt_margin + LIMIT_ROUND_OFF
        self._lower = np.where(limited, lower, -np.inf)
        self._upper = np.where(limited, upper, np.inf)
        self.last_limit_steps = np.empty(0, dtype=int)
        self._finite_differences: FiniteDifferenceProvider | None = None
        problem = unmodelled_dynamics(model)
        if problem is not None:
            raise ValueError(
                f"{problem}; mybot.planning.presets.default_provider(model) gives the provider "
                "that fits a model"
            )

    def jacobians(self, X: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """F_x (N, 21, 21) and F_u (N, 21, 7) at (x_i, u_i), i < N, exactly (module docstring).

        Parameters
        ----------
        X : array_like, shape (N+1, 21)
            States [q, qdot, tau]; ``X[N]`` is not used.
        U : array_like, shape (N, 7)
            Torque rates; F_x and F_u do not depend on them, so they are only checked.

        Returns
        -------
        fx, fu : ndarray
            The RK4 chain rule in the (q, qdot) rows of ``fx`` (MuJoCo's finite differences at
            the steps of :attr:`last_limit_steps` with ``on_limit="finite_differences"``), its
            tau rows [0, 0, I] and ``fu = [[0], [Ts I]]``.

        Raises
        ------
        ValueError
            If a shape is wrong or a value is not finite, or (``on_limit="raise"``) if a step
            has a joint outside its range.
        """
        states = check_trajectory(X, U)
        _, moving_jacobian, outside = self._rk4(states, derivatives=True)
        self._record_limits(outside)
        fx, fu = step_jacobians(moving_jacobian, self.model.opt.timestep)
        if self.on_limit == "finite_differences" and len(self.last_limit_steps):
            steps = self.last_limit_steps
            fx[steps] = self._fallback().jacobians(*_steps_of(states, U, steps))[0]
        return fx, fu

    def close(self) -> None:
        """Release the threads of the finite-difference fallback, if one was made."""
        if self._finite_differences is not None:
            self._finite_differences.close()
            self._finite_differences = None

    def second_order(self, X: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, None, None]:
        """F_xx (N, 21, 21, 21) [i, output, input, input]; F_ux = F_uu = 0 (returned as None).

        F_xx[i, :, :, b] = (F_x(x_i + h e_b) - F_x(x_i - h e_b)) / (2 h) with the analytic
        F_x, symmetrized in its two input indices; the 42 N perturbed states go through the
        Jacobian computation together (about 42 times the cost of :meth:`jacobians`).
        :attr:`last_limit_steps` and ``on_limit`` concern the unperturbed steps, as in
        :meth:`jacobians`.

        Raises
        ------
        ValueError
            As :meth:`jacobians`.
        """
        states = check_trajectory(X, U)
        count, nx, moving = len(states), STATE_DIM, 2 * NV
        h = self.second_order_step_size
        eye = h * np.eye(nx)
        self._record_limits(self._rk4(states, derivatives=False)[2])
        points = states[:, None, :] + np.concatenate([eye, -eye])[None]  # (N, 42, 21)
        jacobian = self._rk4(points.reshape(-1, nx), derivatives=True)[1]
        jacobian = jacobian.reshape(count, 2, nx, moving, nx)  # [i, sign, b, output, a]
        spacing = np.diagonal(points[:, :nx] - points[:, nx:], axis1=1, axis2=2)  # (N, b)
        hessian = (jacobian[:, 0] - jacobian[:, 1]) / spacing[:, :, None, None]
        hessian = np.moveaxis(hessian, 1, 3)  # [i, output, a, b]
        fxx = step_hessians(0.5 * (hessian + np.swapaxes(hessian, 2, 3)))
        if self.on_limit == "finite_differences" and len(self.last_limit_steps):
            steps = self.last_limit_steps
            fxx[steps] = self._fallback().second_order(*_steps_of(states, U, steps))[0]
        return fxx, None, None

    def step(self, states: np.ndarray, controls: np.ndarray) -> np.ndarray:
        """Next states (B, 21) of ``states`` (B, 21) under ``controls`` (B, 7), compiled.

        The same held-torque RK4 step as :func:`mybot_env.dynamics.step` (eqs. 6, 15, 16) for
        B independent states at once, without joint-limit forces: the rows where MuJoCo's limit
        constraint is active are recorded in :attr:`last_limit_steps` (``on_limit`` is not
        applied).

        Raises
        ------
        ValueError
            If a shape is wrong or a value is not finite.
        """
        states = np.asarray(states, dtype=float)
        controls = np.asarray(controls, dtype=float)
        if states.ndim != 2 or states.shape[1] != STATE_DIM:
            raise ValueError(f"states has shape {states.shape}, expected (B, {STATE_DIM})")
        if controls.shape != (len(states), CONTROL_DIM):
            raise ValueError(
                f"controls has shape {controls.shape}, expected {(len(states), CONTROL_DIM)}"
            )
        check_finite(states=states, controls=controls)
        moving_state, _, outside = self._rk4(states, derivatives=False)
        self.last_limit_steps = np.flatnonzero(outside)
        torque = states[:, 2 * NV :] + controls * self.model.opt.timestep
        return np.concatenate([moving_state, torque], axis=1)

    def _fallback(self) -> FiniteDifferenceProvider:
        if self._finite_differences is None:
            self._finite_differences = FiniteDifferenceProvider(self.model)
        return self._finite_differences

    def _record_limits(self, outside: np.ndarray) -> None:
        """Store the steps with an active limit constraint and apply ``on_limit`` to them."""
        self.last_limit_steps = np.flatnonzero(outside)
        if self.on_limit in ("ignore", "finite_differences") or len(self.last_limit_steps) == 0:
            return
        message = (
            f"{len(self.last_limit_steps)} of {len(outside)} steps (first: "
            f"{self.last_limit_steps[:5].tolist()}) have a joint outside its range at an RK4 "
            "stage: MuJoCo's joint-limit constraint is active there, which AnalyticRK4Provider "
            "does not model, so its Jacobians there may not be MuJoCo's "
            "(FiniteDifferenceProvider differentiates MuJoCo's step)"
        )
        if self.on_limit == "raise":
            raise ValueError(message)
        warnings.warn(message, JointLimitWarning, stacklevel=3)

    def _rk4(
        self, states: np.ndarray, derivatives: bool
    ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
        """One RK4 step of (q, qdot) with tau held, for each of ``states`` (B, 21): the reached
        (q, qdot) (B, 14), their Jacobian (B, 14, 21) if ``derivatives`` (else None) and whether
        MuJoCo's limit constraint is active at a stage (B,)."""
        return rk4_step(
            self.chain,
            states,
            self.model.opt.timestep,
            self._lower,
            self._upper,
            derivatives,
            self.threads,
        )


def _steps_of(
    states: np.ndarray, U: np.ndarray, steps: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The pairs (x_i, u_i), i in ``steps``, as a trajectory (X, U) of len(steps) steps (its
    last state, which no step uses, repeats the last x_i)."""
    return states[np.append(steps, steps[-1])], np.asarray(U, dtype=float)[steps]


def _chain_model(model: mujoco.MjModel) -> SerialChain:
    """The arm's :class:`SerialChain`, after checking the x = [qpos, qvel, act] layout.

    Raises
    ------
    ValueError
        If the model is not a serial chain of 7 bodies with one hinge each, with nq = nv = na =
        nu = 7.
    """
    layout = (model.nq, model.nv, model.na, model.nu, model.njnt, model.nbody - 1)
    if layout != (NV,) * 6:
        raise ValueError(
            f"AnalyticRK4Provider needs the arm's x = [qpos, qvel, act] layout: {NV} bodies with "
            f"one hinge each and nq = nv = na = nu = {NV}; the model has nq={model.nq}, "
            f"nv={model.nv}, na={model.na}, nu={model.nu}, njnt={model.njnt} and "
            f"{model.nbody - 1} bodies"
        )
    return serial_chain(model, "AnalyticRK4Provider")


def unmodelled_dynamics(model: mujoco.MjModel) -> str | None:
    """Why the compiled step is not ``model``'s (:class:`AnalyticRK4Provider` refuses it), or
    None where it is: the integrator is not RK4, or the compiled forward dynamics differ from
    MuJoCo's ``qacc`` (act = tau, joint limits off) at a few states, for a feature that only
    MuJoCo models (friction loss, springs, actuator gear or bias, gravity compensation, fluid
    forces, ...).

    Raises
    ------
    ValueError
        If the model does not have the arm's layout (a serial chain of 7 hinges with
        x = [qpos, qvel, act]), which no provider of the step can differentiate.
    """
    chain = _chain_model(model)
    if model.opt.integrator != mujoco.mjtIntegrator.mjINT_RK4:
        return (
            "AnalyticRK4Provider differentiates MuJoCo's RK4 step; the model's integrator is "
            f"{mujoco.mjtIntegrator(model.opt.integrator).name}"
        )
    free = copy.copy(model)  # the joint-limit constraint is left out, as at the stages inside
    free.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_LIMIT
    rng = np.random.default_rng(0)
    data = mujoco.MjData(free)
    limited = model.jnt_limited.astype(bool)
    low = np.where(limited, model.jnt_range[:, 0], -np.pi)
    high = np.where(limited, model.jnt_range[:, 1], np.pi)
    for _ in range(3):
        q = low + (high - low) * rng.uniform(0.1, 0.9, NV)
        qdot, tau = rng.normal(size=NV), rng.normal(size=NV)
        data.qpos[:], data.qvel[:], data.act[:], data.ctrl[:] = q, qdot, tau, 0.0
        mujoco.mj_forward(free, data)
        acceleration, _ = forward_dynamics(chain, q, qdot, tau)
        error = np.max(np.abs(acceleration - data.qacc)) / max(1.0, np.max(np.abs(data.qacc)))
        if not error < 1e-8:
            return (
                f"the compiled forward dynamics differ from MuJoCo's by {error:.1e} (relative) "
                f"at q={q.tolist()}: the model has a feature AnalyticRK4Provider does not model "
                "(friction loss, springs, actuator gear or bias, gravity compensation, fluid "
                "forces, ...)"
            )
    return None
