"""The arm as a serial chain of hinges: its parameters as the compiled kernels read them.

The MyBot arm (Table I) is a chain of n = 7 bodies, body b (0-based here) the child of body
b - 1 (body -1 is the fixed world), each turning about one hinge at its origin. This module
holds the one check that a MuJoCo model has this structure (:func:`serial_chain`) and the
parameters of such a chain, grouped into numba-compatible named tuples of arrays:

- :class:`ChainGeometry`, what forward kinematics needs (:mod:`mybot_env.frames`);
- :class:`ChainInertia`, what the rigid-body dynamics adds (:mod:`mybot_env.rigid_body_dynamics`);
- :class:`SiteOffset`, a site fixed on the last body (the end effector of eq. 1).

The geometry's arrays are views into the model's own buffers, so forward kinematics always
reads the model's current frames; the inertia is computed once (rotated into the body frame).
"""

from __future__ import annotations

from typing import NamedTuple

import mujoco
import numpy as np


class ChainGeometry(NamedTuple):
    """Frames and hinges of a serial chain, MuJoCo's own arrays (views, float64)."""

    qpos0: np.ndarray
    """(n,) joint positions at which each body has its reference orientation."""
    body_pos: np.ndarray
    """(n, 3) origin of body b in its parent's frame."""
    body_quat: np.ndarray
    """(n, 4) unit quaternion [w, x, y, z] of body b in its parent's frame at q_b = qpos0_b."""
    axis: np.ndarray
    """(n, 3) unit hinge axis in body b's frame."""


class ChainInertia(NamedTuple):
    """Inertial parameters of a serial chain (float64, C-contiguous copies)."""

    mass: np.ndarray
    """(n,) body masses."""
    com: np.ndarray
    """(n, 3) centre of mass in the body frame."""
    inertia: np.ndarray
    """(n, 3, 3) rotational inertia about the centre of mass, in the body frame."""
    armature: np.ndarray
    """(n,) rotor inertia added to the diagonal of M (eq. 6)."""
    damping: np.ndarray
    """(n,) joint damping d: the generalized force -d_j qdot_j, explicit under RK4."""
    gravity: np.ndarray
    """(3,) gravitational acceleration in the world frame."""


class SiteOffset(NamedTuple):
    """A site's pose in the last body's frame (views into the model's arrays)."""

    pos: np.ndarray
    """(3,) position."""
    quat: np.ndarray
    """(4,) unit quaternion [w, x, y, z]."""


class SerialChain(NamedTuple):
    """The parameters of a serial hinge chain: geometry and inertia (a numba-compatible tuple)."""

    geometry: ChainGeometry
    inertia: ChainInertia

    @property
    def dof(self) -> int:
        """Number of hinges n."""
        return len(self.geometry.qpos0)


def chain_problems(model: mujoco.MjModel) -> list[str]:
    """What keeps ``model`` from being a serial chain of hinges (empty if it is one).

    Serial chain: nbody - 1 = njnt = nq = nv = n bodies; joint j is a hinge of body j + 1 at its
    origin, whose parent is body j, its coordinate at qpos[j]; no mocap body.
    """
    n = model.nbody - 1
    if not (model.njnt == model.nq == model.nv == n):
        return [f"{model.njnt} joints, nq={model.nq}, nv={model.nv} for {n} bodies"]
    problems = []
    for joint in range(n):
        body, name = int(model.jnt_bodyid[joint]), model.joint(joint).name
        if model.jnt_type[joint] != mujoco.mjtJoint.mjJNT_HINGE:
            problems.append(f"joint {name!r} is not a hinge")
        if body != joint + 1 or model.body_parentid[body] != joint:
            problems.append(f"joint {name!r} is not joint {joint} of a serial chain")
        if model.jnt_qposadr[joint] != joint or model.jnt_dofadr[joint] != joint:
            problems.append(f"joint {name!r} is not coordinate {joint}")
        if np.any(model.jnt_pos[joint] != 0):
            problems.append(f"joint {name!r} is not at its body's origin")
    if np.any(model.body_mocapid[1:] != -1):
        problems.append("the model has a mocap body")
    return problems


def serial_chain(model: mujoco.MjModel, user: str = "the arm's kinematics") -> SerialChain:
    """The :class:`SerialChain` of ``model`` after the one structure check of this project.

    Reads ``qpos0``, ``body_pos``/``body_quat``, ``jnt_axis``, ``body_mass``, ``body_ipos``,
    ``body_inertia`` rotated by ``body_iquat``, ``dof_armature``, ``dof_damping`` (zero where
    ``mjDSBL_DAMPER`` is set) and ``opt.gravity``.

    Raises
    ------
    ValueError
        If the model is not a serial chain of bodies with one hinge each at the body origin
        (:func:`chain_problems`); ``user`` names who needs it in the message.
    """
    problems = chain_problems(model)
    if problems:
        raise ValueError(
            f"{user} needs a serial chain of bodies with one hinge each at the body origin "
            "(body b's parent is b - 1): " + "; ".join(problems)
        )
    n = model.nbody - 1
    bodies = slice(1, n + 1)
    damper_disabled = bool(model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_DAMPER)
    inertia = np.empty((n, 3, 3))
    for b in range(n):
        principal = _rotation(model.body_iquat[b + 1])
        inertia[b] = principal @ np.diag(model.body_inertia[b + 1]) @ principal.T
    geometry = ChainGeometry(
        qpos0=model.qpos0,
        body_pos=model.body_pos[bodies],
        body_quat=model.body_quat[bodies],
        axis=model.jnt_axis,
    )
    return SerialChain(
        geometry=geometry,
        inertia=ChainInertia(
            mass=np.array(model.body_mass[bodies], dtype=float),
            com=np.array(model.body_ipos[bodies], dtype=float),
            inertia=inertia,
            armature=np.array(model.dof_armature, dtype=float),
            damping=np.array(model.dof_damping, dtype=float) * (not damper_disabled),
            gravity=np.array(model.opt.gravity, dtype=float),
        ),
    )


def site_offset(model: mujoco.MjModel, site_id: int) -> SiteOffset:
    """The pose of site ``site_id`` in the last body's frame.

    Raises
    ------
    ValueError
        If the site is not on the last body of the chain.
    """
    if model.site_bodyid[site_id] != model.nbody - 1:
        raise ValueError(
            f"site {model.site(site_id).name!r} must be on the last body of the serial chain "
            f"(body {model.nbody - 1}), it is on body {int(model.site_bodyid[site_id])}"
        )
    return SiteOffset(pos=model.site_pos[site_id], quat=model.site_quat[site_id])


def _rotation(quaternion: np.ndarray) -> np.ndarray:
    """Rotation matrix of a MuJoCo quaternion [w, x, y, z]."""
    matrix = np.empty(9)
    mujoco.mju_quat2Mat(matrix, np.asarray(quaternion, dtype=float))
    return matrix.reshape(3, 3)
