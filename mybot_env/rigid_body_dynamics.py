"""Compiled forward dynamics of a serial chain of hinges and its analytic derivatives.

The MyBot arm (Table I) is a chain of 7 hinges (:mod:`mybot_env.chain`). For such a chain this
module evaluates, in compiled loops (numba), at a state (q, qdot) under joint torques tau,

    qdd = M(q)^-1 (tau - C(q, qdot) - D qdot)                                          (eq. 6)

and its exact derivatives d qdd / dq, d qdd / dqdot and d qdd / dtau = M^-1. D = diag(d) is
MuJoCo's joint damping (``dof_damping``; zero on the nominal arm), a passive force that MuJoCo's
RK4 integrates explicitly, as here; it adds D to d ID / dqdot.
:mod:`mybot_env.rk4` pushes them through the step's RK4 (eq. 15). The world frames come from
the chain's one forward-kinematics kernel, :func:`mybot_env.frames.body_frames`.

Spatial algebra in the world frame
----------------------------------
Featherstone's 6-d spatial vectors, all expressed in the world frame at its origin: motions
m = [w; v] (angular; linear velocity of the body point at the origin), forces f = [n; f], the
products m1 x m2 = [w1 x w2; w1 x v2 + v1 x w2], m x* f = [w x n + v x f; w x f] and the pairing
m . f = w . n + v . f. A body of mass m with centre of mass c and rotational inertia I_c about
it has the spatial inertia I w = [I_O w + h x v; m v + w x h] with h = m c and
I_O = I_c + m (|c|^2 1 - c c^T); sums of (m, h, I_O) are composite inertias. Joint i has the
motion subspace S_i = [z_i; p_i x z_i] (world axis z_i through the joint origin p_i).

Recursive Newton-Euler, with gravity as a base acceleration a_0 = [0; -g]:

    v_i = v_{i-1} + S_i qdot_i,   a_i = a_{i-1} + S_i qdd_i + (v_i x S_i) qdot_i,
    f_i = I_i a_i + v_i x* I_i v_i,   F_i = sum_{k >= i} f_k,   tau_i = S_i . F_i + arm_i qdd_i,

C(q, qdot) is this with qdd = 0, and M_ij = S_i . (I^C_{max(i,j)} S_{min(i,j)}) + arm_i delta_ij,
I^C_i = sum_{k >= i} I_k (composite-rigid-body algorithm); the solve is a Cholesky one
(:mod:`mybot_env.linalg`).

Derivatives
-----------
By the implicit-function theorem, d qdd / dy = -M^-1 d ID / dy at a = qdd for y = q, qdot, with
ID the inverse dynamics above. In the world frame a change of q_j rotates the subtree k >= j
about S_j: every world quantity X attached to it moves by dX = S_j x X (motions),
S_j x* X (forces) or S_j x* I - I S_j x (inertias), while v_{j-1}, a_{j-1} stay. With
u_j = S_j x v_{j-1} and b_j = S_j x a_{j-1}, for k >= j: d v_k / d q_j = S_j x (v_k - v_{j-1}),
d a_k / d q_j = S_j x (a_k - a_{j-1}) - u_j x (v_k - v_{j-1}) (the Jacobi identity folds the
velocity-product terms), d v_k / d qdot_j = S_j and d a_k / d qdot_j = S_j x v_k - 2 u_j, so
the product rule on f_k = I_k a_k + v_k x* I_k v_k gives

    d f_k / d q_j    = S_j x* f_k - I_k (b_j + u_j x (v_k - v_{j-1})) - u_j x* I_k v_k
                       - v_k x* I_k u_j,
    d f_k / d qdot_j = I_k (S_j x v_k - 2 u_j) + S_j x* I_k v_k + v_k x* I_k S_j,

and, since d S_i / d q_j = S_j x S_i for j <= i (zero for j > i) and (S_j x S_i) . F =
-S_i . (S_j x* F), d tau_i / d q_j = S_i . sum_{k >= i} (d f_k / d q_j - S_j x* f_k) for
j <= i and S_i . (S_j x* F_j + sum_{k >= j} (d f_k / d q_j - S_j x* f_k)) for j > i;
d tau_i / d qdot_j = S_i . sum_{k >= max(i, j)} d f_k / d qdot_j. O(n^2) work, about the cost
of Carpentier and Mansard's RNEA derivatives (RSS 2018), which compute the same quantities.
"""

from __future__ import annotations

from typing import NamedTuple

import numba
import numpy as np

from mybot_env.chain import ChainInertia, SerialChain
from mybot_env.frames import BodyFrames, allocate_body_frames, body_frames
from mybot_env.linalg import cholesky_factor, cholesky_solve


class DynamicsWorkspace(NamedTuple):
    """Scratch arrays of :func:`forward_dynamics_into` for a chain of n bodies (world frame).

    Spatial vectors live as rows of ``V`` and are passed by row index (no array views in the
    hot loops): rows [0, n) S_i, [n, 2n) v_i, [2n, 3n) a_i, [3n, 4n) I_i v_i, [4n, 5n) f_i,
    [5n, 6n) F_i, then 8 scratch rows: a_0 = [0; -g], zero, u_j, b_j, w, dv and the sums
    rq, rv of the derivative columns.
    """

    V: np.ndarray
    """(6n + 8, 6) spatial vectors."""
    frames: BodyFrames
    """World body frames and joint axes of q (:func:`mybot_env.frames.body_frames`)."""
    first: np.ndarray
    """(2n, 3) first moments h = m c about the world origin: body i, then the composite i..n-1."""
    rotational: np.ndarray
    """(2n, 3, 3) rotational inertias I_O about the world origin: body i, then the composite."""
    composite_mass: np.ndarray
    """(n,) masses of the composites i..n-1."""
    matrices: np.ndarray
    """(5, n, n) M, its Cholesky factor L, M^-1, d tau / dq and d tau / dqdot."""
    tensor: np.ndarray
    """(3, 3) R_i I_c,i, scratch."""


@numba.njit(cache=True)
def allocate_workspace(n: int) -> DynamicsWorkspace:
    """A :class:`DynamicsWorkspace` for a chain of n bodies (callable in compiled code)."""
    return DynamicsWorkspace(
        np.zeros((6 * n + 8, 6)),
        allocate_body_frames(n),
        np.empty((2 * n, 3)),
        np.empty((2 * n, 3, 3)),
        np.empty(n),
        np.empty((5, n, n)),
        np.empty((3, 3)),
    )


def forward_dynamics(
    chain: SerialChain, q: np.ndarray, qdot: np.ndarray, tau: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """qdd (n,) and G = [d qdd/dq, d qdd/dqdot, M^-1] (n, 3n) at one state (eq. 6 and the
    module docstring).

    Raises
    ------
    ValueError
        If a shape is not (n,) or M(q) is not positive definite.
    """
    n = chain.dof
    arrays = [np.ascontiguousarray(value, dtype=float) for value in (q, qdot, tau)]
    for name, value in zip(("q", "qdot", "tau"), arrays, strict=True):
        if value.shape != (n,):
            raise ValueError(f"{name} has shape {value.shape}, expected ({n},)")
    qdd, jacobian = np.empty(n), np.empty((n, 3 * n))
    if not forward_dynamics_into(chain, *arrays, True, allocate_workspace(n), qdd, jacobian):
        raise ValueError(
            f"the mass matrix M(q) at q={arrays[0].tolist()} is not positive definite: "
            "check the chain's masses, inertias and armature"
        )
    return qdd, jacobian


@numba.njit(cache=True)
def _world_inertias(inertia: ChainInertia, workspace: DynamicsWorkspace) -> None:
    """Motion subspaces S_i = [z_i; p_i x z_i] (rows 0..n-1 of V) and the world inertias
    I_O = R I_c R^T + m (|c|^2 1 - c c^T), h = m c of the bodies, from ``workspace.frames``."""
    V, first, rotational, tensor = (
        workspace.V,
        workspace.first,
        workspace.rotational,
        workspace.tensor,
    )
    pos, rot, axes = workspace.frames.xpos, workspace.frames.xmat, workspace.frames.xaxis
    mass, com, body_inertia = inertia.mass, inertia.com, inertia.inertia
    for i in range(pos.shape[0]):
        R = rot[i]
        rows = ((R[0], R[1], R[2]), (R[3], R[4], R[5]), (R[6], R[7], R[8]))
        px, py, pz = pos[i, 0], pos[i, 1], pos[i, 2]
        zx, zy, zz = axes[i, 0], axes[i, 1], axes[i, 2]
        V[i, 0], V[i, 1], V[i, 2] = zx, zy, zz
        V[i, 3] = py * zz - pz * zy
        V[i, 4] = pz * zx - px * zz
        V[i, 5] = px * zy - py * zx
        c0, c1, c2 = com[i, 0], com[i, 1], com[i, 2]
        J = body_inertia[i]
        for r in range(3):
            row = rows[r]
            first[i, r] = pos[i, r] + (  # the centre c for now, m c below
                row[0] * c0 + row[1] * c1 + row[2] * c2
            )
            for c in range(3):
                tensor[r, c] = row[0] * J[0, c] + row[1] * J[1, c] + row[2] * J[2, c]
        m = mass[i]
        cx, cy, cz = first[i, 0], first[i, 1], first[i, 2]
        centre = (cx, cy, cz)
        squared = cx * cx + cy * cy + cz * cz
        for r in range(3):
            cr = centre[r]
            t0, t1, t2 = tensor[r, 0], tensor[r, 1], tensor[r, 2]
            for c in range(3):
                other = rows[c]
                value = t0 * other[0] + t1 * other[1] + t2 * other[2] - m * cr * centre[c]
                rotational[i, r, c] = value + (m * squared if r == c else 0.0)
        for r in range(3):
            first[i, r] *= mass[i]


@numba.njit(cache=True)
def forward_dynamics_into(
    chain: SerialChain,
    q: np.ndarray,
    qdot: np.ndarray,
    tau: np.ndarray,
    derivatives: bool,
    workspace: DynamicsWorkspace,
    qdd: np.ndarray,
    jacobian: np.ndarray,
) -> bool:
    """qdd = M^-1 (tau - C - D qdot) (eq. 6) into ``qdd`` (n,) and, if ``derivatives``,
    G = [d qdd/dq, d qdd/dqdot, M^-1] into ``jacobian`` (n, 3n) (module docstring), with
    ``workspace`` from :func:`allocate_workspace`. Returns False, with NaN in the outputs,
    where M is not positive definite (inertias that are not physical)."""
    mass, armature, gravity = chain.inertia.mass, chain.inertia.armature, chain.inertia.gravity
    damping = chain.inertia.damping
    V, first, rotational = workspace.V, workspace.first, workspace.rotational
    composite_mass, matrices = workspace.composite_mass, workspace.matrices
    n = q.shape[0]
    S, VEL, ACC, MOM, FORCE, TOTAL = 0, n, 2 * n, 3 * n, 4 * n, 5 * n
    base, zero, u, b, w, dv, rq, rv = (
        6 * n,
        6 * n + 1,
        6 * n + 2,
        6 * n + 3,
        6 * n + 4,
        6 * n + 5,
        6 * n + 6,
        6 * n + 7,
    )
    M, L, minv, dtau_dq, dtau_dv = matrices[0], matrices[1], matrices[2], matrices[3], matrices[4]
    body_frames(chain.geometry, q, workspace.frames)
    _world_inertias(chain.inertia, workspace)

    # Velocities and bias accelerations (qdd = 0), gravity as a_0 = [0; -g].
    for r in range(3):
        V[base, r] = 0.0
        V[base, 3 + r] = -gravity[r]
        V[zero, r] = 0.0
        V[zero, 3 + r] = 0.0
    for i in range(n):
        previous_vel = VEL + i - 1 if i > 0 else zero
        previous_acc = ACC + i - 1 if i > 0 else base
        for r in range(6):
            V[VEL + i, r] = V[previous_vel, r] + V[S + i, r] * qdot[i]
        _motion_cross(V, VEL + i, S + i, w)
        for r in range(6):
            V[ACC + i, r] = V[previous_acc, r] + V[w, r] * qdot[i]

    # Bias forces f_i = I_i a_i + v_i x* I_i v_i, C_i = S_i . F_i, composite inertias and M.
    for i in range(n):
        for r in range(6):
            V[MOM + i, r] = 0.0
            V[FORCE + i, r] = 0.0
        _inertia_add(mass[i], first, rotational, i, V, VEL + i, 1.0, MOM + i)
        _inertia_add(mass[i], first, rotational, i, V, ACC + i, 1.0, FORCE + i)
        _force_cross_add(V, VEL + i, MOM + i, 1.0, FORCE + i)
    for i in range(n - 1, -1, -1):
        last = i == n - 1
        composite_mass[i] = mass[i] + (0.0 if last else composite_mass[i + 1])
        for r in range(3):
            first[n + i, r] = first[i, r] + (0.0 if last else first[n + i + 1, r])
            for c in range(3):
                rotational[n + i, r, c] = rotational[i, r, c] + (
                    0.0 if last else rotational[n + i + 1, r, c]
                )
        for r in range(6):
            V[TOTAL + i, r] = V[FORCE + i, r] + (0.0 if last else V[TOTAL + i + 1, r])
            V[w, r] = 0.0
        qdd[i] = tau[i] - _pair(V, S + i, TOTAL + i) - damping[i] * qdot[i]  # tau - C - D qdot
        _inertia_add(composite_mass[i], first, rotational, n + i, V, S + i, 1.0, w)
        for j in range(i + 1):  # M_ij = S_j . (I^C_i S_i), j <= i
            M[i, j] = _pair(V, S + j, w)
            M[j, i] = M[i, j]
        M[i, i] += armature[i]

    # Cholesky M = L L^T and qdd = M^-1 (tau - C - D qdot).
    if not cholesky_factor(M, 0.0, L):
        qdd[:] = np.nan
        jacobian[:] = np.nan
        return False
    cholesky_solve(L, qdd.reshape((1, n)))
    if not derivatives:
        return True

    # Accelerations a_i = a_i^bias + sum_{k <= i} S_k qdd_k and the forces at a = qdd.
    for r in range(6):
        running = 0.0
        for i in range(n):
            running += V[S + i, r] * qdd[i]
            V[ACC + i, r] += running
    for i in range(n - 1, -1, -1):
        for r in range(6):
            V[FORCE + i, r] = 0.0
        _inertia_add(mass[i], first, rotational, i, V, ACC + i, 1.0, FORCE + i)
        _force_cross_add(V, VEL + i, MOM + i, 1.0, FORCE + i)
        for r in range(6):
            V[TOTAL + i, r] = V[FORCE + i, r] + (0.0 if i == n - 1 else V[TOTAL + i + 1, r])

    # d tau / dq and d tau / dqdot, column j at a time (module docstring).
    for j in range(n):
        previous_vel = VEL + j - 1 if j > 0 else zero
        previous_acc = ACC + j - 1 if j > 0 else base
        _motion_cross(V, S + j, previous_vel, u)
        _motion_cross(V, S + j, previous_acc, b)
        for r in range(6):
            V[rq, r] = 0.0
            V[rv, r] = 0.0
        for k in range(n - 1, j - 1, -1):
            # d f_k/d q_j - S_j x* f_k = -I_k (b + u x (v_k - v_{j-1})) - u x* I_k v_k
            #                            - v_k x* I_k u
            for r in range(6):
                V[dv, r] = V[VEL + k, r] - V[previous_vel, r]
            _motion_cross(V, u, dv, w)
            for r in range(6):
                V[w, r] += V[b, r]
            _inertia_add(mass[k], first, rotational, k, V, w, -1.0, rq)
            _force_cross_add(V, u, MOM + k, -1.0, rq)
            for r in range(6):
                V[w, r] = 0.0
            _inertia_add(mass[k], first, rotational, k, V, u, 1.0, w)
            _force_cross_add(V, VEL + k, w, -1.0, rq)
            # d f_k / d qdot_j = I_k (S_j x v_k - 2 u) + S_j x* I_k v_k + v_k x* I_k S_j
            _motion_cross(V, S + j, VEL + k, w)
            for r in range(6):
                V[w, r] -= 2.0 * V[u, r]
            _inertia_add(mass[k], first, rotational, k, V, w, 1.0, rv)
            _force_cross_add(V, S + j, MOM + k, 1.0, rv)
            for r in range(6):
                V[w, r] = 0.0
            _inertia_add(mass[k], first, rotational, k, V, S + j, 1.0, w)
            _force_cross_add(V, VEL + k, w, 1.0, rv)
            dtau_dq[k, j] = _pair(V, S + k, rq)
            dtau_dv[k, j] = _pair(V, S + k, rv)
        _force_cross_add(V, S + j, TOTAL + j, 1.0, rq)  # S_j x* F_j + sum_{k >= j} (...)
        for i in range(j):
            dtau_dq[i, j] = _pair(V, S + i, rq)
            dtau_dv[i, j] = _pair(V, S + i, rv)
        dtau_dv[j, j] += damping[j]  # the damping force -d_j qdot_j

    # M^-1 by the Cholesky factor (its rows solve M x = e_c, M^-1 being symmetric), then
    # G = [-M^-1 dtau/dq, -M^-1 dtau/dqdot, M^-1].
    for r in range(n):
        for c in range(n):
            minv[r, c] = 1.0 if r == c else 0.0
    cholesky_solve(L, minv)
    for r in range(n):
        for c in range(n):
            sum_q = 0.0
            sum_v = 0.0
            for k in range(n):
                sum_q += minv[r, k] * dtau_dq[k, c]
                sum_v += minv[r, k] * dtau_dv[k, c]
            jacobian[r, c] = -sum_q
            jacobian[r, n + c] = -sum_v
            jacobian[r, 2 * n + c] = minv[r, c]
    return True


@numba.njit(cache=True)
def _motion_cross(V, a, b, out):
    """V[out] = V[a] x V[b] (motions; out differs from a and b)."""
    V[out, 0] = V[a, 1] * V[b, 2] - V[a, 2] * V[b, 1]
    V[out, 1] = V[a, 2] * V[b, 0] - V[a, 0] * V[b, 2]
    V[out, 2] = V[a, 0] * V[b, 1] - V[a, 1] * V[b, 0]
    V[out, 3] = V[a, 1] * V[b, 5] - V[a, 2] * V[b, 4] + V[a, 4] * V[b, 2] - V[a, 5] * V[b, 1]
    V[out, 4] = V[a, 2] * V[b, 3] - V[a, 0] * V[b, 5] + V[a, 5] * V[b, 0] - V[a, 3] * V[b, 2]
    V[out, 5] = V[a, 0] * V[b, 4] - V[a, 1] * V[b, 3] + V[a, 3] * V[b, 1] - V[a, 4] * V[b, 0]


@numba.njit(cache=True)
def _force_cross_add(V, a, f, scale, out):
    """V[out] += scale (V[a] x* V[f]) of a motion and a force."""
    a0, a1, a2, a3, a4, a5 = V[a, 0], V[a, 1], V[a, 2], V[a, 3], V[a, 4], V[a, 5]
    f0, f1, f2, f3, f4, f5 = V[f, 0], V[f, 1], V[f, 2], V[f, 3], V[f, 4], V[f, 5]
    V[out, 0] += scale * (a1 * f2 - a2 * f1 + a4 * f5 - a5 * f4)
    V[out, 1] += scale * (a2 * f0 - a0 * f2 + a5 * f3 - a3 * f5)
    V[out, 2] += scale * (a0 * f1 - a1 * f0 + a3 * f4 - a4 * f3)
    V[out, 3] += scale * (a1 * f5 - a2 * f4)
    V[out, 4] += scale * (a2 * f3 - a0 * f5)
    V[out, 5] += scale * (a0 * f4 - a1 * f3)


@numba.njit(cache=True)
def _inertia_add(mass, first, rotational, body, V, w, scale, out):
    """V[out] += scale (I V[w]), I = (mass, first[body], rotational[body]):
    I w = [I_O w_ang + h x w_lin; m w_lin + w_ang x h] with h = m c."""
    w0, w1, w2, w3, w4, w5 = V[w, 0], V[w, 1], V[w, 2], V[w, 3], V[w, 4], V[w, 5]
    h0, h1, h2 = first[body, 0], first[body, 1], first[body, 2]
    Io = rotational[body]
    V[out, 0] += scale * (Io[0, 0] * w0 + Io[0, 1] * w1 + Io[0, 2] * w2 + h1 * w5 - h2 * w4)
    V[out, 1] += scale * (Io[1, 0] * w0 + Io[1, 1] * w1 + Io[1, 2] * w2 + h2 * w3 - h0 * w5)
    V[out, 2] += scale * (Io[2, 0] * w0 + Io[2, 1] * w1 + Io[2, 2] * w2 + h0 * w4 - h1 * w3)
    V[out, 3] += scale * (mass * w3 + w1 * h2 - w2 * h1)
    V[out, 4] += scale * (mass * w4 + w2 * h0 - w0 * h2)
    V[out, 5] += scale * (mass * w5 + w0 * h1 - w1 * h0)


@numba.njit(cache=True)
def _pair(V, a, f):
    """V[a] . V[f] of a motion and a force."""
    return (
        V[a, 0] * V[f, 0]
        + V[a, 1] * V[f, 1]
        + V[a, 2] * V[f, 2]
        + V[a, 3] * V[f, 3]
        + V[a, 4] * V[f, 4]
        + V[a, 5] * V[f, 5]
    )
