"""The DDP / iLQR backward pass: value function and gains from the derivatives along (X, U).

From the boundary condition ``V_N = l_N`` (the paper's eq. 12) down to step 0, each step
expands the Bellman equation (eq. 8) to second order around the nominal trajectory,

    Q_x  = l_x  + f_x^T V_x+            Q_u  = l_u  + f_u^T V_x+
    Q_xx = l_xx + f_x^T V_xx+ f_x       Q_ux = l_ux + f_u^T V_xx+ f_x
    Q_uu = l_uu + f_u^T V_xx+ f_u

(the paper's Z of eq. 11; ``+`` marks step ``i + 1``; full DDP adds the tensor contractions
``V_x+ . f_xx``, ``V_x+ . f_ux``, ``V_x+ . f_uu``, iLQR leaves them out), computes the gains

    k = -(Q_uu + mu I)^-1 Q_u,     K = -(Q_uu + mu I)^-1 Q_ux

(Tassa, Erez and Todorov, "Synthesis and stabilization of complex behaviors through online
trajectory optimization", IROS 2012, eq. 10 with the control regularization ``mu`` of their
Sec. II-F, ``regType = 1``) and updates the value function with the unregularized ``Q_uu``
(their eq. 11; the paper's eq. 10 is the same update for ``mu = 0``):

    V_x  = Q_x  + K^T Q_uu k + K^T Q_u  + Q_ux^T k
    V_xx = Q_xx + K^T Q_uu K + K^T Q_ux + Q_ux^T K.

With control limits, ``k`` solves the box-constrained QP of ``Q`` (:func:`boxqp`) and the rows
of ``K`` of clamped controls are zero (Tassa, Mansard and Todorov, "Control-limited
differential dynamic programming", ICRA 2014).

The recursion runs compiled with numba (:func:`_sweep`, built from the small compiled steps
:func:`q_expansion`, the Cholesky factorization and substitution of
:mod:`mybot_env.linalg` (the project's one compiled linear algebra) and
:func:`update_value_function`), compiled once and cached beside this file: a numpy recursion
spends most of its time in per-step call overhead at these sizes (nx = 21, nu = 7).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numba
import numpy as np
from scipy.linalg import cho_solve

from mybot.optimizers.boxqp import boxqp
from mybot.optimizers.problem import Derivatives
from mybot_env.linalg import cholesky_factor, cholesky_solve


@dataclass
class Expansion:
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


def expand(d: Derivatives, nx: int, nu: int, n: int, second_order: bool) -> Expansion:
    """Check ``d``'s shapes and copy it into the :class:`Expansion` layout; the dynamics'
    second derivatives are kept only if ``second_order`` (full DDP) and not all ``None``.

    Raises
    ------
    ValueError
        If a field of ``d`` has the wrong shape (:meth:`Derivatives.check_shapes`).
    """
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
    return Expansion(**arrays, Fzz=Fzz)


class BackwardPass(NamedTuple):
    """Output of :func:`backward_pass`.

    The expected cost reduction of a step ``alpha`` is ``-(alpha dV1 + alpha**2 dV2)`` with
    ``dV1 = sum_i k_i' Q_u,i`` and ``dV2 = 0.5 sum_i k_i' Q_uu,i k_i`` (Tassa 2012, eq. 13).
    """

    k: np.ndarray  # (N, nu)
    K: np.ndarray  # (N, nu, nx)
    dV1: float
    dV2: float
    Vx: np.ndarray  # (N+1, nx)
    Vxx: np.ndarray  # (N+1, nx, nx)

    def expected_reduction(self, alpha: float) -> float:
        """``-(alpha dV1 + alpha**2 dV2)``: the quadratic model's cost decrease for ``alpha``."""
        return -(alpha * self.dV1 + alpha**2 * self.dV2)


def backward_pass(
    e: Expansion, reg: float, lower: np.ndarray | None, upper: np.ndarray | None
) -> BackwardPass | None:
    """Run the recursion of the module docstring with regularization ``reg``; return the gains,
    expected reduction and value function, or ``None`` if ``Q_uu + reg I`` is not positive
    definite (or the gains are not finite) at some step.

    ``lower``/``upper`` (N, nu) bound ``du = u - U``; ``None`` means unconstrained. ``Vx``,
    ``Vxx`` are the value function's gradient and Hessian at steps 0..N (step N: ``l_x``,
    ``l_xx`` of l_N).

    The recursion runs compiled (:func:`_sweep`); it hands a step back only where the box QP
    is needed (limits violated by the unconstrained gains, or ``Q_uu + reg I`` indefinite under
    limits), whose gains :func:`box_gains` supplies before the sweep resumes at that step.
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
        kK = box_gains(Quu_reg, Q[s:, :s], lower[stop], upper[stop], warm_start)
        if kK is None:
            return None
        gains[stop] = kK
        step, given = stop, True
    if not np.isfinite(gains).all():
        return None
    k, K = gains[:, :, 0], gains[:, :, 1:]
    dV1 = float(np.sum(k * Qu_all))
    dV2 = 0.5 * float(np.einsum("ni,nij,nj->", k, Quu_all, k))
    return BackwardPass(k, K, dV1, dV2, Vx, Vxx)


def box_gains(
    Quu: np.ndarray, rhs: np.ndarray, lower: np.ndarray, upper: np.ndarray, warm_start: np.ndarray
) -> np.ndarray | None:
    """``[k | K]`` under control limits (Tassa 2014): ``k`` minimizes
    ``0.5 k' Q_uu k + Q_u' k`` in the box by :func:`boxqp`, ``K = -Q_uu,ff^-1 Q_ux,f`` on the
    free controls f and zero rows for the clamped ones; ``None`` if the QP fails.

    ``Quu`` is the regularized ``Q_uu + mu I`` and ``rhs`` is ``[Q_u | Q_ux]``."""
    k, code, chol_free, free = boxqp(Quu, rhs[:, 0], lower, upper, warm_start)
    if code < 1:
        return None
    kK = np.zeros_like(rhs)
    kK[:, 0] = k
    if free.any():
        kK[free, 1:] = -cho_solve((chol_free, True), rhs[free, 1:], check_finite=False)
    return kK


_NO_ARRAY_2D = np.empty((0, 0))
_NO_ARRAY_3D = np.empty((0, 0, 0))


@numba.njit(cache=True)
def q_expansion(F, L, V, Fzz, i, Q):
    """``Q = L + F' V F`` (plus ``V_x . Fzz[i]`` when ``Fzz`` is not empty) in homogeneous
    coordinates (:class:`Expansion`), written into ``Q``: the paper's eq. (11)."""
    s = F.shape[0]
    nz = F.shape[1] - 1
    Q[:, :] = F.T @ (V @ F) + L
    if Fzz.shape[0] > 0:
        for a in range(s - 1):
            value_gradient = V[1 + a, 0]
            for p in range(nz):
                for r in range(nz):
                    Q[1 + p, 1 + r] += value_gradient * Fzz[i, a, p * nz + r]


@numba.njit(cache=True)
def update_value_function(Q, kK, V):
    """``V = sym(Q_zz + kK' (Q_uu kK + 2 [Q_u | Q_ux]))`` over ``z = (1, dx)``, in place: Tassa
    2012's eq. (11) (the module docstring's V_x, V_xx) with the unregularized ``Q_uu``."""
    s = V.shape[0]
    Quu = Q[s:, s:].copy()
    rhs = Q[s:, :s].copy()
    S = kK.T @ (Quu @ kK + 2.0 * rhs) + Q[:s, :s]
    for a in range(s):
        for b in range(s):
            V[a, b] = 0.5 * (S[a, b] + S[b, a])


@numba.njit(cache=True)
def _sweep(derivatives, lower, upper, reg, start, given, V, Q, gains, Qu_all, Quu_all, Vx, Vxx):
    """The recursion of the module docstring from step ``start`` down to 0, compiled.

    Per step: :func:`q_expansion`, the Cholesky factor of ``Q_uu + reg I`` (a failed one returns
    the step), the gains by substitution, and :func:`update_value_function`. ``derivatives`` is
    ``(fx, fu, lx, lxx, lu, luu, lux, Fzz)``. ``V`` holds V_{start+1} on entry and is updated
    in place, and each step's V_x,i and V_xx,i are copied to ``Vx[i]``, ``Vxx[i]``; ``given``
    means ``gains[start]`` is already set (the box QP's).

    Returns -1 when the sweep is done, or the step i whose gains the caller must supply: the
    factorization failed or (with non-empty ``lower``/``upper``) ``k`` left the box. ``Q`` then
    holds Q_i and ``V`` still V_{i+1}.
    """
    fx, fu, lx, lxx, lu, luu, lux, Fzz = derivatives
    nx, nu = fu.shape[1], fu.shape[2]
    s, m = 1 + nx, 1 + nx + nu
    chol = np.zeros((nu, nu))
    F, L = np.zeros((s, m)), np.zeros((m, m))  # F_i and L_i, assembled below
    F[0, 0] = 1.0
    for i in range(start, -1, -1):
        F[1:, 1:s], F[1:, s:] = fx[i], fu[i]
        L[1:s, 0], L[0, 1:s], L[s:, 0], L[0, s:] = lx[i], lx[i], lu[i], lu[i]
        L[1:s, 1:s], L[s:, s:], L[s:, 1:s], L[1:s, s:] = lxx[i], luu[i], lux[i], lux[i].T
        q_expansion(F, L, V, Fzz, i, Q)
        kK = gains[i]
        if not given:
            if not cholesky_factor(Q[s:, s:], reg, chol):  # Q_uu + mu I
                return i
            kK[:] = -Q[s:, :s]  # [k | K] = -(Q_uu + mu I)^-1 [Q_u | Q_ux] (Tassa 2012, eq. 10)
            cholesky_solve(chol, kK.T)
            if lower.shape[0] > 0:
                for a in range(nu):
                    if kK[a, 0] < lower[i, a] or kK[a, 0] > upper[i, a]:
                        return i
        given = False
        Qu_all[i] = Q[s:, 0]
        Quu_all[i] = Q[s:, s:]
        update_value_function(Q, kK, V)
        Vx[i] = V[1:, 0]
        Vxx[i] = V[1:, 1:]
    return -1
