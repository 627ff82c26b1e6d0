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
"""

from __future__ import annotations

import mujoco
import numpy as np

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
    """Z-Y-X Euler angles [psi, theta, phi] of a rotation matrix (inverts ``euler_to_rotation``)."""
    psi = np.arctan2(rotation[1, 0], rotation[0, 0])
    theta = np.arctan2(-rotation[2, 0], np.hypot(rotation[0, 0], rotation[1, 0]))
    phi = np.arctan2(rotation[2, 1], rotation[2, 2])
    return np.array([psi, theta, phi])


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

    Every method takes joint positions ``q`` (nq,) and leaves the caller's data untouched.
    """

    def __init__(self, model: mujoco.MjModel, site: str = END_EFFECTOR_SITE) -> None:
        self.model = model
        self.data = mujoco.MjData(model)
        self.site_id = model.site(site).id
        self._jacp = np.zeros((3, model.nv))
        self._jacr = np.zeros((3, model.nv))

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
        """Poses (T, 6) and pose velocities (T, 6) along joint positions and velocities (T, nv)."""
        pairs = [self.pose_and_velocity(q, qd) for q, qd in zip(positions, velocities, strict=True)]
        return np.array([p for p, _ in pairs]), np.array([v for _, v in pairs])

    def trajectory_derivatives(
        self, positions: np.ndarray, velocities: np.ndarray
    ) -> dict[str, np.ndarray]:
        """Poses, pose velocities and their Jacobians along a trajectory of T states.

        Returns a dict of arrays with a leading axis T:

        - ``pose`` (T, 6), ``pose_velocity`` (T, 6);
        - ``d_pose_dq`` (T, 6, nv): [Jv; E^-1 Jw], the Euler rows through ``euler_rate_matrix``;
        - ``jacobian`` (T, 6, nv): J = d pdot / d qdot;
        - ``d_velocity_dq`` (T, 6, nv): d(J(q) qdot)/dq, analytic for a serial chain of hinges,
          from MuJoCo's joint axes z_i and anchors p_i (p_e is the end effector):

            v = sum_i qd_i z_i x (p_e - p_i),   omega = sum_i qd_i z_i,
            d z_i / d q_k = z_k x z_i,  d p_i / d q_k = z_k x (p_i - p_k)   for joints i after k,
            d p_e / d q_k = z_k x (p_e - p_k)                               for every joint k.
        """
        count, n = len(positions), self.model.nv
        site_positions = np.empty((count, 3))
        eulers = np.empty((count, 3))
        jacobians = np.empty((count, 6, n))
        axes = np.empty((count, n, 3))
        anchors = np.empty((count, n, 3))
        for t, q in enumerate(positions):
            self._update(q)
            site_positions[t] = self.data.site_xpos[self.site_id]
            eulers[t] = rotation_to_euler(self.data.site_xmat[self.site_id].reshape(3, 3))
            jacobians[t] = self._site_jacobian()
            axes[t] = self.data.xaxis
            anchors[t] = self.data.xanchor
        rate_matrices = np.array([euler_rate_matrix(e) for e in eulers])
        d_pose_dq = jacobians.copy()
        d_pose_dq[:, 3:] = np.linalg.solve(rate_matrices, jacobians[:, 3:])

        lever = site_positions[:, None] - anchors  # (T, n, 3): p_e - p_i
        later = np.triu(np.ones((n, n), dtype=bool), k=1)[None, ..., None]  # [k, i]: i > k
        z_k, z_i = axes[:, :, None], axes[:, None, :]
        d_axis = np.where(later, np.cross(z_k, z_i), 0.0)  # (T, k, i, 3)
        d_anchor = np.where(later, np.cross(z_k, anchors[:, None] - anchors[:, :, None]), 0.0)
        d_site = np.cross(axes, lever)  # (T, k, 3)
        d_linear = np.cross(d_axis, lever[:, None]) + np.cross(z_i, d_site[:, :, None] - d_anchor)
        d_velocity_dq = np.concatenate(
            [
                np.einsum("tkic,ti->tck", d_linear, velocities),
                np.einsum("tkic,ti->tck", d_axis, velocities),
            ],
            axis=1,
        )
        return {
            "pose": np.concatenate([site_positions, eulers], axis=1),
            "pose_velocity": np.einsum("tij,tj->ti", jacobians, velocities),
            "d_pose_dq": d_pose_dq,
            "d_velocity_dq": d_velocity_dq,
            "jacobian": jacobians,
        }
