"""The one compiled forward-kinematics kernel of the serial chain: MuJoCo's own, operation for
operation.

Body b = 0..n-1 hangs from body b - 1 at (``body_pos``, ``body_quat``) and turns about its hinge
(``axis``, at the body origin) by q_b - ``qpos0``_b. With unit quaternions x_b, the pre-joint
orientation y_b = x_{b-1} * body_quat_b (y_0 = body_quat_0) gives

    z_b = rot(y_b) axis_b,   x_b = normalize(y_b * [cos(q/2), sin(q/2) axis_b]),
    p_b = R(x_{b-1}) body_pos_b + p_{b-1}   (p_0 = body_pos_0),

and a site on the last body sits at R(x_{n-1}) site_pos + p_{n-1} with orientation
R(x_{n-1} * site_quat). These are the body frames (``xpos``, ``xquat``, ``xmat``), joint axes and
anchors (``xaxis``, ``xanchor`` = ``xpos``: the hinges sit at the body origins) and site frames
(``site_xpos``, ``site_xmat``) of ``mj_kinematics``, written as MuJoCo's engine computes each
step (``mju_mulQuat``, ``mju_rotVecQuat``, ``mju_normalize4``, ``mju_quat2Mat``,
``mju_mulMatVec3``, in the same operation order), so that they are MuJoCo's to the last bit.

:func:`body_frames` is the kernel (one configuration, in compiled code); the arm's kinematics
(:class:`mybot_env.kinematics.ArmKinematics`: poses and Jacobians, eq. 1) and its rigid-body
dynamics (:mod:`mybot_env.rigid_body_dynamics`, eq. 6) both run it. :func:`trajectory_frames`
runs it over T configurations.
"""

from __future__ import annotations

from typing import NamedTuple

import mujoco
import numba
import numpy as np

from mybot_env.chain import ChainGeometry, SiteOffset

_MINVAL = mujoco.mjMINVAL
"""MuJoCo's ``mjMINVAL``, the threshold of ``mju_normalize4``."""


class BodyFrames(NamedTuple):
    """World frames of the n bodies of one configuration (float64), from :func:`body_frames`."""

    xpos: np.ndarray
    """(n, 3) body origins p_b, which are also the joint anchors."""
    xquat: np.ndarray
    """(n, 4) body orientations x_b."""
    xmat: np.ndarray
    """(n, 9) body rotation matrices R(x_b), row-major."""
    xaxis: np.ndarray
    """(n, 3) world joint axes z_b."""
    scratch: np.ndarray
    """(3, 4) the quaternions y_b and [cos(q/2), sin(q/2) axis_b], then the rotated offset
    (first 3 entries)."""


class TrajectoryFrames(NamedTuple):
    """Site frames, joint axes and anchors of T configurations (:func:`trajectory_frames`)."""

    site_position: np.ndarray
    """(T, 3) site positions."""
    site_rotation: np.ndarray
    """(T, 3, 3) site rotation matrices."""
    axes: np.ndarray
    """(T, n, 3) world joint axes z_b."""
    anchors: np.ndarray
    """(T, n, 3) world joint anchors p_b."""


@numba.njit(cache=True)
def allocate_body_frames(n: int) -> BodyFrames:
    """Uninitialised :class:`BodyFrames` for a chain of n bodies (callable in compiled code)."""
    return BodyFrames(
        np.empty((n, 3)), np.empty((n, 4)), np.empty((n, 9)), np.empty((n, 3)), np.empty((3, 4))
    )


@numba.njit(cache=True)
def body_frames(geometry: ChainGeometry, q: np.ndarray, frames: BodyFrames) -> None:
    """Fill ``frames`` with the world frames of joint positions ``q`` (n,) (module docstring)."""
    body_pos, body_quat, axis, qpos0 = (
        geometry.body_pos,
        geometry.body_quat,
        geometry.axis,
        geometry.qpos0,
    )
    xpos, xquat, xmat = frames.xpos, frames.xquat, frames.xmat
    pre, local, offset = frames.scratch[0], frames.scratch[1], frames.scratch[2, :3]
    for b in range(q.shape[0]):
        if b == 0:  # the world's child: MuJoCo copies body_pos and body_quat
            for c in range(3):
                xpos[0, c] = body_pos[0, c]
            for c in range(4):
                pre[c] = body_quat[0, c]
        else:
            _mul_mat_vec(offset, xmat[b - 1], body_pos[b])
            for c in range(3):
                xpos[b, c] = offset[c] + xpos[b - 1, c]
            _mul_quat(pre, xquat[b - 1], body_quat[b])
        _rotate_vector(frames.xaxis[b], axis[b], pre)
        half = (q[b] - qpos0[b]) * 0.5
        sine = np.sin(half)
        local[0] = np.cos(half)
        for c in range(3):
            local[c + 1] = axis[b, c] * sine
        _mul_quat(xquat[b], pre, local)
        _normalize_quat(xquat[b])
        _quat_to_mat(xmat[b], xquat[b])


@numba.njit(cache=True)
def site_frame(
    site: SiteOffset, frames: BodyFrames, site_xpos: np.ndarray, site_xmat: np.ndarray
) -> None:
    """Position (3,) and row-major rotation (9,) of a site on the last body of ``frames``."""
    last = frames.xpos.shape[0] - 1
    quat, offset = frames.scratch[1], frames.scratch[2, :3]
    _mul_mat_vec(offset, frames.xmat[last], site.pos)
    for c in range(3):
        site_xpos[c] = offset[c] + frames.xpos[last, c]
    _mul_quat(quat, frames.xquat[last], site.quat)
    _quat_to_mat(site_xmat, quat)


def trajectory_frames(
    geometry: ChainGeometry, site: SiteOffset, positions: np.ndarray
) -> TrajectoryFrames:
    """Site frame, joint axes and anchors of each row of ``positions`` (T, n)."""
    positions = np.ascontiguousarray(positions, dtype=float)
    count, n = positions.shape
    if n != len(geometry.qpos0):
        raise ValueError(
            f"positions has shape {positions.shape}, expected (T, {len(geometry.qpos0)})"
        )
    frames = TrajectoryFrames(
        np.empty((count, 3)),
        np.empty((count, 3, 3)),
        np.empty((count, n, 3)),
        np.empty((count, n, 3)),
    )
    _trajectory_frames_into(geometry, site, positions, frames)
    return frames


@numba.njit(cache=True)
def _trajectory_frames_into(geometry, site, positions, out):
    """:func:`body_frames` and :func:`site_frame` of each row of ``positions`` into ``out``."""
    count, n = positions.shape
    frames = allocate_body_frames(n)
    for t in range(count):
        body_frames(geometry, positions[t], frames)
        site_frame(site, frames, out.site_position[t], out.site_rotation[t].reshape(9))
        out.axes[t] = frames.xaxis
        out.anchors[t] = frames.xpos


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
    """``mju_quat2Mat``, the diagonal summed in MuJoCo's order (its build reassociates it)."""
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
