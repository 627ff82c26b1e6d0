"""Compiled forward dynamics of a serial chain of hinges, their analytic derivatives and RK4.

The MyBot arm (Table I) is a chain of 7 hinges. For such a chain this module evaluates, in
compiled loops (numba), at a state (q, qdot) under joint torques tau,

    qdd = M(q)^-1 (tau - C(q, qdot))                                                   (eq. 6)

and its exact derivatives d qdd / dq, d qdd / dqdot and d qdd / dtau = M^-1, and pushes them
through one classical RK4 step with tau held (eq. 15), batched over many states and spread
over the cores. :class:`optimizers.analytic_derivatives.AnalyticRK4Provider` builds the DDP's
F_x, F_u on it.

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
I^C_i = sum_{k >= i} I_k (composite-rigid-body algorithm); the solve is a Cholesky one.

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

RK4 with tau held (eqs. 6, 15)
------------------------------
With z = (q, qdot, tau), stage j evaluates f(q, qdot; tau) = [qdot, qdd] at
X_j = (q, qdot) + c_j k_{j-1} (c = 0, h/2, h/2, h; k_0 = 0), and with G_j = [d qdd/dq,
d qdd/dqdot, M^-1] (n x 3n) at X_j and K_j = d k_j / dz,

    K_j = [ [0, I, 0] + c_j K_{j-1}[qdd rows] ;  G_j + c_j G_j[:, :2n] K_{j-1} ],
    d (q, qdot)_{i+1} / dz = [I_2n, 0] + h/6 (K_1 + 2 K_2 + 2 K_3 + K_4),

the same tableau as MuJoCo's ``mj_RungeKutta``. Every stage state is also checked against the
joint ranges, where MuJoCo would add a limit force that this module does not model.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import mujoco
import numba
import numpy as np


@dataclass(frozen=True)
class ChainModel:
    """The parameters of a serial chain of hinges, one per body, as the kernels read them.

    Body i (0-based) is the child of body i - 1 (body -1 is the fixed world); its hinge sits at
    its origin. All arrays are float64 and C-contiguous.
    """

    body_pos: np.ndarray
    """(n, 3) origin of body i in its parent's frame."""
    body_rot: np.ndarray
    """(n, 3, 3) orientation of body i in its parent's frame at q_i = 0."""
    axis: np.ndarray
    """(n, 3) unit hinge axis in body i's frame."""
    mass: np.ndarray
    """(n,) body masses."""
    com: np.ndarray
    """(n, 3) centre of mass in the body frame."""
    inertia: np.ndarray
    """(n, 3, 3) rotational inertia about the centre of mass, body frame."""
    armature: np.ndarray
    """(n,) rotor inertia added to the diagonal of M."""
    gravity: np.ndarray
    """(3,) gravitational acceleration in the world frame."""

    @property
    def dof(self) -> int:
        return len(self.mass)

    @classmethod
    def from_mujoco(cls, model: mujoco.MjModel) -> ChainModel:
        """Read the chain from a MuJoCo model: ``body_pos``/``body_quat``, ``jnt_axis``,
        ``body_mass``, ``body_ipos``, ``body_inertia`` rotated by ``body_iquat``,
        ``dof_armature`` and ``opt.gravity``.

        Raises
        ------
        ValueError
            If the model is not a serial chain of bodies with one hinge each at the body
            origin (body b the child of body b - 1), with joint, dof and body order alike.
        """
        n = model.nbody - 1
        problems = []
        if model.njnt != n or model.nv != n or model.nq != n:
            problems.append(f"{model.njnt} joints, nq={model.nq}, nv={model.nv} for {n} bodies")
        else:
            for joint in range(n):
                body = int(model.jnt_bodyid[joint])
                name = model.joint(joint).name
                if model.jnt_type[joint] != mujoco.mjtJoint.mjJNT_HINGE:
                    problems.append(f"joint {name!r} is not a hinge")
                if body != joint + 1 or model.body_parentid[body] != joint:
                    problems.append(f"joint {name!r} is not joint {joint} of a serial chain")
                if np.any(model.jnt_pos[joint] != 0):
                    problems.append(f"joint {name!r} is not at its body's origin")
        if problems:
            raise ValueError(
                "ChainModel needs a serial chain of bodies with one hinge each at the body "
                "origin: " + "; ".join(problems)
            )
        bodies = slice(1, n + 1)
        inertia = np.empty((n, 3, 3))
        for i in range(n):
            principal = _rotation(model.body_iquat[i + 1])
            inertia[i] = principal @ np.diag(model.body_inertia[i + 1]) @ principal.T
        axes = model.jnt_axis / np.linalg.norm(model.jnt_axis, axis=1, keepdims=True)
        return cls(
            body_pos=np.ascontiguousarray(model.body_pos[bodies], dtype=float),
            body_rot=np.stack([_rotation(quat) for quat in model.body_quat[bodies]]),
            axis=np.ascontiguousarray(axes, dtype=float),
            mass=np.ascontiguousarray(model.body_mass[bodies], dtype=float),
            com=np.ascontiguousarray(model.body_ipos[bodies], dtype=float),
            inertia=inertia,
            armature=np.ascontiguousarray(model.dof_armature, dtype=float),
            gravity=np.array(model.opt.gravity, dtype=float),
        )

    def arrays(self) -> tuple[np.ndarray, ...]:
        """The parameters in the order the kernels take them."""
        return (
            self.body_pos,
            self.body_rot,
            self.axis,
            self.mass,
            self.com,
            self.inertia,
            self.armature,
            self.gravity,
        )


def forward_dynamics(
    chain: ChainModel, q: np.ndarray, qdot: np.ndarray, tau: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """qdd (n,) and G = [d qdd/dq, d qdd/dqdot, M^-1] (n, 3n) at one state (module docstring)."""
    n = chain.dof
    qdd, jacobian = np.empty(n), np.empty((n, 3 * n))
    _forward_dynamics(
        chain.arrays(),
        np.asarray(q, dtype=float),
        np.asarray(qdot, dtype=float),
        np.asarray(tau, dtype=float),
        True,
        _allocate_workspace(n),
        qdd,
        jacobian,
    )
    return qdd, jacobian


def rk4_step(
    chain: ChainModel,
    states: np.ndarray,
    timestep: float,
    lower: np.ndarray,
    upper: np.ndarray,
    derivatives: bool,
    threads: int = 1,
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """One RK4 step of (q, qdot) with tau held, for each of ``states`` (B, 3n) = [q, qdot, tau].

    Returns the reached (q, qdot) (B, 2n), their Jacobian d(q, qdot)_{i+1} / d(q, qdot, tau)
    (B, 2n, 3n) if ``derivatives`` (else None), and whether a stage state left
    [``lower``, ``upper``] (B,). With ``threads`` > 1 the states are split into that many
    contiguous slices run by numba's parallel layer, except in a process forked from one
    that may have used it: GNU OpenMP, numba's layer here, kills a forked child that uses it
    (``multiprocessing``'s default start method forks), so a child runs the slices in turn.
    """
    states = np.ascontiguousarray(states, dtype=float)
    count, n = len(states), chain.dof
    reached = np.empty((count, 2 * n))
    jacobian = np.empty((count, 2 * n, 3 * n) if derivatives else (0, 2 * n, 3 * n))
    outside = np.zeros(count, dtype=np.bool_)
    arguments = (
        chain.arrays(),
        states,
        float(timestep),
        np.ascontiguousarray(lower, dtype=float),
        np.ascontiguousarray(upper, dtype=float),
        derivatives,
        reached,
        jacobian,
        outside,
    )
    if threads > 1 and count > 1 and not _forked:
        _rk4_parallel(*arguments, min(threads, count))
    else:
        _rk4_range(*arguments, 0, count)
    return reached, (jacobian if derivatives else None), outside


_forked = False
"""Whether this process is a fork child (it then keeps off numba's OpenMP layer)."""


def _mark_forked() -> None:
    global _forked
    _forked = True


os.register_at_fork(after_in_child=_mark_forked)


def _rotation(quaternion: np.ndarray) -> np.ndarray:
    """Rotation matrix of a MuJoCo quaternion [w, x, y, z]."""
    matrix = np.empty(9)
    mujoco.mju_quat2Mat(matrix, np.asarray(quaternion, dtype=float))
    return matrix.reshape(3, 3)


# ---- compiled kernels -------------------------------------------------------------------------
#
# Spatial vectors live as rows of one (6n + 10, 6) array V and are passed by row index (no array
# views in the hot loops): rows [0, n) S_i, [n, 2n) v_i, [2n, 3n) a_i, [3n, 4n) I_i v_i,
# [4n, 5n) f_i, [5n, 6n) F_i, then the scratch rows below.

# The 8 scratch rows after them: a_0 = [0; -g], zero, u_j, b_j, two temporaries, the sums.


@numba.njit(cache=True)
def _allocate_workspace(n):
    V = np.zeros((6 * n + 8, 6))
    rot = np.empty((n, 3, 3))
    pos = np.empty((n, 3))
    first = np.empty((2 * n, 3))  # m c of body i, then of the composite i..n-1 (world)
    rotational = np.empty((2 * n, 3, 3))  # I_O of body i, then of the composite (world)
    composite_mass = np.empty(n)
    matrices = np.empty((5, n, n))  # M, L, M^-1, d tau / dq, d tau / dqdot
    frames = np.empty((4, 3, 3))
    return V, rot, pos, first, rotational, composite_mass, matrices, frames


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


@numba.njit(cache=True)
def _kinematics(
    body_pos, body_rot, axis, mass, com, inertia, q, V, rot, pos, first, rotational, frames
):
    """World frames R_i, p_i, motion subspaces S_i (rows 0..n-1 of V) and world inertias."""
    n = q.shape[0]
    parent, local, joint, tensor = frames[0], frames[1], frames[2], frames[3]
    for i in range(n):
        # R_i = R_{i-1} body_rot_i Rot(axis_i, q_i), p_i = p_{i-1} + R_{i-1} body_pos_i
        for r in range(3):
            for c in range(3):
                parent[r, c] = rot[i - 1, r, c] if i > 0 else (1.0 if r == c else 0.0)
        for r in range(3):
            pos[i, r] = (pos[i - 1, r] if i > 0 else 0.0) + (
                parent[r, 0] * body_pos[i, 0]
                + parent[r, 1] * body_pos[i, 1]
                + parent[r, 2] * body_pos[i, 2]
            )
            for c in range(3):
                local[r, c] = (
                    parent[r, 0] * body_rot[i, 0, c]
                    + parent[r, 1] * body_rot[i, 1, c]
                    + parent[r, 2] * body_rot[i, 2, c]
                )
        cq, sq = math.cos(q[i]), math.sin(q[i])
        ax, ay, az = axis[i, 0], axis[i, 1], axis[i, 2]
        # Rodrigues: Rot = cos 1 + sin [a]x + (1 - cos) a a^T
        joint[0, 0] = cq + (1 - cq) * ax * ax
        joint[0, 1] = -sq * az + (1 - cq) * ax * ay
        joint[0, 2] = sq * ay + (1 - cq) * ax * az
        joint[1, 0] = sq * az + (1 - cq) * ay * ax
        joint[1, 1] = cq + (1 - cq) * ay * ay
        joint[1, 2] = -sq * ax + (1 - cq) * ay * az
        joint[2, 0] = -sq * ay + (1 - cq) * az * ax
        joint[2, 1] = sq * ax + (1 - cq) * az * ay
        joint[2, 2] = cq + (1 - cq) * az * az
        for r in range(3):
            for c in range(3):
                rot[i, r, c] = (
                    local[r, 0] * joint[0, c]
                    + local[r, 1] * joint[1, c]
                    + local[r, 2] * joint[2, c]
                )
            # S_i = [z; p x z] with the world axis z = R_{i-1} body_rot_i axis_i
            V[i, r] = local[r, 0] * ax + local[r, 1] * ay + local[r, 2] * az
        px, py, pz = pos[i, 0], pos[i, 1], pos[i, 2]
        zx, zy, zz = V[i, 0], V[i, 1], V[i, 2]
        V[i, 3] = py * zz - pz * zy
        V[i, 4] = pz * zx - px * zz
        V[i, 5] = px * zy - py * zx
        # I_O = R I_c R^T + m (|c|^2 1 - c c^T) and h = m c about the world origin
        for r in range(3):
            first[i, r] = pos[i, r] + (  # the centre c for now, m c below
                rot[i, r, 0] * com[i, 0] + rot[i, r, 1] * com[i, 1] + rot[i, r, 2] * com[i, 2]
            )
            for c in range(3):
                tensor[r, c] = (
                    rot[i, r, 0] * inertia[i, 0, c]
                    + rot[i, r, 1] * inertia[i, 1, c]
                    + rot[i, r, 2] * inertia[i, 2, c]
                )
        cx, cy, cz = first[i, 0], first[i, 1], first[i, 2]
        squared = cx * cx + cy * cy + cz * cz
        for r in range(3):
            cr = first[i, r]
            for c in range(3):
                value = (
                    tensor[r, 0] * rot[i, c, 0]
                    + tensor[r, 1] * rot[i, c, 1]
                    + tensor[r, 2] * rot[i, c, 2]
                    - mass[i] * cr * first[i, c]
                )
                rotational[i, r, c] = value + (mass[i] * squared if r == c else 0.0)
        for r in range(3):
            first[i, r] *= mass[i]


@numba.njit(cache=True)
def _forward_dynamics(
    chain,
    q,
    qdot,
    tau,
    derivatives,
    workspace,
    qdd,
    jacobian,
):
    """qdd = M^-1 (tau - C) and, if ``derivatives``, G = [d qdd/dq, d qdd/dqdot, M^-1] into
    ``jacobian`` (n, 3n); ``chain`` is :meth:`ChainModel.arrays`, ``workspace`` from
    :func:`_allocate_workspace` (module docstring)."""
    body_pos, body_rot, axis, mass, com, inertia, armature, gravity = chain
    V, rot, pos, first, rotational, composite_mass, matrices, frames = workspace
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
    _kinematics(
        body_pos, body_rot, axis, mass, com, inertia, q, V, rot, pos, first, rotational, frames
    )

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
        qdd[i] = tau[i] - _pair(V, S + i, TOTAL + i)  # tau - C, solved below
        _inertia_add(composite_mass[i], first, rotational, n + i, V, S + i, 1.0, w)
        for j in range(i + 1):  # M_ij = S_j . (I^C_i S_i), j <= i
            M[i, j] = _pair(V, S + j, w)
            M[j, i] = M[i, j]
        M[i, i] += armature[i]

    # Cholesky M = L L^T and qdd = M^-1 (tau - C).
    for i in range(n):
        for j in range(i + 1):
            value = M[i, j]
            for k in range(j):
                value -= L[i, k] * L[j, k]
            L[i, j] = math.sqrt(value) if i == j else value / L[j, j]
    _cholesky_solve(L, qdd.reshape((1, n)))
    if not derivatives:
        return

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

    # M^-1 by the Cholesky factor (its rows solve M x = e_c, M^-1 being symmetric), then
    # G = [-M^-1 dtau/dq, -M^-1 dtau/dqdot, M^-1].
    for r in range(n):
        for c in range(n):
            minv[r, c] = 1.0 if r == c else 0.0
    _cholesky_solve(L, minv)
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


@numba.njit(cache=True)
def _cholesky_solve(L, X):
    """Each row x of X (m, n) becomes (L L^T)^-1 x, in place."""
    m, n = X.shape
    for row in range(m):
        for i in range(n):
            value = X[row, i]
            for k in range(i):
                value -= L[i, k] * X[row, k]
            X[row, i] = value / L[i, i]
        for i in range(n - 1, -1, -1):
            value = X[row, i]
            for k in range(i + 1, n):
                value -= L[k, i] * X[row, k]
            X[row, i] = value / L[i, i]


@numba.njit(cache=True, parallel=True)
def _rk4_parallel(
    chain,
    states,
    h,
    lower,
    upper,
    derivatives,
    reached,
    jacobian,
    outside,
    chunks,
):
    """:func:`_rk4_range` over ``chunks`` contiguous slices of ``states`` on numba's threads."""
    count = states.shape[0]
    for chunk in numba.prange(chunks):
        _rk4_range(
            chain,
            states,
            h,
            lower,
            upper,
            derivatives,
            reached,
            jacobian,
            outside,
            chunk * count // chunks,
            (chunk + 1) * count // chunks,
        )


@numba.njit(cache=True, nogil=True)
def _rk4_range(
    chain,
    states,
    h,
    lower,
    upper,
    derivatives,
    reached,
    jacobian,
    outside,
    start,
    stop,
):
    """:func:`rk4_step`'s loop over ``states[start:stop]``."""
    n = states.shape[1] // 3
    if start < stop:
        workspace = _allocate_workspace(n)
        qdd, G = np.empty(n), np.empty((n, 3 * n))
        stage_q, stage_v, k_q, k_v = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
        sum_q, sum_v = np.empty(n), np.empty(n)
        slope, new_slope = np.empty((2 * n, 3 * n)), np.empty((2 * n, 3 * n))
        slope_sum = np.empty((2 * n, 3 * n))
        for s in range(start, stop):
            q, qdot, tau = states[s, :n], states[s, n : 2 * n], states[s, 2 * n : 3 * n]
            k_q[:] = 0.0
            k_v[:] = 0.0
            sum_q[:] = 0.0
            sum_v[:] = 0.0
            slope[:] = 0.0
            slope_sum[:] = 0.0
            for stage in range(4):
                c = (0.0, 0.5, 0.5, 1.0)[stage] * h  # RK4 tableau, as MuJoCo's mj_RungeKutta
                weight = (1.0, 2.0, 2.0, 1.0)[stage]
                for r in range(n):
                    stage_q[r] = q[r] + c * k_q[r]
                    stage_v[r] = qdot[r] + c * k_v[r]
                    if stage_q[r] < lower[r] or stage_q[r] > upper[r]:
                        outside[s] = True
                _forward_dynamics(
                    chain,
                    stage_q,
                    stage_v,
                    tau,
                    derivatives,
                    workspace,
                    qdd,
                    G,
                )
                for r in range(n):
                    k_q[r] = stage_v[r]
                    k_v[r] = qdd[r]
                    sum_q[r] += weight * stage_v[r]
                    sum_v[r] += weight * qdd[r]
                if derivatives:
                    # K_j = [[0, I, 0] + c K_{j-1}[qdd rows]; G_j + c G_j[:, :2n] K_{j-1}]
                    for r in range(n):
                        for col in range(3 * n):
                            new_slope[r, col] = c * slope[n + r, col]
                        new_slope[r, n + r] += 1.0
                        for col in range(3 * n):
                            value = 0.0
                            if c != 0.0:
                                for k in range(2 * n):
                                    value += G[r, k] * slope[k, col]
                            new_slope[n + r, col] = G[r, col] + c * value
                    for r in range(2 * n):
                        for col in range(3 * n):
                            slope[r, col] = new_slope[r, col]
                            slope_sum[r, col] += weight * new_slope[r, col]
            for r in range(n):
                reached[s, r] = q[r] + h / 6.0 * sum_q[r]
                reached[s, n + r] = qdot[r] + h / 6.0 * sum_v[r]
            if derivatives:
                for r in range(2 * n):
                    for col in range(3 * n):
                        jacobian[s, r, col] = h / 6.0 * slope_sum[r, col]
                    jacobian[s, r, r] += 1.0
