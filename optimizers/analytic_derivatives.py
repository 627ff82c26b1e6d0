"""Analytic Jacobians of the MyBot step x_{i+1} = F(x_i, u_i), by Pinocchio and the chain rule.

:class:`AnalyticRK4Provider` implements :class:`optimizers.derivatives.DynamicsDerivativeProvider`
without finite differences: it differentiates exactly the step of :func:`mybot_env.dynamics.step`,

    tau held over the step (eq. 15), (q, qdot) advanced by one classical RK4 step of
    f(q, qdot; tau) = [qdot, ABA(q, qdot, tau)] (eqs. 6, 15), then tau_{i+1} = tau_i + u_i Ts
    (eq. 16),

with Pinocchio's analytic derivatives of the forward dynamics (``computeABADerivatives``: d qdd /
dq, d qdd / dqdot and M^-1 = d qdd / dtau) pushed through the four RK4 stages. It needs the
optional dependency Pinocchio (``pip install pin``, the extra ``fast``).

The step and its Jacobian
-------------------------
With z = (q, qdot, tau) the 21 inputs, E = [I_14, 0] (14 x 21), h = Ts and the stage offsets
c = (0, h/2, h/2, h), stage j evaluates f at X_j = (q, qdot) + c_j k_{j-1} (k_0 = 0), and

    (q, qdot)_{i+1} = (q, qdot)_i + h/6 (k_1 + 2 k_2 + 2 k_3 + k_4).                 (RK4)

Writing G_j = [d qdd/dq, d qdd/dqdot, M^-1] (7 x 21) at (X_j, tau) and K_j = dk_j/dz (14 x 21),
dX_j/dz = E + c_j K_{j-1}, so

    K_j = [ [0, I, 0] + c_j K_{j-1}[qdd rows] ;  G_j + c_j G_j[:, :14] K_{j-1} ],
    d (q, qdot)_{i+1} / dz = E + h/6 (K_1 + 2 K_2 + 2 K_3 + K_4),

and the tau rows are exact, d tau_{i+1}/dx = [0, 0, I] and F_u = [[0], [Ts I]] (the (q, qdot)
rows do not depend on u). Every stage of all N steps is evaluated together: one loop of N
Pinocchio calls per stage, the only per-step Python work (32 Pinocchio data objects in turn,
whose results are gathered from views of them by one ``np.concatenate`` per 32 calls), and
batched matrix products for the chain rule.

How the Pinocchio model is made
-------------------------------
It is built from the ``mujoco.MjModel`` given to the constructor (body frames, joint axes,
masses, centres of mass, inertia tensors from ``body_inertia`` and ``body_iquat``, armature,
gravity), not from the MJCF file, so the provider differentiates the very model that MuJoCo
steps, timestep and in-memory edits included. (``pin.buildModelFromMJCF`` of the packaged
MJCF gives the same model: tests/test_analytic_derivatives.py checks it.) The constructor then
checks Pinocchio's ABA against MuJoCo's ``qacc`` at a few states inside the joint ranges and
refuses a model whose forward dynamics differ (a feature modelled only by MuJoCo: joint damping,
springs, friction loss, actuator gear or bias, gravity compensation, fluid forces, ...).
Rebuild the provider after changing the MuJoCo model's parameters.

Where this differs from MuJoCo's step
-------------------------------------
- **Joint limits.** MuJoCo's (soft) limit constraint of a limited joint is active whenever the
  joint is outside its range, ``q < range_lo + margin`` or ``q > range_hi - margin``, at any of
  the four RK4 stage states; its force is then non-negative (zero only if the arm already moves
  back fast enough). The provider models the arm without it. Every call checks the stage states
  it computes and records in :attr:`last_limit_steps` the steps where MuJoCo's limit is active
  (the provider's stage states are MuJoCo's up to the first such stage, so no such step is
  missed): there the Jacobian is the unconstrained arm's and may not be MuJoCo's. ``on_limit``
  chooses to warn (:class:`JointLimitWarning`), raise or ignore;
  :class:`optimizers.derivatives.FiniteDifferenceProvider` differentiates MuJoCo's step there.
- **A state on a limit.** Exactly on the boundary (the paper's start x_0 has q4 = 0, ELY's upper
  limit, at rest) MuJoCo's step has a kink: the provider gives the derivative of the
  unconstrained branch, which is MuJoCo's for perturbations that keep the arm inside, whereas a
  central difference averages the two sides (FiniteDifferenceProvider's F_x at step 0 of the
  paper's reference differs from it by 0.97 max |F_x|). Such a step is not flagged. At x_0 this
  is harmless in DDP: x_0 is fixed, and F_x^0 enters only the gain K_0, which multiplies
  x_0,new - x_0 = 0.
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
N = 200 on this project's 2-core machine: :meth:`AnalyticRK4Provider.jacobians` about 6.5 ms
(the 4 N = 800 ``computeABADerivatives`` calls, about 6 us each with the Python call, are 5 ms
of it, the batched chain rule about 0.6 ms; the Pinocchio calls hold Python's GIL, so threads
cannot share them), against about 45 ms for FiniteDifferenceProvider's central differences on
2 threads (``benchmarks/bench_derivatives.py``); :meth:`AnalyticRK4Provider.second_order` about
0.4 s (FiniteDifferenceProvider: about 0.55 s).
"""

from __future__ import annotations

import warnings
from typing import Literal

import mujoco
import numpy as np

try:
    import pinocchio as pin
except ImportError as error:  # pragma: no cover - exercised only without the optional extra
    raise ImportError(
        "optimizers.analytic_derivatives needs Pinocchio: pip install pin (the 'fast' extra); "
        "without it use optimizers.derivatives.FiniteDifferenceProvider"
    ) from error

from mybot_env.model import CONTROL_DIM, STATE_DIM
from optimizers.derivatives import check_finite, check_trajectory

NV = STATE_DIM // 3
"""Joints of the arm: x = [q, qdot, tau] has 3 NV components."""
_STAGE_OFFSETS = (0.0, 0.5, 0.5, 1.0)
"""RK4 stage offsets c_j / h (classical tableau, as MuJoCo's ``mj_RungeKutta``)."""
_STAGE_WEIGHTS = (1.0, 2.0, 2.0, 1.0)
"""RK4 weights b_j * 6."""
_BLOCK = 32
"""Pinocchio data objects, cycled over the points: few enough to stay in cache (0.1 MB each)."""


class JointLimitWarning(UserWarning):
    """Some steps leave a joint range: MuJoCo's limit constraint, not modelled here, is active."""


class AnalyticRK4Provider:
    """Exact Jacobians of :func:`mybot_env.dynamics.step` from Pinocchio's ABA derivatives.

    See the module docstring for the equations, how the Pinocchio model is made and where it
    differs from MuJoCo's step.

    Parameters
    ----------
    model : mujoco.MjModel
        The arm: a tree of bodies with one hinge each, integrator actuators
        (x = [qpos, qvel, act], nq = nv = na = nu = 7) and the RK4 integrator; its
        ``opt.timestep`` is Ts, read at every call.
    on_limit : {"warn", "raise", "ignore"}
        What to do when a step of the trajectory has a joint outside its range, where MuJoCo's
        limit constraint is active and this provider's Jacobian may not be MuJoCo's: warn
        with a :class:`JointLimitWarning`, raise ``ValueError``, or only record the steps in
        :attr:`last_limit_steps`.
    second_order_step_size : float
        Perturbation h of the central differences of the Jacobians in :meth:`second_order`.

    Attributes
    ----------
    pinocchio_model : pinocchio.Model
        The arm rebuilt in Pinocchio.
    last_limit_steps : ndarray of int
        Steps i of the last :meth:`jacobians` or :meth:`second_order` call (rows of the last
        :meth:`step` call) at which MuJoCo's joint-limit constraint is active.

    Raises
    ------
    ValueError
        If the model is not such an arm, or Pinocchio's forward dynamics of it differ from
        MuJoCo's.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        on_limit: Literal["warn", "raise", "ignore"] = "warn",
        second_order_step_size: float = 1e-5,
    ) -> None:
        if on_limit not in ("warn", "raise", "ignore"):
            raise ValueError(f"on_limit must be 'warn', 'raise' or 'ignore', got {on_limit!r}")
        if not (np.isfinite(second_order_step_size) and second_order_step_size > 0):
            raise ValueError(
                f"second_order_step_size must be a positive finite number, "
                f"got {second_order_step_size!r}"
            )
        self.model = model
        self.on_limit = on_limit
        self.second_order_step_size = float(second_order_step_size)
        self.pinocchio_model = build_pinocchio_model(model)
        self._datas = [self.pinocchio_model.createData() for _ in range(_BLOCK)]
        # Views into the data objects' results (Pinocchio writes them in place).
        self._acceleration_views = [data.ddq for data in self._datas]
        self._jacobian_views = [
            view for data in self._datas for view in (data.ddq_dq, data.ddq_dv, data.Minv)
        ]
        limited = model.jnt_limited.astype(bool)
        if model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_LIMIT:
            limited[:] = False
        # MuJoCo's limit is active where dist = q - lo (or hi - q) < margin.
        self._lower = np.where(limited, model.jnt_range[:, 0] + model.jnt_margin, -np.inf)
        self._upper = np.where(limited, model.jnt_range[:, 1] - model.jnt_margin, np.inf)
        self.last_limit_steps = np.empty(0, dtype=int)
        _check_forward_dynamics(model, self.pinocchio_model, self._lower, self._upper)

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
            The RK4 chain rule in the (q, qdot) rows of ``fx``, its tau rows [0, 0, I] and
            ``fu = [[0], [Ts I]]``.

        Raises
        ------
        ValueError
            If a shape is wrong or a value is not finite, or (``on_limit="raise"``) if a step
            has a joint outside its range.
        """
        states = check_trajectory(X, U)
        _, moving_jacobian, outside = self._rk4(states, derivatives=True)
        self._record_limits(outside)
        count, moving = len(states), 2 * NV
        fx = np.zeros((count, STATE_DIM, STATE_DIM))
        fx[:, :moving] = moving_jacobian
        fx[:, moving:, moving:] = np.eye(NV)
        fu = np.zeros((count, STATE_DIM, CONTROL_DIM))
        fu[:, moving:] = self.model.opt.timestep * np.eye(CONTROL_DIM)
        return fx, fu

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
        fxx = np.zeros((count, nx, nx, nx))
        fxx[:, :moving] = 0.5 * (hessian + np.swapaxes(hessian, 2, 3))
        return fxx, None, None

    def step(self, states: np.ndarray, controls: np.ndarray) -> np.ndarray:
        """Next states (B, 21) of ``states`` (B, 21) under ``controls`` (B, 7), by Pinocchio.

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

    def _record_limits(self, outside: np.ndarray) -> None:
        """Store the steps with an active limit constraint and apply ``on_limit`` to them."""
        self.last_limit_steps = np.flatnonzero(outside)
        if self.on_limit == "ignore" or len(self.last_limit_steps) == 0:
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
        """One RK4 step of (q, qdot) with tau held, for each of ``states`` (B, 21).

        Returns the reached (q, qdot) (B, 14), their Jacobian d(q, qdot)_{i+1} / dz (B, 14, 21)
        if ``derivatives`` (else None) and whether MuJoCo's limit constraint is active at a
        stage (B,); the equations are those of the module docstring.
        """
        count, h = len(states), self.model.opt.timestep
        q, qdot = states[:, :NV], states[:, NV : 2 * NV]
        tau = np.ascontiguousarray(states[:, 2 * NV :])
        velocity_rows = np.zeros((NV, STATE_DIM))  # d qdot / dz = [0, I, 0]
        velocity_rows[:, NV : 2 * NV] = np.eye(NV)
        # k_{j-1} = (stage_qdot, acceleration) and K_{j-1} = slope, zero before stage 1.
        stage_qdot, acceleration = np.zeros_like(qdot), np.zeros_like(qdot)
        slope = np.zeros((count, 2 * NV, STATE_DIM)) if derivatives else None
        q_sum, qdot_sum, slope_sum = 0.0, 0.0, 0.0
        outside = np.zeros(count, dtype=bool)
        for offset, weight in zip(_STAGE_OFFSETS, _STAGE_WEIGHTS, strict=True):
            c = offset * h
            stage_q = q + c * stage_qdot
            stage_qdot = qdot + c * acceleration
            outside |= np.any((stage_q < self._lower) | (stage_q > self._upper), axis=1)
            acceleration, dynamics = self._evaluate(stage_q, stage_qdot, tau, derivatives)
            q_sum = q_sum + weight * stage_qdot
            qdot_sum = qdot_sum + weight * acceleration
            if derivatives:
                if offset == 0.0:  # K_0 = 0: the chain-rule terms vanish (exactly)
                    slope = np.concatenate(
                        [np.broadcast_to(velocity_rows, dynamics.shape), dynamics], axis=1
                    )
                else:
                    slope = np.concatenate(
                        [
                            velocity_rows + c * slope[:, NV:],
                            dynamics + c * (dynamics[:, :, : 2 * NV] @ slope),
                        ],
                        axis=1,
                    )
                slope_sum = slope_sum + weight * slope
        reached = np.concatenate([q + h / 6 * q_sum, qdot + h / 6 * qdot_sum], axis=1)
        if not derivatives:
            return reached, None, outside
        jacobian = h / 6 * slope_sum
        jacobian[:, :, : 2 * NV] += np.eye(2 * NV)
        return reached, jacobian, outside

    def _evaluate(
        self, q: np.ndarray, qdot: np.ndarray, tau: np.ndarray, derivatives: bool
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """qdd = ABA(q, qdot, tau) (B, 7) and, if ``derivatives``, G = [dqdd/dq, dqdd/dqdot,
        M^-1] (B, 7, 21): one Pinocchio call per row, on ``_BLOCK`` data objects in turn, whose
        results are gathered from views of the data after each block."""
        count, model = len(q), self.pinocchio_model
        function = pin.computeABADerivatives if derivatives else pin.aba
        acceleration = np.empty((count, NV))
        flat = np.empty((NV, count * STATE_DIM)) if derivatives else None  # G_b side by side
        for start in range(0, count, _BLOCK):
            stop = min(start + _BLOCK, count)
            rows = slice(start, stop)
            for data, qi, qdoti, taui in zip(
                self._datas, q[rows], qdot[rows], tau[rows], strict=False
            ):  # the last block may be short
                function(model, data, qi, qdoti, taui)
            size = stop - start
            np.concatenate(self._acceleration_views[:size], out=acceleration[rows].reshape(-1))
            if derivatives:
                np.concatenate(
                    self._jacobian_views[: 3 * size],
                    axis=1,
                    out=flat[:, start * STATE_DIM : stop * STATE_DIM],
                )
        if not derivatives:
            return acceleration, None
        return acceleration, np.ascontiguousarray(
            flat.reshape(NV, count, STATE_DIM).transpose(1, 0, 2)
        )


def build_pinocchio_model(model: mujoco.MjModel) -> pin.Model:
    """The MuJoCo arm as a Pinocchio model: same bodies, hinges, inertias and gravity.

    Each body b carries one hinge at its origin (``jnt_pos = 0``); its joint placement in the
    parent joint's frame is (``body_quat``, ``body_pos``), its axis ``jnt_axis`` (the fast
    RX/RY/RZ joint models when it is a unit basis vector), its inertia ``body_mass`` at
    ``body_ipos`` with the tensor R diag(``body_inertia``) R^T, R the rotation of ``body_iquat``.
    ``dof_armature`` becomes Pinocchio's armature and ``opt.gravity`` its gravity.

    Raises
    ------
    ValueError
        If the model is not a tree of bodies with one hinge each and the arm's
        x = [qpos, qvel, act] layout, or does not use the RK4 integrator.
    """
    layout = (model.nq, model.nv, model.na, model.nu, model.njnt, model.nbody - 1)
    if layout != (NV,) * 6:
        raise ValueError(
            f"AnalyticRK4Provider needs the arm's x = [qpos, qvel, act] layout: {NV} bodies with "
            f"one hinge each and nq = nv = na = nu = {NV}; the model has nq={model.nq}, "
            f"nv={model.nv}, na={model.na}, nu={model.nu}, njnt={model.njnt} and "
            f"{model.nbody - 1} bodies"
        )
    if model.opt.integrator != mujoco.mjtIntegrator.mjINT_RK4:
        raise ValueError(
            "AnalyticRK4Provider differentiates MuJoCo's RK4 step; the model's integrator is "
            f"{mujoco.mjtIntegrator(model.opt.integrator).name}"
        )
    pinocchio_model = pin.Model()
    joint_of_body = {0: 0}
    basis = {0: pin.JointModelRX, 1: pin.JointModelRY, 2: pin.JointModelRZ}
    for joint in range(model.njnt):
        body = int(model.jnt_bodyid[joint])
        if model.jnt_type[joint] != mujoco.mjtJoint.mjJNT_HINGE or model.body_jntnum[body] != 1:
            raise ValueError(
                f"joint {model.joint(joint).name!r}: AnalyticRK4Provider supports one hinge "
                "joint per body"
            )
        if np.any(model.jnt_pos[joint] != 0):
            raise ValueError(
                f"joint {model.joint(joint).name!r} is at {model.jnt_pos[joint]} in its body; "
                "AnalyticRK4Provider supports hinges at the body origin only"
            )
        axis = model.jnt_axis[joint]
        aligned = np.flatnonzero(axis == 1.0)
        if len(aligned) == 1 and np.count_nonzero(axis) == 1:
            joint_model = basis[int(aligned[0])]()
        else:
            joint_model = pin.JointModelRevoluteUnaligned(*axis)
        placement = pin.SE3(_rotation(model.body_quat[body]), model.body_pos[body].copy())
        parent = joint_of_body[int(model.body_parentid[body])]
        index = pinocchio_model.addJoint(parent, joint_model, placement, model.joint(joint).name)
        joint_of_body[body] = index
        principal = _rotation(model.body_iquat[body])
        tensor = principal @ np.diag(model.body_inertia[body]) @ principal.T
        inertia = pin.Inertia(float(model.body_mass[body]), model.body_ipos[body].copy(), tensor)
        pinocchio_model.appendBodyToJoint(index, inertia, pin.SE3.Identity())
    pinocchio_model.armature = model.dof_armature.copy()
    pinocchio_model.gravity = pin.Motion(np.concatenate([model.opt.gravity, np.zeros(3)]))
    return pinocchio_model


def _rotation(quaternion: np.ndarray) -> np.ndarray:
    """Rotation matrix of a MuJoCo quaternion [w, x, y, z]."""
    matrix = np.empty(9)
    mujoco.mju_quat2Mat(matrix, quaternion)
    return matrix.reshape(3, 3)


def _check_forward_dynamics(
    model: mujoco.MjModel, pinocchio_model: pin.Model, lower: np.ndarray, upper: np.ndarray
) -> None:
    """Raise ``ValueError`` unless ABA equals MuJoCo's qacc (act = tau) at a few states."""
    rng = np.random.default_rng(0)
    data, pinocchio_data = mujoco.MjData(model), pinocchio_model.createData()
    low = np.where(np.isfinite(lower), lower, -np.pi)
    high = np.where(np.isfinite(upper), upper, np.pi)
    for _ in range(3):
        q = low + (high - low) * rng.uniform(0.1, 0.9, NV)
        qdot, tau = rng.normal(size=NV), rng.normal(size=NV)
        data.qpos[:], data.qvel[:], data.act[:], data.ctrl[:] = q, qdot, tau, 0.0
        mujoco.mj_forward(model, data)
        acceleration = pin.aba(pinocchio_model, pinocchio_data, q, qdot, tau)
        error = np.max(np.abs(acceleration - data.qacc)) / max(1.0, np.max(np.abs(data.qacc)))
        if not error < 1e-8:
            raise ValueError(
                f"Pinocchio's forward dynamics differ from MuJoCo's by {error:.1e} (relative) at "
                f"q={q.tolist()}: the model has a feature AnalyticRK4Provider does not model "
                "(joint damping, springs, friction loss, actuator gear or bias, gravity "
                "compensation, fluid forces, ...); use FiniteDifferenceProvider"
            )
