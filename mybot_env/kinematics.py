"""End-effector kinematics: pose, geometric Jacobian (eq. 1) and their derivatives.

Pose convention
---------------
A pose is p = [x, y, z, psi, theta, phi] in the base frame {0} (at joint 1), metres and radians.
The orientation is Z-Y-X (yaw-pitch-roll) Euler angles:

    R = Rz(psi) @ Ry(theta) @ Rx(phi),   psi, phi in (-pi, pi],  theta in [-pi/2, pi/2].

The paper does not state its convention; this one gives p = 0 orientation for the zero posture
and is singular only at theta = +-pi/2 (the hand horizontal along x), away from the paper's task.

The pose velocity is pdot = [v, omega] = J(q) qdot (eq. 1), with omega the angular velocity in
the base frame (not the Euler-angle rates).

Trajectories
------------
:meth:`ArmKinematics.trajectory` and :meth:`ArmKinematics.trajectory_derivatives` (the cost's and
the DDP's hot path, N + 1 = 201 states per call) run compiled loops (numba) over the states:
MuJoCo's own forward kinematics of the serial hinge chain, repeated operation for operation, then
eq. (1) and its derivatives. About 0.15 and 0.3 ms per call here, against 5 and 7 ms for a
Python loop of ``mj_kinematics`` / ``mj_jacSite`` calls. The loops are compiled at first use
and cached beside this file (a few seconds once per machine).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numba
import numpy as np

from mybot_env.model import END_EFFECTOR_SITE

_MINVAL = mujoco.mjMINVAL
"""MuJoCo's ``mjMINVAL``, the threshold of ``mju_normalize4``."""


def euler_to_rotation(angles: np.ndarray) -> np.ndarray:
    """Rotation matrix R = Rz(psi) Ry(theta) Rx(phi) of ``angles = [psi, theta, phi]``."""
    psi, theta, phi = angles
    cz, sz = np.cos(psi), np.sin(psi)
    cy, sy = np.cos(theta), np.sin(theta)
    cx, sx = np.cos(phi), np.sin(phi)
    return np.array(
        [
            [cz * cy, cz * sy * sx - sz * cx, cz * sy * cx + sz * sx],
            [sz * cy, sz * sy * sx + cz * cx, sz * sy * cx - cz * sx],
            [-sy, cy * sx, cy * cx],
        ]
    )


def rotation_to_euler(rotation: np.ndarray) -> np.ndarray:
    """Z-Y-X Euler angles [psi, theta, phi] of a rotation matrix (inverts ``euler_to_rotation``).

    ``rotation`` (3, 3) gives (3,); a stack (..., 3, 3) gives (..., 3).
    """
    if rotation.ndim == 2:  # the environment's hot path: one compiled call, one arctan2
        # numpy's own arctan2 (numba's differs in the last bit) and libm's hypot (numpy's and
        # numba's alike), so that both paths agree to the last bit
        arguments = _euler_arguments(rotation)
        return np.arctan2(arguments[0], arguments[1])
    psi = np.arctan2(rotation[..., 1, 0], rotation[..., 0, 0])
    theta = np.arctan2(-rotation[..., 2, 0], np.hypot(rotation[..., 0, 0], rotation[..., 1, 0]))
    phi = np.arctan2(rotation[..., 2, 1], rotation[..., 2, 2])
    angles = np.array([psi, theta, phi])
    return angles if angles.ndim == 1 else np.moveaxis(angles, 0, -1)


@numba.njit(cache=True)
def _euler_arguments(rotation):
    """The rows y, x (2, 3) of arctan2 for [psi, theta, phi] of one rotation matrix (3, 3)."""
    r00, r10 = rotation[0, 0], rotation[1, 0]
    arguments = np.empty((2, 3))
    arguments[0, 0], arguments[0, 1], arguments[0, 2] = r10, -rotation[2, 0], rotation[2, 1]
    arguments[1, 0], arguments[1, 1] = r00, np.hypot(r00, r10)
    arguments[1, 2] = rotation[2, 2]
    return arguments


def euler_rate_matrix(angles: np.ndarray) -> np.ndarray:
    """Matrix E with omega = E @ [psi_dot, theta_dot, phi_dot] for Z-Y-X angles.

    Its columns are the base-frame axes of the three elementary rotations: z, Rz(psi) y and
    Rz(psi) Ry(theta) x. det E = cos(theta), singular at theta = +-pi/2.
    """
    psi, theta, _ = angles
    cz, sz = np.cos(psi), np.sin(psi)
    cy, sy = np.cos(theta), np.sin(theta)
    return np.array([[0.0, -sz, cz * cy], [0.0, cz, sz * cy], [1.0, 0.0, -sy]])


def rotation_error(target: np.ndarray, current: np.ndarray) -> np.ndarray:
    """Rotation vector (axis * angle, base frame) that turns ``current`` into ``target``."""
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, (target @ current.T).ravel())
    error = np.empty(3)
    mujoco.mju_quat2Vel(error, quat, 1.0)
    return error


class ArmKinematics:
    """End-effector kinematics of a MuJoCo arm model, on a private ``MjData``.

    Every method takes joint positions ``q`` (nq,) and leaves the caller's data untouched. The
    single-configuration methods run MuJoCo (``mj_kinematics``, ``mj_comPos``, ``mj_jacSite``);
    :meth:`trajectory` and :meth:`trajectory_derivatives` run the same forward kinematics for all
    T configurations in one compiled loop (:class:`_SerialChain`), with MuJoCo's operation order,
    so their site positions and orientations are MuJoCo's bit for bit (tested); their Jacobians
    J = [z_i x (p_e - p_i); z_i] equal ``mj_jacSite``'s to round-off.

    Raises
    ------
    ValueError
        If the model is not a serial chain of bodies with one hinge each at the body origin and
        the site on the last body (the arm's structure, which the batched kinematics assume).
    """

    def __init__(self, model: mujoco.MjModel, site: str = END_EFFECTOR_SITE) -> None:
        self.model = model
        self.data = mujoco.MjData(model)
        self.site_id = model.site(site).id
        self._jacp = np.zeros((3, model.nv))
        self._jacr = np.zeros((3, model.nv))
        self._chain = _SerialChain(model, self.site_id)

    def _update(self, q: np.ndarray) -> None:
        self.data.qpos[:] = q
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_comPos(self.model, self.data)

    def _site_jacobian(self) -> np.ndarray:
        mujoco.mj_jacSite(self.model, self.data, self._jacp, self._jacr, self.site_id)
        return np.vstack([self._jacp, self._jacr])

    def site_frame(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Position (3,) and rotation matrix (3, 3) of the end-effector site."""
        self._update(q)
        return (
            self.data.site_xpos[self.site_id].copy(),
            self.data.site_xmat[self.site_id].reshape(3, 3).copy(),
        )

    def pose(self, q: np.ndarray) -> np.ndarray:
        """End-effector pose p = [x, y, z, psi, theta, phi] (module docstring)."""
        position, rotation = self.site_frame(q)
        return np.concatenate([position, rotation_to_euler(rotation)])

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """Geometric Jacobian J (6, nv) of eq. (1): [v; omega] = J qdot, base frame."""
        self._update(q)
        return self._site_jacobian()

    def pose_velocity(self, q: np.ndarray, qdot: np.ndarray) -> np.ndarray:
        """End-effector velocity pdot = [v, omega] = J(q) qdot (eq. 1)."""
        return self.jacobian(q) @ qdot

    def pose_and_velocity(self, q: np.ndarray, qdot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pose and pose velocity with one kinematics pass (the environment's hot path)."""
        self._update(q)
        rotation = self.data.site_xmat[self.site_id].reshape(3, 3)
        pose = np.concatenate([self.data.site_xpos[self.site_id], rotation_to_euler(rotation)])
        return pose, self._site_jacobian() @ qdot

    def trajectory(
        self, positions: np.ndarray, velocities: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Poses (T, 6) and pose velocities (T, 6) along joint positions and velocities (T, nv).

        Vectorized over the T states: the site frame of :meth:`_SerialChain.frames` and
        pdot = sum_i qd_i [z_i x (p_e - p_i); z_i] (eq. 1 for a chain of hinges, joint axes z_i
        through the anchors p_i, p_e the end effector).
        """
        frames = self._chain.frames(positions)
        pose = _pose(frames)
        pose_velocity = np.empty((len(pose), 6))
        _jacobian_columns(velocities, frames, pose[:, 3:], pose_velocity)
        return pose, pose_velocity

    def trajectory_derivatives(
        self, positions: np.ndarray, velocities: np.ndarray
    ) -> dict[str, np.ndarray]:
        """Poses, pose velocities and their Jacobians along a trajectory of T states.

        Returns a dict of arrays with a leading axis T:

        - ``pose`` (T, 6), ``pose_velocity`` (T, 6), as :meth:`trajectory`;
        - ``d_pose_dq`` (T, 6, nv): [Jv; E^-1 Jw], the Euler rows through the inverse of
          ``euler_rate_matrix`` E;
        - ``jacobian`` (T, 6, nv): J = d pdot / d qdot, columns [Jv_i; z_i] with
          Jv_i = z_i x (p_e - p_i);
        - ``d_velocity_dq`` (T, 6, nv): d(J(q) qdot)/dq, analytic for a serial chain of hinges.
          Joint k rotates the axes z_i and lever arms p_e - p_i of the joints i > k rigidly
          about z_k (d Jv_i / dq_k = z_k x Jv_i, d z_i / dq_k = z_k x z_i) and moves p_e by
          Jv_k (d Jv_i / dq_k = z_i x Jv_k for i <= k), so

            d v / dq_k     = z_k x sum_{i>k} qd_i Jv_i + (sum_{i<=k} qd_i z_i) x Jv_k,
            d omega / dq_k = z_k x sum_{i>k} qd_i z_i.
        """
        frames = self._chain.frames(positions)
        pose = _pose(frames)
        count, n = len(pose), self.model.nv
        pose_velocity = np.empty((count, 6))
        jacobians = {name: np.empty((count, 6, n)) for name in _JACOBIANS}
        _jacobian_columns(velocities, frames, pose[:, 3:], pose_velocity, *jacobians.values())
        return {"pose": pose, "pose_velocity": pose_velocity} | jacobians


@dataclass(frozen=True)
class _Frames:
    """Batched kinematics of T configurations (see :meth:`_SerialChain.frames`)."""

    site_position: np.ndarray  # (T, 3)
    site_rotation: np.ndarray  # (T, 3, 3)
    axes: np.ndarray  # (n, T, 3): joint axes z_i, world frame
    anchors: np.ndarray  # (n, T, 3): joint anchors p_i, world frame


class _SerialChain:
    """MuJoCo's ``mj_kinematics`` for a serial chain of hinges, for many configurations at once.

    Body b = 1..n hangs from body b - 1 at (``body_pos``, ``body_quat``) and turns about its hinge
    (``jnt_axis``, at the body origin) by q_b - ``qpos0``. With unit quaternions x_b, the pre-joint
    orientation is y_b = x_{b-1} * body_quat_b and

        z_b = rot(y_b) jnt_axis_b,   x_b = normalize(y_b * [cos(q/2), sin(q/2) jnt_axis_b]),
        p_b = R(x_{b-1}) body_pos_b + p_{b-1},   site: R(x_n) site_pos + p_n, R(x_n * site_quat),

    compiled (:func:`_chain_frames`) and written as MuJoCo 4.0's engine computes each step
    (``mju_mulQuat``, ``mju_rotVecQuat``, ``mju_normalize4``, ``mju_quat2Mat``,
    ``mju_mulMatVec3``, in the same operation order), so the results are MuJoCo's to the last
    bit. Compiled once per machine and cached beside this file (a few seconds at first use).
    """

    def __init__(self, model: mujoco.MjModel, site_id: int) -> None:
        n = model.njnt
        hinge = mujoco.mjtJoint.mjJNT_HINGE
        serial = (
            model.nbody == n + 1
            and model.nq == model.nv == n
            and np.array_equal(model.body_parentid[1:], np.arange(n))
            and np.array_equal(model.jnt_bodyid, np.arange(1, n + 1))
            and np.array_equal(model.jnt_qposadr, np.arange(n))
            and np.all(model.jnt_type == hinge)
            and not np.any(model.jnt_pos)
            and np.all(model.body_mocapid == -1)
            and model.site_bodyid[site_id] == n
        )
        if not serial:
            raise ValueError(
                "ArmKinematics needs a serial chain of bodies with one hinge each at the body "
                "origin (body b's parent is b - 1) and the site on the last body"
            )
        self.model, self.site_id = model, site_id

    def frames(self, positions: np.ndarray) -> _Frames:
        """Site frame, joint axes and anchors of joint positions ``positions`` (T, n), from the
        model's current parameters."""
        positions = np.ascontiguousarray(positions, dtype=float)
        count, n = positions.shape
        m, site = self.model, self.site_id
        outputs = (
            np.empty((count, 3)),
            np.empty((count, 3, 3)),
            np.empty((n, count, 3)),
            np.empty((n, count, 3)),
        )
        _chain_frames(
            positions,
            m.qpos0,
            m.body_pos[1:],
            m.body_quat[1:],
            m.jnt_axis,
            m.site_pos[site],
            m.site_quat[site],
            *outputs,
        )
        return _Frames(*outputs)


@numba.njit(cache=True)
def _chain_frames(
    positions,
    qpos0,
    body_pos,
    body_quat,
    axis,
    site_pos,
    site_quat,
    site_xpos,
    site_xmat,
    xaxis,
    xanchor,
):
    """The loops of :class:`_SerialChain`, filling the last four (output) arrays."""
    count, n = positions.shape
    quat, pre, local = np.empty(4), np.empty(4), np.empty(4)
    xmat, xpos, offset = np.empty(9), np.empty(3), np.empty(3)
    for t in range(count):
        for b in range(n):
            if b == 0:  # the world's child: MuJoCo copies body_pos and body_quat
                xpos[:] = body_pos[0]
                pre[:] = body_quat[0]
            else:
                _mul_mat_vec(offset, xmat, body_pos[b])
                for c in range(3):
                    xpos[c] = offset[c] + xpos[c]
                _mul_quat(pre, quat, body_quat[b])
            _rotate_vector(xaxis[b, t], axis[b], pre)
            xanchor[b, t] = xpos
            half = (positions[t, b] - qpos0[b]) * 0.5
            sine = np.sin(half)
            local[0] = np.cos(half)
            for c in range(3):
                local[c + 1] = axis[b, c] * sine
            _mul_quat(quat, pre, local)
            _normalize_quat(quat)
            _quat_to_mat(xmat, quat)
        _mul_mat_vec(offset, xmat, site_pos)
        for c in range(3):
            site_xpos[t, c] = offset[c] + xpos[c]
        _mul_quat(local, quat, site_quat)
        _quat_to_mat(site_xmat[t].reshape(9), local)


@numba.njit(cache=True)
def _mul_quat(res, a, b):
    """``mju_mulQuat``: res = a * b."""
    res[0] = a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3]
    res[1] = a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2]
    res[2] = a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1]
    res[3] = a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0]


@numba.njit(cache=True)
def _normalize_quat(q):
    """``mju_normalize4``: scale by 1/|q| where |q| differs from 1 by more than ``mjMINVAL``."""
    norm = np.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if norm < _MINVAL:
        q[0], q[1], q[2], q[3] = 1.0, 0.0, 0.0, 0.0
    elif abs(norm - 1.0) > _MINVAL:
        inverse = 1.0 / norm
        for c in range(4):
            q[c] *= inverse


@numba.njit(cache=True)
def _quat_to_mat(res, q):
    """``mju_quat2Mat``, the diagonal summed in MuJoCo 4.0's order (its build reassociates it)."""
    q00, q01, q02, q03 = q[0] * q[0], q[0] * q[1], q[0] * q[2], q[0] * q[3]
    q11, q12, q13 = q[1] * q[1], q[1] * q[2], q[1] * q[3]
    q22, q23, q33 = q[2] * q[2], q[2] * q[3], q[3] * q[3]
    res[0] = (q00 - q22) + (q11 - q33)
    res[4] = (q00 + q22) - (q11 + q33)
    res[8] = (q00 - q22) - (q11 - q33)
    res[1] = 2 * (q12 - q03)
    res[2] = 2 * (q13 + q02)
    res[3] = 2 * (q12 + q03)
    res[5] = 2 * (q23 - q01)
    res[6] = 2 * (q13 - q02)
    res[7] = 2 * (q23 + q01)


@numba.njit(cache=True)
def _rotate_vector(res, v, q):
    """``mju_rotVecQuat``: res = rot(q) v."""
    t0 = q[0] * v[0] + q[2] * v[2] - q[3] * v[1]
    t1 = q[0] * v[1] + q[3] * v[0] - q[1] * v[2]
    t2 = q[0] * v[2] + q[1] * v[1] - q[2] * v[0]
    res[0] = v[0] + 2 * (q[2] * t2 - q[3] * t1)
    res[1] = v[1] + 2 * (q[3] * t0 - q[1] * t2)
    res[2] = v[2] + 2 * (q[1] * t1 - q[2] * t0)


@numba.njit(cache=True)
def _mul_mat_vec(res, m, v):
    """``mju_mulMatVec3``: res = m v with m (9,) row-major."""
    for r in range(3):
        res[r] = m[3 * r] * v[0] + m[3 * r + 1] * v[1] + m[3 * r + 2] * v[2]


def _pose(frames: _Frames) -> np.ndarray:
    """Poses (T, 6) [site position, Z-Y-X Euler angles of the site rotation]."""
    return np.concatenate([frames.site_position, rotation_to_euler(frames.site_rotation)], axis=1)


_JACOBIANS = ("jacobian", "d_pose_dq", "d_velocity_dq")
_NO_JACOBIAN = np.empty((0, 6, 0))


def _jacobian_columns(
    velocities: np.ndarray,
    frames: _Frames,
    angles: np.ndarray,
    pose_velocity: np.ndarray,
    jacobian: np.ndarray = _NO_JACOBIAN,
    d_pose_dq: np.ndarray = _NO_JACOBIAN,
    d_velocity_dq: np.ndarray = _NO_JACOBIAN,
) -> None:
    """Fill pdot (T, 6) and, if given, the (T, 6, n) Jacobians of
    :meth:`ArmKinematics.trajectory_derivatives` (Euler angles ``angles`` (T, 3))."""
    _fill_jacobian_columns(
        np.ascontiguousarray(velocities, dtype=float),
        frames.site_position,
        frames.axes,
        frames.anchors,
        np.ascontiguousarray(angles),
        pose_velocity,
        jacobian,
        d_pose_dq,
        d_velocity_dq,
    )


@numba.njit(cache=True)
def _fill_jacobian_columns(
    velocities, site_xpos, xaxis, xanchor, angles, pose_velocity, jacobian, d_pose_dq, d_velocity_dq
):
    """The loops of :func:`_jacobian_columns`: per state, Jv_i = z_i x (p_e - p_i), the sums of
    eq. (1), the Euler rows E^-1 z_i and the prefix/suffix sums of d(J qdot)/dq.

    E^-1 inverts ``euler_rate_matrix``: with a = cos(psi) w_x + sin(psi) w_y,
    psi_dot = a tan(theta) + w_z, theta_dot = cos(psi) w_y - sin(psi) w_x, phi_dot = a / cos(theta).
    """
    count, n = velocities.shape
    derivatives = jacobian.shape[0] > 0
    linear, lever, term = np.empty((n, 3)), np.empty(3), np.empty(3)
    earlier = np.empty(3)  # sum_{i<=k} qd_i z_i
    later_linear, later_axes = np.empty(3), np.empty(3)  # sum_{i>k} qd_i Jv_i, qd_i z_i
    for t in range(count):
        pose_velocity[t] = 0.0
        for i in range(n):
            z, qd = xaxis[i, t], velocities[t, i]
            for c in range(3):
                lever[c] = site_xpos[t, c] - xanchor[i, t, c]
            _cross(linear[i], z, lever)
            for c in range(3):
                pose_velocity[t, c] += qd * linear[i, c]
                pose_velocity[t, 3 + c] += qd * z[c]
        if not derivatives:
            continue
        cz, sz = np.cos(angles[t, 0]), np.sin(angles[t, 0])
        tangent, secant = np.tan(angles[t, 1]), 1.0 / np.cos(angles[t, 1])
        earlier[:] = 0.0
        for i in range(n):
            z, qd = xaxis[i, t], velocities[t, i]
            a = cz * z[0] + sz * z[1]
            d_pose_dq[t, 3, i] = a * tangent + z[2]
            d_pose_dq[t, 4, i] = cz * z[1] - sz * z[0]
            d_pose_dq[t, 5, i] = a * secant
            for c in range(3):
                jacobian[t, c, i] = d_pose_dq[t, c, i] = linear[i, c]
                jacobian[t, 3 + c, i] = z[c]
                earlier[c] += qd * z[c]
            _cross(term, earlier, linear[i])
            d_velocity_dq[t, :3, i] = term
        later_linear[:] = 0.0
        later_axes[:] = 0.0
        for k in range(n - 1, -1, -1):
            z, qd = xaxis[k, t], velocities[t, k]
            _cross(term, z, later_linear)
            d_velocity_dq[t, :3, k] += term
            _cross(term, z, later_axes)
            d_velocity_dq[t, 3:, k] = term
            for c in range(3):
                later_linear[c] += qd * linear[k, c]
                later_axes[c] += qd * z[c]


@numba.njit(cache=True)
def _cross(res, a, b):
    """res = a x b."""
    res[0] = a[1] * b[2] - a[2] * b[1]
    res[1] = a[2] * b[0] - a[0] * b[2]
    res[2] = a[0] * b[1] - a[1] * b[0]
