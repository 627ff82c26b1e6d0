"""The compiled observation and reward of :class:`mybot_env.envs.MyBotArmEnv`'s step.

After MuJoCo's forward kinematics of the new state, one compiled call forms the pose and pose
velocity (eq. 1), the observation's errors to the reference and the eq.-(7) terms of the step.
The kernels take three named groups of arrays, built once per episode by the environment:
:class:`StepBuffers` (what the kernels read from MuJoCo and write), :class:`TrackedReference`
(the reference the errors are taken to) and :class:`StageWeights` (eq. 7's weights).
:class:`BoundStepKernels` holds them and calls the kernels' compiled entry points for their
types: numba's per-call type dispatch inspects every array of a named tuple, which would cost
more than the kernels themselves.
"""

from __future__ import annotations

from typing import NamedTuple

import numba
import numpy as np

from mybot_env.cost import TrackingCost, pose_error_into, stage_terms, via_point_term
from mybot_env.kinematics import linear_columns_into, pose_velocity_into


class StepBuffers(NamedTuple):
    """The arrays the step kernels read (views into ``MjData``) and fill (the env's own)."""

    obs: np.ndarray
    """(46,) the observation (layout: ``OBSERVATION_LAYOUT``), filled but for p0 and pN."""
    frame: np.ndarray
    """(12,) the pose [x, y, z, psi, theta, phi] and pose velocity [v, omega] of the state."""
    columns: np.ndarray
    """(nv, 3) the linear Jacobian columns Jv_i of eq. (1), scratch."""
    qpos: np.ndarray
    """(nq,) ``data.qpos``."""
    qvel: np.ndarray
    """(nv,) ``data.qvel``."""
    act: np.ndarray
    """(nu,) ``data.act``, the torques tau."""
    site_xpos: np.ndarray
    """(3,) ``data.site_xpos`` of the end effector."""
    xaxis: np.ndarray
    """(nv, 3) ``data.xaxis``."""
    xanchor: np.ndarray
    """(nv, 3) ``data.xanchor``."""


class TrackedReference(NamedTuple):
    """The reference p*, pdot* (N + 1, 6) of the episode and its horizon N, and the via-point
    term's via poses (N + 1, 6) and scales Ts/2 w_v (N + 1,), zero away from via steps
    (:meth:`mybot_env.cost.ViaPointCost.per_step`)."""

    poses: np.ndarray
    velocities: np.ndarray
    horizon: int
    via_poses: np.ndarray
    via_scales: np.ndarray

    @classmethod
    def of_cost(cls, cost: TrackingCost) -> TrackedReference:
        """The reference and via-point term that ``cost`` tracks (zero scales without one)."""
        horizon = cost.horizon
        via_poses, via_scales = (
            (np.zeros((horizon + 1, 6)), np.zeros(horizon + 1))
            if cost.via_points is None
            else cost.via_points.per_step(horizon)
        )
        return cls(
            cost.reference_poses, cost.reference_pose_velocities, horizon, via_poses, via_scales
        )


class StageWeights(NamedTuple):
    """Ts / 2 and the diagonals of W1 (6,), W2 (6,) and W3 (7,) of eq. (7)."""

    half_timestep: float
    pose: np.ndarray
    velocity: np.ndarray
    torque_rate: np.ndarray


@numba.njit(cache=True)
def observe(buffers: StepBuffers, reference: TrackedReference, i: int, angles: np.ndarray) -> float:
    """Fill ``buffers.frame`` with the pose [site_xpos, ``angles``] and the pose velocity
    J qdot (eq. 1, from MuJoCo's joint axes and anchors) and ``buffers.obs`` with the state and
    its errors to the reference at step i (the cost's pose error); return the position error's
    norm |p_i - p*_i|."""
    obs, frame = buffers.obs, buffers.frame
    pose, pose_velocity = frame[:6], frame[6:]
    pose[:3] = buffers.site_xpos
    pose[3:] = angles
    linear_columns_into(buffers.site_xpos, buffers.xaxis, buffers.xanchor, buffers.columns)
    pose_velocity_into(buffers.qvel, buffers.xaxis, buffers.columns, pose_velocity)
    obs[0:7] = buffers.qpos
    obs[7:14] = buffers.qvel
    obs[14:21] = buffers.act
    pose_error_into(obs[21:27], pose, reference.poses[i])
    for k in range(6):
        obs[27 + k] = pose_velocity[k] - reference.velocities[i, k]
    obs[33] = i / reference.horizon
    return np.hypot(np.hypot(obs[21], obs[22]), obs[23])


@numba.njit(cache=True)
def advance(
    buffers: StepBuffers,
    reference: TrackedReference,
    weights: StageWeights,
    i: int,
    angles: np.ndarray,
    torque_rate: np.ndarray,
) -> tuple[float, float, float, float, float]:
    """The eq.-(7) terms (pose, velocity, torque rate) of l_{i-1} from the errors that
    ``buffers.obs`` still holds and ``torque_rate``, and its via-point term from the pose that
    ``buffers.frame`` still holds, then :func:`observe` of step i, with l_N's terms added where
    i = N; and the position error |p_i - p*_i|."""
    obs = buffers.obs
    via = 0.0
    if reference.via_scales[i - 1] > 0.0:
        via = via_point_term(
            reference.via_scales[i - 1], buffers.frame[:6], reference.via_poses[i - 1], weights.pose
        )
    pose, velocity, torque = stage_terms(
        weights.half_timestep,
        obs[21:27],
        obs[27:33],
        torque_rate,
        weights.pose,
        weights.velocity,
        weights.torque_rate,
    )
    position_error = observe(buffers, reference, i, angles)
    if i == reference.horizon:
        terminal_pose, terminal_velocity, _ = stage_terms(
            weights.half_timestep,
            obs[21:27],
            obs[27:33],
            torque_rate[:0],
            weights.pose,
            weights.velocity,
            weights.torque_rate,
        )
        pose += terminal_pose
        velocity += terminal_velocity
    return pose, velocity, torque, via, position_error


class BoundStepKernels:
    """:func:`observe` and :func:`advance` on one episode's arrays, through the entry points
    compiled (or loaded from numba's cache) for their types.

    The entry points skip numba's type dispatch and convert their arguments by the compiled
    signature: ``i`` an int, ``angles`` (3,) and ``torque_rate`` (nu,) C-contiguous float64.
    """

    def __init__(
        self, buffers: StepBuffers, reference: TrackedReference, weights: StageWeights
    ) -> None:
        self.buffers, self.reference, self.weights = buffers, reference, weights
        groups = [numba.typeof(group) for group in (buffers, reference, weights)]
        vector = numba.float64[::1]
        self._observe = observe.compile((groups[0], groups[1], numba.int64, vector))
        self._advance = advance.compile((*groups, numba.int64, vector, vector))

    def observe(self, i: int, angles: np.ndarray) -> float:
        """:func:`observe` of step i with the site's Euler ``angles``."""
        return self._observe(self.buffers, self.reference, i, angles)

    def advance(
        self, i: int, angles: np.ndarray, torque_rate: np.ndarray
    ) -> tuple[float, float, float, float, float]:
        """:func:`advance` to step i with the site's Euler ``angles`` under ``torque_rate``."""
        return self._advance(self.buffers, self.reference, self.weights, i, angles, torque_rate)
