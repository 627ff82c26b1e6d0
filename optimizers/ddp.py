"""Discrete-time differential dynamic programming (DDP) and iLQR.

The solver minimizes ``sum_i l_i(x_i, u_i) + l_N(x_N)`` subject to ``x_{i+1} = F_i(x_i, u_i)``
for any :class:`~optimizers.problem.TrajectoryProblem`. Each iteration

1. evaluates the derivatives along the nominal trajectory ``(X, U)``,
2. runs the backward pass (Jacobson and Mayne 1970; Tassa, Erez and Todorov, "Synthesis and
   stabilization of complex behaviors through online trajectory optimization", IROS 2012):

   Q_x  = l_x  + f_x^T V_x+           Q_u  = l_u  + f_u^T V_x+
   Q_xx = l_xx + f_x^T V_xx+ f_x      Q_ux = l_ux + f_u^T V_xx+ f_x    Q_uu = l_uu + f_u^T V_xx+ f_u

   where ``+`` marks step ``i + 1`` (``method="ddp"`` adds the tensor contractions
   ``V_x+ . f_xx``, ``V_x+ . f_ux``, ``V_x+ . f_uu``), ``k = -Q_uu^-1 Q_u``,
   ``K = -Q_uu^-1 Q_ux`` and the value update of Tassa 2012, eq. (11),

   V_x  = Q_x  + K^T Q_uu k + K^T Q_u  + Q_ux^T k
   V_xx = Q_xx + K^T Q_uu K + K^T Q_ux + Q_ux^T K,

   or, with control limits, solves the box-constrained QP for ``k`` with :func:`boxqp` and
   zeroes the rows of ``K`` of clamped controls (Tassa, Mansard and Todorov, "Control-limited
   differential dynamic programming", ICRA 2014); the paper's eqs. (10)-(12) are this
   recursion. ``V_x``, ``V_xx`` of every step, from ``V_N = l_N`` down to ``V_0``, are kept
   (:attr:`DDPResult.value_gradient`, :attr:`DDPResult.value_hessian`),
3. runs the forward pass ``u_i = clip(U_i + alpha k_i + K_i (x_i - X_i))`` with a backtracking
   line search on ``alpha`` (or a fixed ``alpha``).

Regularization is added to the control Hessian, ``Q_uu + mu I`` (Tassa's ``regType = 1``), and
``mu`` follows the quadratic schedule of Tassa 2012, Sec. II-F. The value update and the
expected reduction use the unregularized ``Q_uu``.

Speed: the backward recursion is compiled with numba (:func:`_sweep`; about 1.4 ms for
nx = 21, nu = 7, N = 200 on this project's machine, against 4.4 ms for the same recursion as
numpy calls, whose per-step overhead dominated). It is compiled once per machine and cached
beside this file (the first solve after an install or an edit of this file takes about 5 s
more). The forward pass is a plain loop over ``problem.step``, the problem's own dynamics.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Literal, NamedTuple

import numba
import numpy as np
from scipy.linalg import cho_solve

from mybot.optimizers.boxqp import boxqp
from mybot.optimizers.problem import Derivatives, TrajectoryProblem, validate_trajectory

# Convergence is only declared while the regularization is below this value: a heavily
# regularized backward pass yields small steps far from a minimum (Tassa's iLQG uses 1e-5).
_MAX_REGULARIZATION_AT_CONVERGENCE = 1e-5


class DDPStatus(StrEnum):
    """Why :func:`solve` stopped; compares equal to its string value."""

    CONVERGED_GRADIENT = "converged_gradient"
    CONVERGED_EXPECTED_REDUCTION = "converged_expected_reduction"
    MAX_ITERATIONS = "max_iterations"
    REGULARIZATION_EXCEEDED = "regularization_exceeded"
    LINE_SEARCH_FAILED = "line_search_failed"
    FIXED_STEP = "fixed_step"


@dataclass
class IterationLog:
    """Record of one solver iteration (one backward pass and at most one line search).

    Attributes
    ----------
    iteration : int
        Zero-based iteration index.
    cost : float
        Cost of the nominal trajectory at the end of the iteration.
    expected_reduction : float
        Reduction predicted by the quadratic model for ``step`` (for the full step when no
        forward pass ran).
    actual_reduction : float
        Cost reduction of the last forward trial; ``-inf`` if it was not finite, 0 if none ran.
    step : float
        Step size ``alpha`` of the last forward trial, 0 if no forward pass ran.
    regularization : float
        ``mu`` used by the successful backward pass.
    gradient_norm : float
        ``max_i,j |k_ij| / (|U_ij| + 1)`` (Tassa 2012's gradient criterion, maximum form).
    accepted : bool
        Whether the nominal trajectory was replaced.
    time_derivatives, time_backward, time_forward : float
        Seconds spent in each phase of this iteration.
    """

    iteration: int
    cost: float
    expected_reduction: float
    actual_reduction: float
    step: float
    regularization: float
    gradient_norm: float
    accepted: bool
    time_derivatives: float
    time_backward: float
    time_forward: float


@dataclass
class DDPOptions:
    """Options of :func:`solve`.

    Attributes
    ----------
    method : {"ilqr", "ddp"}
        ``"ddp"`` adds the second-order dynamics terms ``V_x' . f_xx`` etc. to ``Q``.
    max_iterations : int
        Maximum number of iterations, each one backward pass and at most one line search (a
        failed line search counts as an iteration).
    fixed_step : float in (0, 1], optional
        If set, every iteration takes this step, without line search and without convergence
        checks, and accepts it even if the cost increases (only a non-finite trial is
        rejected). The solver then runs exactly ``max_iterations`` iterations unless the
        regularization runs out.
    line_search_steps : tuple of float in (0, 1]
        Step sizes tried in order; the first that satisfies the acceptance test is taken.
    accept_ratio : float in [0, 1)
        A step is accepted if ``actual / expected reduction > accept_ratio`` (Tassa 2012's
        ``c_1``, an Armijo condition). The default 0.1 is Crocoddyl's ``th_acceptstep``: a
        smaller one accepts full steps whose quadratic model overshoots badly, iteration after
        iteration (a random reach crawled through 100 iterations at a ratio of about 0.03).
    reg_init, reg_min, reg_max, reg_factor : float
        Regularization ``mu`` of ``Q_uu + mu I``: initial value, smallest non-zero value
        (below it ``mu`` drops to 0), value beyond which the solver gives up, and ``delta_0``
        of the quadratic schedule. ``reg_init = 0`` makes an LQ problem converge in one
        iteration.
    tol_expected_reduction : float
        Converged when the full-step expected reduction is below
        ``tol_expected_reduction * (1 + |cost|)``.
    tol_gradient : float
        Converged when :attr:`IterationLog.gradient_norm` is below this.
    u_min, u_max : array_like, shape (nu,) or scalar, optional
        Control limits (either may be omitted, meaning unbounded on that side).
    verbose : bool
        Print one line per iteration.
    callback : callable, optional
        Called with each :class:`IterationLog` as soon as the iteration ends.
    """

    method: Literal["ilqr", "ddp"] = "ilqr"
    max_iterations: int = 100
    fixed_step: float | None = None
    line_search_steps: tuple[float, ...] = tuple(0.5**j for j in range(11))
    accept_ratio: float = 0.1
    reg_init: float = 0.0
    reg_min: float = 1e-8
    reg_max: float = 1e10
    reg_factor: float = 1.6
    tol_expected_reduction: float = 1e-9
    tol_gradient: float = 1e-6
    u_min: np.ndarray | float | None = None
    u_max: np.ndarray | float | None = None
    verbose: bool = False
    callback: Callable[[IterationLog], None] | None = None

    def __post_init__(self) -> None:
        if self.method not in ("ilqr", "ddp"):
            raise ValueError(f"method must be 'ilqr' or 'ddp', got {self.method!r}")
        if int(self.max_iterations) != self.max_iterations or self.max_iterations < 1:
            raise ValueError(
                f"max_iterations must be a positive integer, got {self.max_iterations}"
            )
        if self.fixed_step is not None and not 0.0 < self.fixed_step <= 1.0:
            raise ValueError(f"fixed_step must be in (0, 1], got {self.fixed_step}")
        self.line_search_steps = tuple(float(a) for a in self.line_search_steps)
        if not self.line_search_steps or not all(0.0 < a <= 1.0 for a in self.line_search_steps):
            raise ValueError(
                f"line_search_steps must be a non-empty sequence of values in (0, 1], "
                f"got {self.line_search_steps}"
            )
        if not 0.0 <= self.accept_ratio < 1.0:
            raise ValueError(f"accept_ratio must be in [0, 1), got {self.accept_ratio}")
        if not 0.0 < self.reg_min <= self.reg_max:
            raise ValueError(
                f"need 0 < reg_min <= reg_max, got reg_min={self.reg_min}, reg_max={self.reg_max}"
            )
        if not 0.0 <= self.reg_init <= self.reg_max:
            raise ValueError(f"reg_init must be in [0, reg_max], got {self.reg_init}")
        if not self.reg_factor > 1.0:
            raise ValueError(f"reg_factor must be > 1, got {self.reg_factor}")
        if self.tol_expected_reduction < 0 or self.tol_gradient < 0:
            raise ValueError("tol_expected_reduction and tol_gradient must be >= 0")
        for name in ("u_min", "u_max"):
            value = getattr(self, name)
            if value is not None:
                value = np.array(value, dtype=float)
                if value.ndim > 1 or np.isnan(value).any():
                    raise ValueError(f"{name} must be a scalar or a 1-D array without NaN")
                setattr(self, name, value)
        if self.u_min is not None and self.u_max is not None:
            try:
                crossed = np.any(self.u_min > self.u_max)
            except ValueError as error:
                raise ValueError(f"u_min and u_max have incompatible shapes: {error}") from error
            if crossed:
                raise ValueError(f"u_min must be <= u_max, got {self.u_min} and {self.u_max}")

    @classmethod
    def paper(cls, method: Literal["ilqr", "ddp"] = "ddp", **overrides) -> DDPOptions:
        """Settings of the paper's expert: 10 iterations with fixed step 0.7 and no initial
        regularization (raised only after a failed backward pass or a non-finite trial);
        ``overrides`` replace any field, e.g. ``u_min``/``u_max``."""
        settings = {"method": method, "max_iterations": 10, "fixed_step": 0.7, "reg_init": 0.0}
        return cls(**(settings | overrides))


@dataclass
class DDPResult:
    """Output of :func:`solve`.

    Attributes
    ----------
    X, U : ndarray, shapes (N+1, nx) and (N, nu)
        Final trajectory: the best one found, except with ``fixed_step`` where it is the last
        accepted one. Always finite.
    k, K : ndarray, shapes (N, nu) and (N, nu, nx)
        Feedforward and feedback gains of the last successful backward pass (computed around
        the trajectory of that iteration, :attr:`expansion_X`; around ``X, U`` when
        converged). Zero if none succeeded.
    value_gradient, value_hessian : ndarray, shapes (N+1, nx) and (N+1, nx, nx)
        ``V_x`` and ``V_xx`` of the same backward pass at steps 0..N (row N: ``l_x``, ``l_xx``
        of the terminal cost l_N), eq. (11) of Tassa 2012: with ``dx = x - expansion_X[i]``,
        ``V_x . dx + 0.5 dx' V_xx dx`` is the pass's quadratic model of how the optimal
        cost-to-go ``l_i + ... + l_N`` from state x at step i differs from its value at
        ``expansion_X[i]``. At a converged solution ``expansion_X`` is ``X`` and ``V_x[0]`` is
        the gradient of the optimal cost with respect to ``x0``. For ``method="ilqr"`` the
        curvature is Gauss-Newton (the problem's ``l_xx``, no ``V_x . f_xx`` terms). Zero if
        no pass succeeded.
    expansion_X : ndarray, shape (N+1, nx)
        States of the trajectory that pass expanded around: ``X`` itself when the solver
        converged or no step was accepted after the pass, else the trajectory before the last
        accepted step (always so with ``fixed_step``); the initial rollout if no pass
        succeeded.
    cost : float
        Cost of ``X, U``.
    cost_history : list of float
        Initial cost followed by the cost after each accepted iteration.
    log : list of IterationLog
    status : DDPStatus
    iterations : int
        Number of iterations run (``len(log)``).
    timings : dict
        Seconds spent in ``"derivatives"``, ``"backward"``, ``"forward"`` and ``"total"``.
    """

    X: np.ndarray
    U: np.ndarray
    k: np.ndarray
    K: np.ndarray
    value_gradient: np.ndarray
    value_hessian: np.ndarray
    expansion_X: np.ndarray
    cost: float
    cost_history: list[float]
    log: list[IterationLog]
    status: DDPStatus
    iterations: int
    timings: dict[str, float] = field(default_factory=dict)

    @property
    def converged(self) -> bool:
        return self.status in (
            DDPStatus.CONVERGED_GRADIENT,
            DDPStatus.CONVERGED_EXPECTED_REDUCTION,
        )


@dataclass
class _Expansion:
    """The derivatives as the backward pass reads them: float64, C-contiguous.

    The pass works in homogeneous coordinates ``z = (1, dx, du)``: the stage model is
    ``0.5 z' L_i z`` and the linearized dynamics ``(1, dx') = F_i z``, so each step needs one
    matrix product ``Q = L_i + F_i' V F_i`` with the value function ``0.5 (1, dx)' V (1, dx)``,
    i.e. ``V = [[*, V_x'], [V_x, V_xx]]``. :func:`_sweep` assembles F_i and L_i from these
    arrays step by step (no (N, 29, 29) copies).
    """

    fx: np.ndarray  # (N, nx, nx)
    fu: np.ndarray  # (N, nx, nu)
    lx: np.ndarray  # (N+1, nx)
    lxx: np.ndarray  # (N+1, nx, nx)
    lu: np.ndarray  # (N, nu)
    luu: np.ndarray  # (N, nu, nu)
    lux: np.ndarray  # (N, nu, nx)
    Fzz: np.ndarray | None  # (N, nx, (nx + nu)**2): second derivatives of F in (x, u)


def _expand(d: Derivatives, nx: int, nu: int, n: int, second_order: bool) -> _Expansion:
    d.check_shapes(nx, nu, n)
    arrays = {
        name: np.ascontiguousarray(getattr(d, name), dtype=float)
        for name in ("fx", "fu", "lx", "lxx", "lu", "luu", "lux")
    }
    Fzz = None
    if second_order and any(t is not None for t in (d.fxx, d.fux, d.fuu)):
        Fzz = np.zeros((n, nx, nx + nu, nx + nu))
        if d.fxx is not None:
            Fzz[:, :, :nx, :nx] = d.fxx
        if d.fux is not None:
            Fzz[:, :, nx:, :nx] = d.fux
            Fzz[:, :, :nx, nx:] = np.swapaxes(d.fux, 2, 3)
        if d.fuu is not None:
            Fzz[:, :, nx:, nx:] = d.fuu
        Fzz = Fzz.reshape(n, nx, (nx + nu) ** 2)
    return _Expansion(**arrays, Fzz=Fzz)


def _box_gains(
    Quu: np.ndarray, rhs: np.ndarray, lower: np.ndarray, upper: np.ndarray, warm_start: np.ndarray
) -> np.ndarray | None:
    """``[k | K]`` under control limits (Tassa 2014): ``k`` from :func:`boxqp`, ``K`` from the
    free block of ``Q_uu`` with zero rows for clamped controls; ``None`` if the QP fails."""
    k, code, chol_free, free = boxqp(Quu, rhs[:, 0], lower, upper, warm_start)
    if code < 1:
        return None
    kK = np.zeros_like(rhs)
    kK[:, 0] = k
    if free.any():
        kK[free, 1:] = -cho_solve((chol_free, True), rhs[free, 1:], check_finite=False)
    return kK


class _BackwardPass(NamedTuple):
    """Output of :func:`_backward_pass`."""

    k: np.ndarray  # (N, nu)
    K: np.ndarray  # (N, nu, nx)
    dV1: float
    dV2: float
    Vx: np.ndarray  # (N+1, nx)
    Vxx: np.ndarray  # (N+1, nx, nx)


def _backward_pass(
    e: _Expansion, reg: float, lower: np.ndarray | None, upper: np.ndarray | None
) -> _BackwardPass | None:
    """Riccati-like sweep; return the gains, expected reduction and value function, or
    ``None`` if ``Q_uu + reg I`` is not positive definite (or the gains are not finite) at
    some step.

    ``lower``/``upper`` (N, nu) bound ``du = u - U``; ``None`` means unconstrained. The expected
    reduction for step ``alpha`` is ``-(alpha dV1 + alpha**2 dV2)``. ``Vx``, ``Vxx`` are the
    value function's gradient and Hessian at steps 0..N (step N: ``l_x``, ``l_xx`` of l_N).

    The recursion runs compiled (:func:`_sweep`); it hands a step back only where the box QP
    is needed (limits violated by the unconstrained gains, or ``Q_uu + reg I`` indefinite under
    limits), whose gains :func:`_box_gains` supplies before the sweep resumes at that step.
    """
    (n, nx), nu = e.lx.shape, e.lu.shape[1]
    n, s, m = n - 1, 1 + nx, 1 + nx + nu
    gains = np.empty((n, nu, s))  # [k_i | K_i]
    Qu_all, Quu_all = np.empty((n, nu)), np.empty((n, nu, nu))
    Q, V = np.empty((m, m)), np.zeros((s, s))
    V[1:, 0] = V[0, 1:] = e.lx[n]
    V[1:, 1:] = e.lxx[n]
    Vx, Vxx = np.empty((n + 1, nx)), np.empty((n + 1, nx, nx))
    Vx[n], Vxx[n] = e.lx[n], e.lxx[n]
    Fzz = _NO_ARRAY_3D if e.Fzz is None else e.Fzz
    derivatives = (e.fx, e.fu, e.lx, e.lxx, e.lu, e.luu, e.lux, Fzz)
    limits = (_NO_ARRAY_2D, _NO_ARRAY_2D) if lower is None else (lower, upper)
    reg, step, given = float(reg), n - 1, False  # fixed argument types: one compilation
    while (
        stop := _sweep(
            derivatives, *limits, reg, step, given, V, Q, gains, Qu_all, Quu_all, Vx, Vxx
        )
    ) >= 0:
        if lower is None:
            return None
        warm_start = gains[stop + 1, :, 0] if stop + 1 < n else np.zeros(nu)
        Quu_reg = Q[s:, s:] + reg * np.eye(nu)
        kK = _box_gains(Quu_reg, Q[s:, :s], lower[stop], upper[stop], warm_start)
        if kK is None:
            return None
        gains[stop] = kK
        step, given = stop, True
    if not np.isfinite(gains).all():
        return None
    k, K = gains[:, :, 0], gains[:, :, 1:]
    dV1 = float(np.sum(k * Qu_all))
    dV2 = 0.5 * float(np.einsum("ni,nij,nj->", k, Quu_all, k))
    return _BackwardPass(k, K, dV1, dV2, Vx, Vxx)


_NO_ARRAY_2D = np.empty((0, 0))
_NO_ARRAY_3D = np.empty((0, 0, 0))


@numba.njit(cache=True)
def _sweep(derivatives, lower, upper, reg, start, given, V, Q, gains, Qu_all, Quu_all, Vx, Vxx):
    """The backward recursion of the module docstring from step ``start`` down to 0, compiled.

    Per step, in homogeneous coordinates (:class:`_Expansion`): ``Q = L + F' V F`` (plus
    ``V_x . Fzz`` when ``Fzz`` is not empty), the Cholesky factor of ``Q_uu + reg I``,
    ``[k | K] = -(Q_uu + reg I)^-1 [Q_u | Q_ux]`` and the value update
    ``V = sym(Q_xx + kK' (Q_uu kK + 2 [Q_u | Q_ux]))`` of Tassa 2012, eq. (11), with the
    unregularized ``Q_uu``. ``derivatives`` is ``(fx, fu, lx, lxx, lu, luu, lux, Fzz)``. ``V``
    holds V_{start+1} on entry and is updated in place, and each step's V_x,i and V_xx,i are
    copied to ``Vx[i]``, ``Vxx[i]``; ``given`` means ``gains[start]`` is already set (the box
    QP's).

    Returns -1 when the sweep is done, or the step i whose gains the caller must supply: the
    factorization failed or (with non-empty ``lower``/``upper``) ``k`` left the box. ``Q`` then
    holds Q_i and ``V`` still V_{i+1}.
    """
    fx, fu, lx, lxx, lu, luu, lux, Fzz = derivatives
    nx, nu = fu.shape[1], fu.shape[2]
    s, m, nz = 1 + nx, 1 + nx + nu, nx + nu
    chol = np.zeros((nu, nu))
    F, L = np.zeros((s, m)), np.zeros((m, m))  # F_i and L_i, assembled below
    F[0, 0] = 1.0
    for i in range(start, -1, -1):
        F[1:, 1:s], F[1:, s:] = fx[i], fu[i]
        L[1:s, 0], L[0, 1:s], L[s:, 0], L[0, s:] = lx[i], lx[i], lu[i], lu[i]
        L[1:s, 1:s], L[s:, s:], L[s:, 1:s], L[1:s, s:] = lxx[i], luu[i], lux[i], lux[i].T
        Q[:, :] = F.T @ (V @ F) + L
        if Fzz.shape[0] > 0:
            for a in range(s - 1):
                value_gradient = V[1 + a, 0]
                for p in range(nz):
                    for r in range(nz):
                        Q[1 + p, 1 + r] += value_gradient * Fzz[i, a, p * nz + r]
        kK = gains[i]
        if not given:
            for a in range(nu):  # Cholesky factor of Q_uu + reg I
                for b in range(a + 1):
                    total = Q[s + a, s + b] + (reg if a == b else 0.0)
                    for c in range(b):
                        total -= chol[a, c] * chol[b, c]
                    if a == b:
                        if not total > 0.0:
                            return i
                        chol[a, a] = np.sqrt(total)
                    else:
                        chol[a, b] = total / chol[b, b]
            for col in range(s):  # kK = -chol'^-1 chol^-1 [Q_u | Q_ux]
                for a in range(nu):
                    total = -Q[s + a, col]
                    for c in range(a):
                        total -= chol[a, c] * kK[c, col]
                    kK[a, col] = total / chol[a, a]
                for a in range(nu - 1, -1, -1):
                    total = kK[a, col]
                    for c in range(a + 1, nu):
                        total -= chol[c, a] * kK[c, col]
                    kK[a, col] = total / chol[a, a]
            if lower.shape[0] > 0:
                for a in range(nu):
                    if kK[a, 0] < lower[i, a] or kK[a, 0] > upper[i, a]:
                        return i
        given = False
        Quu = Q[s:, s:].copy()
        rhs = Q[s:, :s].copy()
        Qu_all[i] = rhs[:, 0]
        Quu_all[i] = Quu
        S = kK.T @ (Quu @ kK + 2.0 * rhs) + Q[:s, :s]
        for a in range(s):
            for b in range(s):
                V[a, b] = 0.5 * (S[a, b] + S[b, a])
        Vx[i] = V[1:, 0]
        Vxx[i] = V[1:, 1:]
    return -1


def _forward_pass(
    problem: TrajectoryProblem,
    X: np.ndarray,
    U: np.ndarray,
    k: np.ndarray,
    K: np.ndarray,
    alpha: float,
    u_min: np.ndarray | None,
    u_max: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray] | None:
    """Closed-loop rollout of ``u = U + alpha k + K (x - X)`` (eq. 12's update), by the
    problem's ``closed_loop_rollout`` where it has one (:class:`TrajectoryProblem`); ``None``
    if a state is not finite (checked once, after the rollout)."""
    feedforward = U + alpha * k
    compiled = getattr(problem, "closed_loop_rollout", None)
    if compiled is not None:
        X_new, U_new = compiled(X, feedforward, K, u_min, u_max)
        return (X_new, U_new) if np.isfinite(X_new).all() else None
    X_new, U_new = np.empty_like(X), np.empty_like(U)
    X_new[0] = X[0]
    x = X_new[0]
    for i in range(U.shape[0]):
        u = feedforward[i] + K[i] @ (x - X[i])
        if u_min is not None:
            u = np.clip(u, u_min, u_max)
        U_new[i] = u
        X_new[i + 1] = problem.step(i, x, u)
        x = X_new[i + 1]
    if not np.isfinite(X_new).all():
        return None
    return X_new, U_new


def _increase_regularization(reg: float, delta: float, o: DDPOptions) -> tuple[float, float]:
    delta = max(o.reg_factor, delta * o.reg_factor)
    return max(o.reg_min, reg * delta), delta


def _decrease_regularization(reg: float, delta: float, o: DDPOptions) -> tuple[float, float]:
    delta = min(1.0 / o.reg_factor, delta / o.reg_factor)
    reg *= delta
    return (reg if reg > o.reg_min else 0.0), delta


def _control_bounds(
    options: DDPOptions, nu: int
) -> tuple[np.ndarray, np.ndarray] | tuple[None, None]:
    if options.u_min is None and options.u_max is None:
        return None, None
    bounds = []
    for name, value, default in (
        ("u_min", options.u_min, -np.inf),
        ("u_max", options.u_max, np.inf),
    ):
        try:
            bounds.append(np.broadcast_to(default if value is None else value, (nu,)).copy())
        except ValueError as error:
            raise ValueError(
                f"options.{name} has shape {np.shape(value)}, expected ({nu},) = "
                "(problem.control_dim,) or a scalar"
            ) from error
    return bounds[0], bounds[1]


def solve(
    problem: TrajectoryProblem,
    x0: np.ndarray,
    U0: np.ndarray,
    options: DDPOptions | None = None,
) -> DDPResult:
    """Optimize the controls of ``problem`` from ``x0`` with DDP or iLQR.

    Parameters
    ----------
    problem : TrajectoryProblem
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
    ValueError
        For inputs of the wrong shape or with non-finite values, control limits that do not
        match ``problem.control_dim``, or a non-finite initial rollout or cost.

    Notes
    -----
    Stopping rules, checked after each backward pass while ``mu < 1e-5`` and without
    ``fixed_step``: ``max |k_ij| / (|U_ij| + 1) < tol_gradient`` (``"converged_gradient"``) or
    an expected full-step reduction below ``tol_expected_reduction * (1 + |cost|)``
    (``"converged_expected_reduction"``). A failed line search keeps the derivatives and
    retries the backward pass with a larger ``mu`` in the next iteration.
    """
    o = options if options is not None else DDPOptions()
    start = time.perf_counter()
    x0, U = validate_trajectory(problem, x0, U0)
    u_min, u_max = _control_bounds(o, problem.control_dim)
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

    n, nu, nx = problem.horizon, problem.control_dim, problem.state_dim
    second_order = o.method == "ddp"
    steps = (o.fixed_step,) if o.fixed_step is not None else o.line_search_steps
    k, K = np.zeros((n, nu)), np.zeros((n, nu, nx))
    Vx, Vxx, X_expansion = np.zeros((n + 1, nx)), np.zeros((n + 1, nx, nx)), X
    reg, delta = o.reg_init, 1.0
    expansion = None
    cost_history, log = [cost], []
    timings = {"derivatives": 0.0, "backward": 0.0, "forward": 0.0}
    status = DDPStatus.FIXED_STEP if o.fixed_step is not None else DDPStatus.MAX_ITERATIONS
    if o.verbose:
        print(f"{'iter':>4} {'cost':>14} {'expected':>10} {'actual':>10} {'step':>8} {'reg':>8}")

    for iteration in range(o.max_iterations):
        t0 = time.perf_counter()
        if expansion is None:
            derivatives = problem.derivatives(X, U, second_order)
            expansion = _expand(derivatives, nx, nu, n, second_order)
        t1 = time.perf_counter()
        lower, upper = (None, None) if u_min is None else (u_min - U, u_max - U)
        while (backward := _backward_pass(expansion, reg, lower, upper)) is None:
            reg, delta = _increase_regularization(reg, delta, o)
            if reg > o.reg_max:
                break
        t2 = time.perf_counter()
        timings["derivatives"] += t1 - t0
        timings["backward"] += t2 - t1
        if backward is None:
            status = DDPStatus.REGULARIZATION_EXCEEDED
            break
        k, K, dV1, dV2, Vx, Vxx = backward
        X_expansion = X
        gradient_norm = float(np.max(np.abs(k) / (np.abs(U) + 1.0)))
        expected = -(dV1 + dV2)

        converged = None
        if o.fixed_step is None and reg < _MAX_REGULARIZATION_AT_CONVERGENCE:
            if gradient_norm < o.tol_gradient:
                converged = DDPStatus.CONVERGED_GRADIENT
            elif expected < o.tol_expected_reduction * (1.0 + abs(cost)):
                converged = DDPStatus.CONVERGED_EXPECTED_REDUCTION

        accepted, alpha, actual = False, 0.0, 0.0
        if converged is None:
            for alpha in steps:
                expected = -(alpha * dV1 + alpha**2 * dV2)
                trial = _forward_pass(problem, X, U, k, K, alpha, u_min, u_max)
                trial_cost = np.inf if trial is None else float(problem.cost(*trial))
                if not np.isfinite(trial_cost):
                    actual = -np.inf
                    continue
                actual = cost - trial_cost
                ratio = actual / expected if expected > 0 else np.sign(actual)
                if o.fixed_step is not None or ratio > o.accept_ratio:
                    accepted = True
                    break
        t3 = time.perf_counter()
        timings["forward"] += t3 - t2

        entry = IterationLog(
            iteration=iteration,
            cost=trial_cost if accepted else cost,
            expected_reduction=expected,
            actual_reduction=actual,
            step=alpha,
            regularization=reg,
            gradient_norm=gradient_norm,
            accepted=accepted,
            time_derivatives=t1 - t0,
            time_backward=t2 - t1,
            time_forward=t3 - t2,
        )
        log.append(entry)
        if o.verbose:
            print(
                f"{iteration:4d} {entry.cost:14.6e} {expected:10.3e} {actual:10.3e} "
                f"{alpha:8.2e} {reg:8.1e}"
            )
        if o.callback is not None:
            o.callback(entry)

        if converged is not None:
            status = converged
            break
        if accepted:
            (X, U), cost = trial, trial_cost
            cost_history.append(cost)
            expansion = None
            reg, delta = _decrease_regularization(reg, delta, o)
        else:
            reg, delta = _increase_regularization(reg, delta, o)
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
