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
    return BodyFrames(np.empty((n, 3)), np.empty((n, 4)), np.empty((n, 9)), np.empty((n, 3)))


@numba.njit(cache=True)
def body_frames(geometry: ChainGeometry, q: np.ndarray, frames: BodyFrames) -> None:
    """Fill ``frames`` with the world frames of joint positions ``q`` (n,) (module docstring)."""
    body_pos, body_quat, axis, qpos0 = (
        geometry.body_pos,
        geometry.body_quat,
        geometry.axis,
        geometry.qpos0,
    )
    xpos, xquat, xmat, xaxis = frames.xpos, frames.xquat, frames.xmat, frames.xaxis
    # the world's child: MuJoCo copies body_pos and body_quat
    px, py, pz = body_pos[0, 0], body_pos[0, 1], body_pos[0, 2]
    y0, y1, y2, y3 = body_quat[0, 0], body_quat[0, 1], body_quat[0, 2], body_quat[0, 3]
    x0, x1, x2, x3 = 1.0, 0.0, 0.0, 0.0  # x_{b-1} and R(x_{b-1}), carried over the loop
    m = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
    for b in range(q.shape[0]):
        if b > 0:
            ox, oy, oz = _mul_mat_vec(m, body_pos[b, 0], body_pos[b, 1], body_pos[b, 2])
            px, py, pz = ox + px, oy + py, oz + pz
            rel = body_quat[b]
            y0, y1, y2, y3 = _mul_quat(x0, x1, x2, x3, rel[0], rel[1], rel[2], rel[3])
        xpos[b, 0], xpos[b, 1], xpos[b, 2] = px, py, pz
        ax, ay, az = axis[b, 0], axis[b, 1], axis[b, 2]
        xaxis[b, 0], xaxis[b, 1], xaxis[b, 2] = _rotate_vector(ax, ay, az, y0, y1, y2, y3)
        half = (q[b] - qpos0[b]) * 0.5
        sine = np.sin(half)
        x0, x1, x2, x3 = _normalize_quat(
            *_mul_quat(y0, y1, y2, y3, np.cos(half), ax * sine, ay * sine, az * sine)
        )
        xquat[b, 0], xquat[b, 1], xquat[b, 2], xquat[b, 3] = x0, x1, x2, x3
        m = _quat_to_mat(x0, x1, x2, x3)
        for k in range(9):
            xmat[b, k] = m[k]


@numba.njit(cache=True)
def site_frame(
    site: SiteOffset, frames: BodyFrames, site_xpos: np.ndarray, site_xmat: np.ndarray
) -> None:
    """Position (3,) and row-major rotation (9,) of a site on the last body of ``frames``."""
    last = frames.xpos.shape[0] - 1
    pos, quat, xpos, x = site.pos, site.quat, frames.xpos, frames.xquat[last]
    ox, oy, oz = _mul_mat_vec(frames.xmat[last], pos[0], pos[1], pos[2])
    site_xpos[0], site_xpos[1], site_xpos[2] = (
        ox + xpos[last, 0],
        oy + xpos[last, 1],
        oz + xpos[last, 2],
    )
    matrix = _quat_to_mat(*_mul_quat(x[0], x[1], x[2], x[3], quat[0], quat[1], quat[2], quat[3]))
    for k in range(9):
        site_xmat[k] = matrix[k]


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
def _mul_quat(a0, a1, a2, a3, b0, b1, b2, b3):
    """``mju_mulQuat``: a * b."""
    return (
        a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3,
        a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2,
        a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1,
        a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0,
    )


@numba.njit(cache=True)
def _normalize_quat(q0, q1, q2, q3):
    """``mju_normalize4``: scaled by 1/|q| where |q| differs from 1 by more than ``mjMINVAL``."""
    norm = np.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
    if norm < _MINVAL:
        return 1.0, 0.0, 0.0, 0.0
    if abs(norm - 1.0) > _MINVAL:
        inverse = 1.0 / norm
        return q0 * inverse, q1 * inverse, q2 * inverse, q3 * inverse
    return q0, q1, q2, q3


@numba.njit(cache=True)
def _quat_to_mat(w, x, y, z):
    """``mju_quat2Mat`` (9,) row-major, the diagonal summed in MuJoCo's order (its build
    reassociates it)."""
    q00, q01, q02, q03 = w * w, w * x, w * y, w * z
    q11, q12, q13 = x * x, x * y, x * z
    q22, q23, q33 = y * y, y * z, z * z
    return (
        (q00 - q22) + (q11 - q33),
        2 * (q12 - q03),
        2 * (q13 + q02),
        2 * (q12 + q03),
        (q00 + q22) - (q11 + q33),
        2 * (q23 - q01),
        2 * (q13 - q02),
        2 * (q23 + q01),
        (q00 - q22) - (q11 - q33),
    )


@numba.njit(cache=True)
def _rotate_vector(v0, v1, v2, q0, q1, q2, q3):
    """``mju_rotVecQuat``: rot(q) v."""
    t0 = q0 * v0 + q2 * v2 - q3 * v1
    t1 = q0 * v1 + q3 * v0 - q1 * v2
    t2 = q0 * v2 + q1 * v1 - q2 * v0
    return (
        v0 + 2 * (q2 * t2 - q3 * t1),
        v1 + 2 * (q3 * t0 - q1 * t2),
        v2 + 2 * (q1 * t1 - q2 * t0),
    )


@numba.njit(cache=True)
def _mul_mat_vec(m, v0, v1, v2):
    """``mju_mulMatVec3``: m v with m (9,) row-major."""
    return (
        m[0] * v0 + m[1] * v1 + m[2] * v2,
        m[3] * v0 + m[4] * v1 + m[5] * v2,
        m[6] * v0 + m[7] * v1 + m[8] * v2,
    )
