"""Problem interface for discrete-time trajectory optimization.

A problem is the optimal-control problem

    minimize_U   sum_{i<N} l_i(x_i, u_i) + l_N(x_N)
    subject to   x_{i+1} = F_i(x_i, u_i),   x_0 given,

described by :class:`TrajectoryProblem`: three sizes and four methods (``step``, ``rollout``,
``cost``, ``derivatives``), all that the solver in :mod:`optimizers.ddp` requires. A problem
may also implement an optional capability, declared as its own protocol, which the solver
checks for explicitly (``isinstance``) and otherwise replaces by its generic path:

- :class:`ClosedLoopRollout` (a fifth method, ``closed_loop_rollout``): the forward pass's
  closed-loop rollout in one call, e.g. compiled; without it the solver calls ``step`` N times;
- :class:`SoftStateBounds` (``soft_state_bounds``): the thresholds of a cost term that is zero
  between them and rises beyond (a barrier on the states), which the line search uses to
  shorten a step that would run deep past them (:func:`optimizers.line_search.step_to_bounds`);
- :class:`ResidualCurvature` (``residual_curvature``): curvature of the cost that a
  Gauss-Newton ``l_xx`` leaves out, which the iLQR adds as far as it keeps the backward pass
  positive definite (:func:`optimizers.ddp.curved_backward_pass`).

:func:`check_problem` names what a would-be problem lacks.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Protocol, runtime_checkable

import numpy as np


@dataclass
class Derivatives:
    """Derivatives of dynamics and cost along a trajectory ``X`` (N+1, nx), ``U`` (N, nu).

    Attributes
    ----------
    fx, fu : ndarray, shapes (N, nx, nx) and (N, nx, nu)
        Dynamics Jacobians ``d x_{i+1} / d x_i`` and ``d x_{i+1} / d u_i``.
    lx, lxx : ndarray, shapes (N+1, nx) and (N+1, nx, nx)
        Cost gradient and Hessian in ``x``; row ``N`` is the terminal cost ``l_N``.
    lu, luu, lux : ndarray, shapes (N, nu), (N, nu, nu) and (N, nu, nx)
        Stage-cost gradient and Hessians involving ``u``.
    fxx, fux, fuu : ndarray or None, shapes (N, nx, nx, nx), (N, nx, nu, nx), (N, nx, nu, nu)
        Second derivatives of the dynamics, indexed ``[i, output, input, input]``; only used
        by full DDP. ``None`` means identically zero.
    """

    fx: np.ndarray
    fu: np.ndarray
    lx: np.ndarray
    lu: np.ndarray
    lxx: np.ndarray
    luu: np.ndarray
    lux: np.ndarray
    fxx: np.ndarray | None = None
    fux: np.ndarray | None = None
    fuu: np.ndarray | None = None

    def check_shapes(self, state_dim: int, control_dim: int, horizon: int) -> None:
        """Raise ``ValueError`` naming the first field whose shape is wrong."""
        nx, nu, n = state_dim, control_dim, horizon
        expected = {
            "fx": (n, nx, nx),
            "fu": (n, nx, nu),
            "lx": (n + 1, nx),
            "lu": (n, nu),
            "lxx": (n + 1, nx, nx),
            "luu": (n, nu, nu),
            "lux": (n, nu, nx),
            "fxx": (n, nx, nx, nx),
            "fux": (n, nx, nu, nx),
            "fuu": (n, nx, nu, nu),
        }
        for field in fields(self):
            value = getattr(self, field.name)
            if value is None and field.name in ("fxx", "fux", "fuu"):
                continue
            shape = np.shape(value)
            if shape != expected[field.name]:
                raise ValueError(
                    f"Derivatives.{field.name} has shape {shape}, expected "
                    f"{expected[field.name]} for state_dim={nx}, control_dim={nu}, horizon={n}"
                )


@dataclass(frozen=True)
class QuadraticTerminalCost:
    """A quadratic term ``V(x) = g . (x - x_bar) + 0.5 (x - x_bar)' H (x - x_bar)`` at a
    problem's last state, e.g. a value-function model of the cost-to-go beyond it (the
    ``value_gradient``/``value_hessian`` of :class:`optimizers.ddp.DDPResult`).

    Parameters
    ----------
    state : array_like, shape (nx,)
        The expansion point ``x_bar``.
    gradient : array_like, shape (nx,)
        ``g``, the gradient at ``x_bar``.
    hessian : array_like, shape (nx, nx)
        ``H``; only its symmetric part ``0.5 (H + H')`` is kept (the rest does not change
        ``V``), so that ``hessian`` is the Hessian of :meth:`value`. It need not be
        positive semidefinite.

    Raises
    ------
    ValueError
        If the shapes disagree or a value is not finite.
    """

    state: np.ndarray
    gradient: np.ndarray
    hessian: np.ndarray

    def __post_init__(self) -> None:
        arrays = {}
        for name in ("state", "gradient", "hessian"):
            try:
                arrays[name] = np.array(getattr(self, name), dtype=float)
            except (TypeError, ValueError) as error:
                raise ValueError(f"{name} must be a real numeric array: {error}") from error
        nx = arrays["state"].shape[0] if arrays["state"].ndim == 1 else -1
        expected = {"state": (nx,), "gradient": (nx,), "hessian": (nx, nx)}
        for name, array in arrays.items():
            if nx < 1 or array.shape != expected[name]:
                raise ValueError(
                    "QuadraticTerminalCost needs state (nx,), gradient (nx,) and hessian "
                    f"(nx, nx), got {arrays['state'].shape}, {arrays['gradient'].shape} and "
                    f"{arrays['hessian'].shape}"
                )
            if not np.all(np.isfinite(array)):
                raise ValueError(f"QuadraticTerminalCost.{name} is not finite")
        arrays["hessian"] = 0.5 * (arrays["hessian"] + arrays["hessian"].T)
        for name, array in arrays.items():
            array.setflags(write=False)
            object.__setattr__(self, name, array)

    @property
    def state_dim(self) -> int:
        """``nx``."""
        return len(self.state)

    def value(self, x: np.ndarray) -> float:
        """``V(x)``; 0 at ``x_bar``."""
        dx = x - self.state
        return float(self.gradient @ dx + 0.5 * dx @ self.hessian @ dx)

    def derivative(self, x: np.ndarray) -> np.ndarray:
        """``dV/dx = g + H (x - x_bar)``, shape (nx,)."""
        return self.gradient + self.hessian @ (x - self.state)


@runtime_checkable
class TrajectoryProblem(Protocol):
    """A discrete-time optimal-control problem with horizon ``N`` (see module docstring).

    Optional capabilities are separate protocols (:class:`ClosedLoopRollout`).

    Attributes
    ----------
    state_dim, control_dim, horizon : int
        ``nx``, ``nu`` and the number of control steps ``N``.
    """

    state_dim: int
    control_dim: int
    horizon: int

    def step(self, i: int, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Return ``x_{i+1} = F_i(x_i, u_i)``, shape (nx,): a function of ``(i, x, u)`` alone,
        whatever steps were called before."""
        ...

    def rollout(self, x0: np.ndarray, U: np.ndarray) -> np.ndarray:
        """Return the states ``X`` (N+1, nx) obtained by applying ``U`` (N, nu) from ``x0``."""
        ...

    def cost(self, X: np.ndarray, U: np.ndarray) -> float:
        """Return ``sum_i l_i(x_i, u_i) + l_N(x_N)``."""
        ...

    def derivatives(self, X: np.ndarray, U: np.ndarray, second_order: bool) -> Derivatives:
        """Return the derivatives along ``X``, ``U``; fill ``fxx``/``fux``/``fuu`` (or leave
        them ``None`` for zero) when ``second_order`` is true."""
        ...


@runtime_checkable
class ClosedLoopRollout(Protocol):
    """Optional capability of a :class:`TrajectoryProblem`: the forward pass in one call."""

    def closed_loop_rollout(
        self,
        X: np.ndarray,
        feedforward: np.ndarray,
        K: np.ndarray,
        u_min: np.ndarray | None,
        u_max: np.ndarray | None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """States (N+1, nx) and controls (N, nu) of u_i = feedforward_i + K_i (x_i - X_i),
        clipped into [u_min, u_max] unless those are None, from x_0 = X_0: the states of
        ``step`` applied for i = 0..N-1, to round-off (a problem can run the loop compiled)."""
        ...


@dataclass(frozen=True)
class StateBounds:
    """Thresholds ``lower``, ``upper`` (nx,) of a cost term on the states that is zero between
    them and rises beyond them (``-inf``/``inf`` where a state has none), and the ``depth`` (> 0)
    beyond a threshold at which that term's curvature has set in: a state that deep makes the
    next quadratic model see the term, whereas one inside the thresholds leaves it invisible."""

    lower: np.ndarray
    upper: np.ndarray
    depth: float

    def penetration(self, X: np.ndarray) -> np.ndarray:
        """How far each state of ``X`` (..., nx) lies beyond its nearer threshold, shape of
        ``X``: positive beyond, negative (the distance to it) between them."""
        return np.maximum(self.lower - X, X - self.upper)


@runtime_checkable
class SoftStateBounds(Protocol):
    """Optional capability of a :class:`TrajectoryProblem`: the thresholds of a barrier term of
    its cost (a soft bound on the states, such as a quadratic barrier)."""

    def soft_state_bounds(self) -> StateBounds | None:
        """The :class:`StateBounds` of the problem's barrier term, ``None`` if it has none."""
        ...


@runtime_checkable
class ResidualCurvature(Protocol):
    """Optional capability of a :class:`TrajectoryProblem` whose ``derivatives`` give a
    Gauss-Newton ``l_xx``: the residuals' own curvature that it leaves out (or part of it)."""

    def residual_curvature(self, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        """Curvature (N+1, nx, nx) to add to ``l_xx`` along ``X``, ``U`` for the exact
        Hessian (of the parts it covers); symmetric, not necessarily positive semidefinite."""
        ...


def _members(protocol: type) -> list[str]:
    """The attributes and methods a runtime-checkable protocol declares."""
    methods = [name for name, value in vars(protocol).items() if callable(value)]
    return [*protocol.__annotations__, *(m for m in methods if not m.startswith("_"))]


def check_problem(problem: object) -> None:
    """Raise ``TypeError`` naming the members of :class:`TrajectoryProblem` that ``problem``
    lacks (a problem with all of them passes; the optional capabilities are not required)."""
    if isinstance(problem, TrajectoryProblem):
        return
    missing = [name for name in _members(TrajectoryProblem) if not hasattr(problem, name)]
    raise TypeError(
        f"{type(problem).__name__} is not a TrajectoryProblem: it lacks {', '.join(missing)} "
        "(see optimizers.problem.TrajectoryProblem for the required sizes and methods)"
    )


def validate_trajectory(
    problem: TrajectoryProblem, x0: np.ndarray, U: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Check an initial state and control sequence against ``problem``.

    Parameters
    ----------
    problem : TrajectoryProblem
    x0 : array_like, shape (nx,)
    U : array_like, shape (N, nu)

    Returns
    -------
    x0, U : ndarray
        Float64 copies of the inputs.

    Raises
    ------
    ValueError
        If a shape is wrong or a value is not finite; the message names the argument.
    """
    expected_shapes = {
        "x0": ((problem.state_dim,), "(problem.state_dim,)"),
        "U": ((problem.horizon, problem.control_dim), "(problem.horizon, problem.control_dim)"),
    }
    arrays = []
    for name, value in (("x0", x0), ("U", U)):
        try:
            array = np.array(value, dtype=float)
        except (TypeError, ValueError) as error:
            raise ValueError(f"{name} must be a real numeric array: {error}") from error
        shape, description = expected_shapes[name]
        if array.shape != shape:
            raise ValueError(f"{name} has shape {array.shape}, expected {shape} = {description}")
        bad = np.argwhere(~np.isfinite(array))
        if bad.size:
            index = tuple(int(j) for j in bad[0])
            raise ValueError(
                f"{name} contains {len(bad)} non-finite value(s), first {name}{list(index)} = "
                f"{array[index]}"
            )
        arrays.append(array)
    return arrays[0], arrays[1]


class LinearQuadraticProblem:
    """Time-invariant linear dynamics with quadratic tracking cost.

    ``x_{i+1} = A x_i + B u_i`` with stage cost ``0.5 dx' Q dx + 0.5 du' R du`` and terminal
    cost ``0.5 dx_N' QN dx_N``, where ``dx = x - x_ref`` and ``du = u - u_ref``.

    Parameters
    ----------
    A, B : array_like, shapes (nx, nx) and (nx, nu)
    Q, R, QN : array_like, shapes (nx, nx), (nu, nu) and (nx, nx)
        Symmetric weights.
    horizon : int
        Number of control steps ``N``.
    x_ref : array_like, shape (nx,) or (N+1, nx), optional
        State reference (default zero).
    u_ref : array_like, shape (nu,) or (N, nu), optional
        Control reference (default zero).
    """

    def __init__(self, A, B, Q, R, QN, horizon: int, x_ref=None, u_ref=None) -> None:
        self.A, self.B = np.array(A, dtype=float), np.array(B, dtype=float)
        if self.A.ndim != 2 or self.A.shape[0] != self.A.shape[1]:
            raise ValueError(f"A has shape {self.A.shape}, expected a square (nx, nx) matrix")
        if self.B.ndim != 2 or self.B.shape[0] != self.A.shape[0]:
            raise ValueError(f"B has shape {self.B.shape}, expected (nx, nu) with nx = {len(A)}")
        if int(horizon) != horizon or horizon < 1:
            raise ValueError(f"horizon must be a positive integer, got {horizon!r}")
        self.state_dim, self.control_dim = self.B.shape
        self.horizon = int(horizon)
        nx, nu, n = self.state_dim, self.control_dim, self.horizon
        self.Q, self.R, self.QN = (np.array(M, dtype=float) for M in (Q, R, QN))
        for name, M, size in (("Q", self.Q, nx), ("R", self.R, nu), ("QN", self.QN, nx)):
            if M.shape != (size, size):
                raise ValueError(f"{name} has shape {M.shape}, expected {(size, size)}")
        try:
            self.x_ref = np.broadcast_to(0.0 if x_ref is None else x_ref, (n + 1, nx)).copy()
            self.u_ref = np.broadcast_to(0.0 if u_ref is None else u_ref, (n, nu)).copy()
        except ValueError as error:
            raise ValueError(
                f"x_ref must broadcast to {(n + 1, nx)} and u_ref to {(n, nu)}: {error}"
            ) from error

    def step(self, i: int, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        return self.A @ x + self.B @ u

    def rollout(self, x0: np.ndarray, U: np.ndarray) -> np.ndarray:
        X = np.empty((self.horizon + 1, self.state_dim))
        X[0] = x0
        for i in range(self.horizon):
            X[i + 1] = self.step(i, X[i], U[i])
        return X

    def cost(self, X: np.ndarray, U: np.ndarray) -> float:
        dX, dU = X - self.x_ref, U - self.u_ref
        stage = np.einsum("ni,ij,nj->", dX[:-1], self.Q, dX[:-1])
        control = np.einsum("ni,ij,nj->", dU, self.R, dU)
        terminal = dX[-1] @ self.QN @ dX[-1]
        return 0.5 * float(stage + control + terminal)

    def derivatives(self, X: np.ndarray, U: np.ndarray, second_order: bool) -> Derivatives:
        n = self.horizon
        dX, dU = X - self.x_ref, U - self.u_ref
        lxx = np.repeat(self.Q[None], n + 1, axis=0)
        lxx[n] = self.QN
        lx = np.einsum("nij,nj->ni", lxx, dX)
        # Linear dynamics: the second-order terms are zero, which ``None`` encodes.
        return Derivatives(
            fx=np.repeat(self.A[None], n, axis=0),
            fu=np.repeat(self.B[None], n, axis=0),
            lx=lx,
            lu=dU @ self.R.T,
            lxx=lxx,
            luu=np.repeat(self.R[None], n, axis=0),
            lux=np.zeros((n, self.control_dim, self.state_dim)),
        )
