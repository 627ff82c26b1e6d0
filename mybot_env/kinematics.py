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
the DDP's hot path, N + 1 states per call) run compiled loops (numba) over the states: the
chain's forward kinematics of :mod:`mybot_env.frames` (MuJoCo's, operation for operation), then
eq. (1) and its derivatives. The loops are compiled at first use and cached beside the modules.
"""

from __future__ import annotations

from typing import NamedTuple

import mujoco
import numba
import numpy as np

from mybot_env.chain import serial_chain, site_offset
from mybot_env.frames import TrajectoryFrames, trajectory_frames
from mybot_env.linalg import matmul
from mybot_env.model import END_EFFECTOR_SITE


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
    """Rotation vector (axis * angle, base frame) that turns ``current`` into ``target``.

    The relative rotation ``target @ current.T`` is the compiled product
    :func:`mybot_env.linalg.matmul`, so its round-off does not depend on the BLAS kernel the CPU
    selects; MuJoCo's C functions then turn it into a quaternion and a rotation vector.
    """
    quat = np.empty(4)
    relative = matmul(np.asarray(target, dtype=float), np.asarray(current, dtype=float).T)
    mujoco.mju_mat2Quat(quat, relative.ravel())
    error = np.empty(3)
    mujoco.mju_quat2Vel(error, quat, 1.0)
    return error


def posture_error(kinematics: ArmKinematics, q: np.ndarray, target_pose: np.ndarray) -> np.ndarray:
    """Delta p of eq. (3): position error and rotation-vector orientation error (base frame).

    The orientation error is the rotation vector from the current to the target orientation, so
    that it matches the angular rows of the geometric Jacobian (Euler-angle differences would
    not); it is zero exactly when the Euler angles agree.
    """
    position, rotation = kinematics.site_frame(q)
    return np.concatenate(
        [target_pose[:3] - position, rotation_error(euler_to_rotation(target_pose[3:]), rotation)]
    )


class ArmKinematics:
    """End-effector kinematics of a MuJoCo arm model, on a private ``MjData``.

    Every method takes joint positions ``q`` (nq,) and leaves the caller's data untouched. The
    single-configuration methods run MuJoCo (``mj_kinematics``, ``mj_comPos``, ``mj_jacSite``);
    :meth:`trajectory` and :meth:`trajectory_derivatives` run the same forward kinematics for all
    T configurations in one compiled loop (:func:`mybot_env.frames.trajectory_frames`), with
    MuJoCo's operation order, so their site positions and orientations are MuJoCo's bit for bit
    (tested); their Jacobians J = [z_i x (p_e - p_i); z_i] equal ``mj_jacSite``'s to round-off.

    Raises
    ------
    ValueError
        If the model is not a serial chain of bodies with one hinge each at the body origin
        (:func:`mybot_env.chain.serial_chain`) or the site is not on the last body.
    """

    def __init__(self, model: mujoco.MjModel, site: str = END_EFFECTOR_SITE) -> None:
        self.model = model
        self.data = mujoco.MjData(model)
        self.site_id = model.site(site).id
        self._jacp = np.zeros((3, model.nv))
        self._jacr = np.zeros((3, model.nv))
        self.chain = serial_chain(model, "ArmKinematics")
        self.site = site_offset(model, self.site_id)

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

        Vectorized over the T states: the site frame of :meth:`frames` and
        pdot = sum_i qd_i [z_i x (p_e - p_i); z_i] (eq. 1 for a chain of hinges, joint axes z_i
        through the anchors p_i, p_e the end effector).
        """
        frames = self.frames(positions)
        pose_velocity = np.empty((len(positions), 6))
        _pose_velocities_into(_velocities(velocities, positions), frames, pose_velocity)
        return _pose(frames), pose_velocity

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
        frames = self.frames(positions)
        velocities = _velocities(velocities, positions)
        pose = _pose(frames)
        count, n = velocities.shape
        pose_velocity = np.empty((count, 6))
        _pose_velocities_into(velocities, frames, pose_velocity)
        jacobians = PoseJacobians(*(np.empty((count, 6, n)) for _ in PoseJacobians._fields))
        _jacobians_into(velocities, frames, np.ascontiguousarray(pose[:, 3:]), jacobians)
        return {"pose": pose, "pose_velocity": pose_velocity} | jacobians._asdict()

    def frames(self, positions: np.ndarray) -> TrajectoryFrames:
        """Site frames, joint axes and anchors (world) of joint positions ``positions`` (T, nv),
        MuJoCo's ``site_xpos``, ``site_xmat``, ``xaxis`` and ``xanchor`` bit for bit, from the
        model's current frames."""
        return trajectory_frames(self.chain.geometry, self.site, positions)


def _velocities(velocities: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """``velocities`` as float64 C-contiguous, checked against the shape of ``positions``."""
    velocities = np.ascontiguousarray(velocities, dtype=float)
    if velocities.shape != np.shape(positions):
        raise ValueError(
            f"velocities has shape {velocities.shape}, positions {np.shape(positions)}: "
            "one joint velocity per joint position"
        )
    return velocities


class PoseJacobians(NamedTuple):
    """The Jacobians of :meth:`ArmKinematics.trajectory_derivatives`, each (T, 6, n)."""

    jacobian: np.ndarray
    d_pose_dq: np.ndarray
    d_velocity_dq: np.ndarray


def position_hessians(frames: TrajectoryFrames) -> np.ndarray:
    """Second derivatives d^2 p_e / dq_a dq_b of the site position at the T configurations of
    ``frames`` (:meth:`ArmKinematics.frames`), shape (T, nv, nv, 3). For a serial chain of
    hinges, joint a rotates the lever arm of every joint b >= a rigidly about z_a, so with
    Jv_b = z_b x (p_e - p_b) (:func:`linear_columns_into`, here for all T at once),

        d^2 p_e / dq_a dq_b = z_a x Jv_b   for a <= b   (and symmetric).
    """
    axes = frames.axes
    lever = frames.site_position[:, None, :] - frames.anchors
    jv = np.cross(axes, lever)  # (T, nv, 3): column b of Jv
    hessians = np.cross(axes[:, :, None, :], jv[:, None, :, :])  # [a, b] = z_a x Jv_b
    lower = np.tril_indices(axes.shape[1], -1)
    hessians[:, lower[0], lower[1]] = hessians[:, lower[1], lower[0]]  # a > b: the [b, a]
    return hessians


def _pose(frames: TrajectoryFrames) -> np.ndarray:
    """Poses (T, 6) [site position, Z-Y-X Euler angles of the site rotation]."""
    return np.concatenate([frames.site_position, rotation_to_euler(frames.site_rotation)], axis=1)


@numba.njit(cache=True)
def linear_columns_into(
    site_xpos: np.ndarray, xaxis: np.ndarray, xanchor: np.ndarray, columns: np.ndarray
) -> None:
    """The linear rows of eq. (1)'s Jacobian, Jv_i = z_i x (p_e - p_i), into ``columns`` (n, 3),
    from the site position p_e (3,), joint axes z_i and anchors p_i (n, 3)."""
    lever = np.empty(3)
    for i in range(xaxis.shape[0]):
        for c in range(3):
            lever[c] = site_xpos[c] - xanchor[i, c]
        _cross(columns[i], xaxis[i], lever)


@numba.njit(cache=True)
def pose_velocity_into(
    qdot: np.ndarray, xaxis: np.ndarray, columns: np.ndarray, pose_velocity: np.ndarray
) -> None:
    """pdot = [v; omega] = sum_i qdot_i [Jv_i; z_i] (eq. 1) into ``pose_velocity`` (6,), with
    ``columns`` the Jv_i of :func:`linear_columns_into`."""
    pose_velocity[:] = 0.0
    for i in range(qdot.shape[0]):
        qd = qdot[i]
        for c in range(3):
            pose_velocity[c] += qd * columns[i, c]
            pose_velocity[3 + c] += qd * xaxis[i, c]


@numba.njit(cache=True)
def _pose_velocities_into(velocities, frames, pose_velocity):
    """Eq. (1) at each of the T states of ``frames`` into ``pose_velocity`` (T, 6)."""
    columns = np.empty((velocities.shape[1], 3))
    for t in range(velocities.shape[0]):
        linear_columns_into(frames.site_position[t], frames.axes[t], frames.anchors[t], columns)
        pose_velocity_into(velocities[t], frames.axes[t], columns, pose_velocity[t])


@numba.njit(cache=True)
def _jacobians_into(velocities, frames, angles, out):
    """Per state: J = [Jv_i; z_i], the Euler rows E^-1 z_i of d pose / dq and the prefix/suffix
    sums of d(J qdot)/dq (:meth:`ArmKinematics.trajectory_derivatives`) into ``out``.

    E^-1 inverts ``euler_rate_matrix``: with a = cos(psi) w_x + sin(psi) w_y,
    psi_dot = a tan(theta) + w_z, theta_dot = cos(psi) w_y - sin(psi) w_x, phi_dot = a / cos(theta).
    """
    count, n = velocities.shape
    jacobian, d_pose_dq, d_velocity_dq = out.jacobian, out.d_pose_dq, out.d_velocity_dq
    linear, term = np.empty((n, 3)), np.empty(3)
    earlier = np.empty(3)  # sum_{i<=k} qd_i z_i
    later_linear, later_axes = np.empty(3), np.empty(3)  # sum_{i>k} qd_i Jv_i, qd_i z_i
    for t in range(count):
        xaxis = frames.axes[t]
        linear_columns_into(frames.site_position[t], xaxis, frames.anchors[t], linear)
        cz, sz = np.cos(angles[t, 0]), np.sin(angles[t, 0])
        tangent, secant = np.tan(angles[t, 1]), 1.0 / np.cos(angles[t, 1])
        earlier[:] = 0.0
        for i in range(n):
            z, qd = xaxis[i], velocities[t, i]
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
            z, qd = xaxis[k], velocities[t, k]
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
