"""Derivative providers: Jacobians and Hessians of the MyBot step x_{i+1} = F(x_i, u_i).

The DDP backward sweep (eqs. 10-12) needs F_x, F_u along the nominal trajectory and, for full
DDP, the second derivatives F_xx, F_xu, F_uu. A :class:`DynamicsDerivativeProvider` supplies
them, so that :class:`mybot.planning.problem.MyBotProblem` does not care how they are made;
:class:`FiniteDifferenceProvider` is the paper's way (eq. 13), done fast.

Structure of F exploited here
-----------------------------
With x = [q, qdot, tau] and u = taudot, :func:`mybot_env.dynamics.step` holds tau_i over the
step (MuJoCo RK4 with ctrl = 0, eq. 15) and then sets tau_{i+1} = tau_i + u_i Ts (eq. 16). So

- the (q, qdot) rows of F do not depend on u at all, and
- the tau rows are exactly linear: d tau_{i+1} / d x_i = [0, 0, I], d tau_{i+1} / d u_i = Ts I.

Hence F_x = [[d(q, qdot)_{i+1} / d(q, qdot, tau)_i], [0, 0, I]] and F_u = [[0], [Ts I]]: only
the 14 x 21 upper block of F_x needs numerical differentiation (21 perturbed states per step,
42 for central differences, instead of 56 for the full 28-dimensional input), and for the second
order F_ux = F_uu = 0 exactly while F_xx is zero in its tau rows.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import mujoco
import numpy as np
from mujoco import rollout

from mybot_env.model import CONTROL_DIM, STATE_DIM


@runtime_checkable
class DynamicsDerivativeProvider(Protocol):
    """Derivatives of the step x_{i+1} = F(x_i, u_i) along a trajectory.

    Both methods take states ``X`` (N+1, nx) and controls ``U`` (N, nu) and evaluate at the
    pairs (x_i, u_i), i = 0..N-1 (the last state has no step and is only there so that the
    arrays are the solver's trajectory as is).
    """

    def jacobians(self, X: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """F_x (N, nx, nx) and F_u (N, nx, nu) of eq. (13)."""
        ...

    def second_order(
        self, X: np.ndarray, U: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
        """F_xx (N, nx, nx, nx), F_ux (N, nx, nu, nx), F_uu (N, nx, nu, nu).

        Indexed [i, output, input, input] as in :class:`optimizers.problem.Derivatives`;
        ``None`` stands for an identically zero array. This may cost much more than
        :meth:`jacobians` (an order of magnitude for finite differences).
        """
        ...


class FiniteDifferenceProvider:
    """Finite-difference derivatives of :func:`mybot_env.dynamics.step`, batched.

    All N steps and all perturbations go through ONE ``mujoco.rollout`` call of one-step
    rollouts (``nstep=1``, ctrl = 0 since the torque is held, initial states in
    ``mjSTATE_FULLPHYSICS`` layout) on a reused, multithreaded ``mujoco.rollout.Rollout``. Only
    the 21 state components are perturbed (see the module docstring): the tau rows and F_u are
    filled in exactly.

    Work per call, in one-step rollouts (``benchmarks/bench_derivatives.py`` times them):

    - :meth:`jacobians`: 42 N for central differences (eq. 13), 22 N for forward ones;
    - :meth:`second_order`: 463 N (every x_i, the 42 points x_i +- h e_a and the 420 points
      x_i +- h (e_a + e_b), a < b), an order of magnitude more than the Jacobians.

    Parameters
    ----------
    model : mujoco.MjModel
        The arm, with x = [qpos, qvel, act] (nq = nv = na = nu); its ``opt.timestep`` is Ts.
    step_size : float
        Perturbation alpha of eq. (13) for the Jacobians; the default is Table II's 1e-5.
    threads : int
        Threads of the rollout pool (0 runs the rollouts on the calling thread).
    central : bool
        Central differences (eq. 13, error O(alpha^2)) or forward differences (O(alpha)).
    second_order_step_size : float
        Perturbation h of the second differences in :meth:`second_order`. Larger than
        ``step_size`` because their round-off error grows like eps / h^2: with states of order
        one and h = 1e-4 it is about 1e-8, while 1e-5 would leave about 1e-6.

    Notes
    -----
    A central difference that straddles a non-smooth point of the dynamics returns the mean
    of the two one-sided slopes. Joint limits are such points: MuJoCo's soft limit constraint
    switches on when a joint crosses its range, so at a state within ``step_size`` of a limit
    the column of that joint averages the free and the constrained dynamics, and the second
    differences there see the constraint stiffness divided by h.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        step_size: float = 1e-5,
        threads: int = 2,
        central: bool = True,
        second_order_step_size: float = 1e-4,
    ) -> None:
        if not (model.nq == model.nv == model.na == model.nu) or 3 * model.nv != STATE_DIM:
            raise ValueError(
                "FiniteDifferenceProvider needs the arm's x = [qpos, qvel, act] layout with "
                f"nq = nv = na = nu = {STATE_DIM // 3}; the model has nq={model.nq}, "
                f"nv={model.nv}, na={model.na}, nu={model.nu}"
            )
        for name, value in (
            ("step_size", step_size),
            ("second_order_step_size", second_order_step_size),
        ):
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive finite number, got {value!r}")
        if not (isinstance(threads, int | np.integer) and threads >= 0):
            raise ValueError(f"threads must be a non-negative integer, got {threads!r}")
        self.model = model
        self.step_size = float(step_size)
        self.second_order_step_size = float(second_order_step_size)
        self.threads = int(threads)
        self.central = bool(central)
        self._rollout = rollout.Rollout(nthread=self.threads)
        self._datas = [mujoco.MjData(model) for _ in range(max(1, self.threads))]
        # rollout's initial states are full physics states, here those of a reset MjData.
        spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        self._template = np.empty(mujoco.mj_stateSize(model, spec))
        mujoco.mj_getState(model, mujoco.MjData(model), self._template, spec)
        # FULLPHYSICS is [time, qpos, qvel, act, (history, plugin state)]: x starts after time.
        self._offset = mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_TIME)
        self._zero_control = np.zeros((1, 1, model.nu))
        self._zero_warmstart = np.zeros((1, model.nv))

    def close(self) -> None:
        """Shut the rollout thread pool down; the provider cannot be used afterwards."""
        self._rollout.close()

    def jacobians(self, X: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """F_x (N, 21, 21) and F_u (N, 21, 7) at (x_i, u_i), i < N, by eq. (13).

        Parameters
        ----------
        X : array_like, shape (N+1, 21)
            States [q, qdot, tau]; ``X[N]`` is not used.
        U : array_like, shape (N, 7)
            Torque rates; F does not depend on them beyond the exact tau rows, so they are
            only checked.

        Returns
        -------
        fx, fu : ndarray
            The (q, qdot) rows of ``fx`` by finite differences with step ``step_size``
            (central or forward), its tau rows [0, 0, I] and ``fu = [[0], [Ts I]]`` exactly.

        Raises
        ------
        ValueError
            If a shape is wrong or a value is not finite.
        """
        states = check_trajectory(X, U)
        count, nx, moving = len(states), STATE_DIM, 2 * self.model.nv
        eye = self.step_size * np.eye(nx)
        if self.central:
            perturbations = np.concatenate([eye, -eye])
        else:
            perturbations = np.concatenate([np.zeros((1, nx)), eye])
        points = states[:, None, :] + perturbations[None]  # (N, P, 21)
        reached = self._step_q_qdot(points.reshape(-1, nx)).reshape(count, -1, moving)
        if self.central:
            change = reached[:, :nx] - reached[:, nx:]  # (N, input, output)
            spacing = np.diagonal(points[:, :nx] - points[:, nx:], axis1=1, axis2=2)
        else:
            change = reached[:, 1:] - reached[:, :1]
            spacing = np.diagonal(points[:, 1:] - points[:, :1], axis1=1, axis2=2)
        return step_jacobians(
            np.swapaxes(change / spacing[:, :, None], 1, 2), self.model.opt.timestep
        )

    def second_order(self, X: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, None, None]:
        """F_xx (N, 21, 21, 21) [i, output, input, input] by second differences; F_ux = F_uu = 0.

        The (q, qdot) rows come from the seven-point second-order-accurate formulas
        (Abramowitz and Stegun 25.3.23 and 25.3.27), with f_0 = f(x_i), f_{+-a} = f(x_i +- h e_a)
        and f_{+-ab} = f(x_i +- h (e_a + e_b)):

            F_aa = (f_a - 2 f_0 + f_-a) / h^2,
            F_ab = (f_ab - f_a - f_b + 2 f_0 - f_-a - f_-b + f_-ab) / (2 h^2),   a != b,

        one rollout call of 463 N one-step rollouts (see the class docstring for the cost). The
        tau rows are linear in x (module docstring), so their F_xx is zero, and the control
        enters F only through tau_{i+1} = tau_i + u Ts, so F_ux and F_uu are exactly zero:
        they are returned as ``None``, which :class:`optimizers.problem.Derivatives` reads as
        zero.

        Raises
        ------
        ValueError
            If a shape is wrong or a value is not finite.
        """
        states = check_trajectory(X, U)
        count, nx, moving = len(states), STATE_DIM, 2 * self.model.nv
        h = self.second_order_step_size
        rows, cols = np.triu_indices(nx, k=1)
        eye = h * np.eye(nx)
        pairs = eye[rows] + eye[cols]
        perturbations = np.concatenate([np.zeros((1, nx)), eye, -eye, pairs, -pairs])
        points = (states[:, None, :] + perturbations[None]).reshape(-1, nx)
        reached = self._step_q_qdot(points).reshape(count, -1, moving)
        npair = len(rows)
        center = reached[:, :1]
        plus, minus = reached[:, 1 : 1 + nx], reached[:, 1 + nx : 1 + 2 * nx]
        pair_plus = reached[:, 1 + 2 * nx : 1 + 2 * nx + npair]
        pair_minus = reached[:, 1 + 2 * nx + npair :]
        hessian = np.zeros((count, nx, nx, moving))  # [i, input, input, output]
        diagonal = np.arange(nx)
        hessian[:, diagonal, diagonal] = (plus - 2 * center + minus) / h**2
        mixed = (
            pair_plus
            + pair_minus
            + 2 * center
            - plus[:, rows]
            - plus[:, cols]
            - minus[:, rows]
            - minus[:, cols]
        ) / (2 * h**2)
        hessian[:, rows, cols] = mixed
        hessian[:, cols, rows] = mixed
        return step_hessians(np.moveaxis(hessian, 3, 1)), None, None

    def _step_q_qdot(self, states: np.ndarray) -> np.ndarray:
        """(q, qdot) after one held-torque step from each of ``states`` (B, 21): one rollout."""
        initial = np.tile(self._template, (len(states), 1))
        initial[:, self._offset : self._offset + STATE_DIM] = states
        reached, _ = self._rollout.rollout(
            self.model,
            self._datas,
            initial,
            self._zero_control,
            nstep=1,
            initial_warmstart=self._zero_warmstart,
        )
        return reached[:, 0, self._offset : self._offset + 2 * self.model.nv]


def step_jacobians(moving: np.ndarray, timestep: float) -> tuple[np.ndarray, np.ndarray]:
    """F_x (N, 21, 21) and F_u (N, 21, 7) from the (q, qdot) rows ``moving`` (N, 14, 21) of F_x:
    the tau rows of F_x are [0, 0, I] and F_u = [[0], [Ts I]] exactly (module docstring)."""
    count, rows = moving.shape[:2]
    fx = np.zeros((count, STATE_DIM, STATE_DIM))
    fx[:, :rows] = moving
    fx[:, rows:, rows:] = np.eye(STATE_DIM - rows)
    fu = np.zeros((count, STATE_DIM, CONTROL_DIM))
    fu[:, rows:] = timestep * np.eye(CONTROL_DIM)
    return fx, fu


def step_hessians(moving: np.ndarray) -> np.ndarray:
    """F_xx (N, 21, 21, 21) from its (q, qdot) rows ``moving`` (N, 14, 21, 21): the tau rows are
    linear in x, so their F_xx is zero (module docstring)."""
    fxx = np.zeros((len(moving), STATE_DIM, STATE_DIM, STATE_DIM))
    fxx[:, : moving.shape[1]] = moving
    return fxx


def check_finite(**arrays: np.ndarray) -> None:
    """Raise ``ValueError`` naming the first non-finite entry of the named arrays."""
    for name, value in arrays.items():
        if not np.all(np.isfinite(value)):
            first = [int(j) for j in np.argwhere(~np.isfinite(value))[0]]
            raise ValueError(f"{name} is not finite, first at {name}{first}")


def check_trajectory(X: np.ndarray, U: np.ndarray) -> np.ndarray:
    """Validate ``X`` (N+1, 21) and ``U`` (N, 7) for a provider; return the N states
    x_0..x_{N-1} whose steps are differentiated."""
    X, U = np.asarray(X, dtype=float), np.asarray(U, dtype=float)
    if U.ndim != 2 or U.shape[1] != CONTROL_DIM or len(U) < 1:
        raise ValueError(f"U has shape {U.shape}, expected (N, {CONTROL_DIM}) with N >= 1")
    if X.shape != (len(U) + 1, STATE_DIM):
        raise ValueError(
            f"X has shape {X.shape}, expected (N+1, {STATE_DIM}) = {(len(U) + 1, STATE_DIM)} "
            f"for U of shape {U.shape}"
        )
    check_finite(X=X, U=U)
    return X[:-1]
