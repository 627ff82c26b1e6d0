"""The paper's quadratic cost, eq. (7): one module for the environment's reward and the DDP.

With e_i = p_i - p*_i the pose error (Euler-angle rows wrapped to (-pi, pi]) and
ev_i = pdot_i - pdot*_i the pose-velocity error, both to the reference of Sec. III,

    l_i(x_i, u_i) = Ts/2 (e_i' W1 e_i + ev_i' W2 ev_i + u_i' W3 u_i),   i = 0..N-1
    l_N(x_N)      = Ts/2 (e_N' W1 e_N + ev_N' W2 ev_N)
    J             = sum_i l_i + l_N.

The environment's reward at step i is -l_i, and -l_N is added on the last step, so minus an
episode's return equals J.

Beyond the paper, l_i and l_N may carry a fourth term l^q_i(q_i) on the joint ranges
(:mod:`mybot_env.joint_range_cost`, set by the task's ``joint_range_weight`` and
``joint_range_margin``): zero inside a margin of the ranges, a quadratic barrier beyond it.
A task with via points and a ``via_point_weight`` w_v > 0 adds to l_k of each via step k
(0 < k < N) the via-point term

    l^v_k(x_k) = Ts/2 w_v e_v' W1 e_v,   e_v = p_k - p_via (Euler rows wrapped),

the pose error to the via pose itself (not to the reference's p*_k, which tracks it only as
closely as computed torque does): :class:`ViaPointCost`.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numba
import numpy as np

from mybot_env.joint_range_cost import JointRangeBarrier
from mybot_env.kinematics import ArmKinematics
from mybot_env.task import CostWeights

if TYPE_CHECKING:
    from mybot_env.reference import ReferenceTrajectory

_NO_CONTROL = np.empty(0)


@dataclass(frozen=True)
class CostTerms:
    """The three parts of eq. (7) for one step or summed over a trajectory, and the joint-range
    term (0 where the cost has none)."""

    pose: float
    velocity: float
    torque_rate: float
    joint_range: float = 0.0
    via_point: float = 0.0

    @property
    def total(self) -> float:
        return self.pose + self.velocity + self.torque_rate + self.joint_range + self.via_point


def wrap_angles(angles: np.ndarray) -> np.ndarray:
    """Map angles to (-pi, pi]."""
    return np.pi - np.mod(np.pi - angles, 2 * np.pi)


@numba.njit(cache=True)
def pose_error_into(error, pose, reference_pose):
    """Compiled :meth:`TrackingCost.pose_errors` of one pose, into ``error`` (6,): the same
    operations as :func:`wrap_angles`, so the same bits."""
    for k in range(6):
        error[k] = pose[k] - reference_pose[k]
    for k in range(3, 6):
        error[k] = np.pi - np.mod(np.pi - error[k], 2 * np.pi)


@numba.njit(cache=True)
def _half_ts(half_ts, vector, weight):
    total = 0.0
    for k in range(len(vector)):
        total += vector[k] * vector[k] * weight[k]
    return half_ts * total


@numba.njit(cache=True)
def stage_terms(half_ts, pose_error, velocity_error, torque_rate, w_pose, w_velocity, w_torque):
    """Compiled eq. (7) terms (pose, velocity, torque rate) of l_i from its errors, with
    ``half_ts`` = Ts / 2 and the diagonals of W1, W2, W3; an empty ``torque_rate`` gives l_N's."""
    return (
        _half_ts(half_ts, pose_error, w_pose),
        _half_ts(half_ts, velocity_error, w_velocity),
        _half_ts(half_ts, torque_rate, w_torque),
    )


@numba.njit(cache=True)
def via_point_term(scale, pose, via_pose, w_pose):
    """Compiled l^v of one pose: ``scale`` (Ts/2 w_v) times e_v' W1 e_v, e_v = pose - via_pose
    with the Euler rows wrapped as :func:`pose_error_into` wraps them."""
    total = 0.0
    for k in range(6):
        error = pose[k] - via_pose[k]
        if k >= 3:
            error = np.pi - np.mod(np.pi - error, 2 * np.pi)
        total += error * error * w_pose[k]
    return scale * total


@dataclass(frozen=True)
class ViaPointCost:
    """The via-point term l^v (module docstring) at ``steps`` (V,) of a horizon, towards
    ``poses`` (V, 6), with ``scale`` = Ts/2 w_v and W1's diagonal ``w_pose`` (6,)."""

    steps: np.ndarray
    poses: np.ndarray
    scale: float
    w_pose: np.ndarray

    def errors(self, poses: np.ndarray) -> np.ndarray:
        """e_v (V, 6) of the poses (V, 6) at the via steps, Euler rows wrapped."""
        error = poses - self.poses
        error[:, 3:] = wrap_angles(error[:, 3:])
        return error

    def value(self, i: int, pose: np.ndarray) -> float:
        """l^v_i of the pose (6,) at step i: 0 unless i is a via step."""
        (where,) = np.nonzero(self.steps == i)
        if not len(where):
            return 0.0
        return float(via_point_term(self.scale, pose, self.poses[where[0]], self.w_pose))

    def per_step(self, horizon: int) -> tuple[np.ndarray, np.ndarray]:
        """The term as arrays over steps 0..N: via poses (N+1, 6) and scales (N+1,), zero
        away from the via steps (for the environment's compiled step)."""
        poses, scales = np.zeros((horizon + 1, 6)), np.zeros(horizon + 1)
        poses[self.steps], scales[self.steps] = self.poses, self.scale
        return poses, scales


class TrackingCost:
    """Eq. (7) around a reference pose trajectory p* (N+1, 6) and its velocity pdot* (N+1, 6),
    plus the joint-range term ``joint_range`` where one is given (:meth:`for_reference` builds
    it from the task). With it, every method that scores states needs their joint positions.
    ``via_points`` (:class:`ViaPointCost`) adds the via-point term where given.
    """

    def __init__(
        self,
        weights: CostWeights,
        reference_poses: np.ndarray,
        reference_pose_velocities: np.ndarray,
        timestep: float,
        joint_range: JointRangeBarrier | None = None,
        via_points: ViaPointCost | None = None,
    ) -> None:
        self.weights = weights
        self.joint_range = joint_range
        self.via_points = via_points
        self.reference_poses = np.asarray(reference_poses, dtype=float)
        self.reference_pose_velocities = np.asarray(reference_pose_velocities, dtype=float)
        if self.reference_poses.shape != self.reference_pose_velocities.shape or (
            self.reference_poses.ndim != 2 or self.reference_poses.shape[1] != 6
        ):
            raise ValueError(
                "reference poses and pose velocities must both have shape (N+1, 6), got "
                f"{self.reference_poses.shape} and {self.reference_pose_velocities.shape}"
            )
        self.timestep = timestep
        self.horizon = len(self.reference_poses) - 1

    @classmethod
    def for_reference(
        cls, reference: ReferenceTrajectory, weights: CostWeights | None = None
    ) -> TrackingCost:
        """The cost of ``reference``'s task: eq. (7) around its poses (``weights``, the task's
        by default) and, unless the task's ``joint_range_weight`` is 0, the joint-range term
        with the task's margin around its start posture (the IK of p0; a reference cut to a
        later start must keep this start posture, so that its cost stays the same). The task's
        via points give the via-point term where ``via_point_weight`` > 0."""
        task = reference.task
        weights = task.weights if weights is None else weights
        joint_range = None
        if task.joint_range_weight > 0:
            joint_range = JointRangeBarrier.for_start(
                reference.start_ik.joint_positions,
                task.joint_range_margin,
                task.joint_range_weight,
                task.timestep,
            )
        via_points = None
        if task.via_points and task.via_point_weight > 0:
            via_points = ViaPointCost(
                steps=np.array(task.via_steps),
                poses=np.array([point.pose for point in task.via_points]),
                scale=0.5 * task.timestep * task.via_point_weight,
                w_pose=weights.pose,
            )
        return cls(
            weights,
            reference.poses,
            reference.pose_velocities,
            task.timestep,
            joint_range,
            via_points,
        )

    def via_point(self, i: int, pose: np.ndarray) -> float:
        """l^v_i of the pose (6,) at step i (0 where the cost has no via-point term there)."""
        return 0.0 if self.via_points is None else self.via_points.value(i, pose)

    def _joint_positions(self, joint_positions: np.ndarray | None, count: int) -> np.ndarray:
        """``joint_positions`` as ``count`` configurations (count, 7), checked."""
        if joint_positions is None:
            raise ValueError(
                "this cost has a joint-range term (the task's joint_range_weight > 0): pass "
                "joint_positions, the q of the states scored"
            )
        positions = np.asarray(joint_positions, dtype=float).reshape(
            -1, len(self.joint_range.lower)
        )
        if len(positions) != count:
            raise ValueError(
                f"expected {count} joint configurations (7 positions each), got "
                f"{np.shape(joint_positions)}"
            )
        return positions

    def _joint_range_sum(self, joint_positions: np.ndarray | None, count: int) -> float:
        """The joint-range term summed over ``count`` configurations; 0 where there is none."""
        if self.joint_range is None:
            return 0.0
        return float(np.sum(self.joint_range.values(self._joint_positions(joint_positions, count))))

    def pose_errors(self, poses: np.ndarray, steps: np.ndarray | slice = slice(None)) -> np.ndarray:
        """p - p* for poses at the given steps, Euler-angle rows wrapped to (-pi, pi]."""
        error = poses - self.reference_poses[steps]
        error[..., 3:] = wrap_angles(error[..., 3:])
        return error

    def stage(
        self,
        i: int,
        pose: np.ndarray,
        pose_velocity: np.ndarray,
        torque_rate: np.ndarray,
        joint_positions: np.ndarray | None = None,
    ) -> CostTerms:
        """l_i: the stage cost of step i (0 <= i < N) with its terms (``joint_positions`` q_i
        is needed where the cost has a joint-range term), the via-point term included."""
        terms = self.stage_from_errors(
            self.pose_errors(pose, i),
            pose_velocity - self.reference_pose_velocities[i],
            torque_rate,
            joint_positions,
        )
        if self.via_points is None:
            return terms
        return replace(terms, via_point=self.via_point(i, np.asarray(pose, dtype=float)))

    def stage_from_errors(
        self,
        pose_error: np.ndarray,
        velocity_error: np.ndarray,
        torque_rate: np.ndarray,
        joint_positions: np.ndarray | None = None,
    ) -> CostTerms:
        """l_i from the errors e_i = p_i - p*_i (wrapped, :meth:`pose_errors`) and
        ev_i = pdot_i - pdot*_i, for callers that have them already (the environment observes
        them), and q_i for the joint-range term. The via-point term, a function of the pose
        itself, is not in it: add :meth:`via_point`."""
        w = self.weights
        return CostTerms(
            *stage_terms(
                0.5 * self.timestep,
                np.asarray(pose_error, dtype=float),
                np.asarray(velocity_error, dtype=float),
                np.asarray(torque_rate, dtype=float),
                w.pose,
                w.velocity,
                w.torque_rate,
            ),
            joint_range=self._joint_range_sum(joint_positions, 1),
        )

    def terminal(
        self, pose: np.ndarray, pose_velocity: np.ndarray, joint_positions: np.ndarray | None = None
    ) -> CostTerms:
        """l_N: the terminal cost (no torque-rate term; no via point lies at N)."""
        n = self.horizon
        return self.stage_from_errors(
            self.pose_errors(pose, n),
            pose_velocity - self.reference_pose_velocities[n],
            _NO_CONTROL,
            joint_positions,
        )

    def trajectory_terms(
        self,
        poses: np.ndarray,
        pose_velocities: np.ndarray,
        torque_rates: np.ndarray,
        joint_positions: np.ndarray | None = None,
    ) -> CostTerms:
        """The terms of J summed over a whole trajectory (poses (N+1, 6), controls (N, 7),
        joint positions (N+1, 7) where the cost has a joint-range term), the via-point term
        included."""
        self._check_lengths(poses, torque_rates)
        w, half_ts = self.weights, 0.5 * self.timestep
        pose_error = self.pose_errors(poses)
        velocity_error = pose_velocities - self.reference_pose_velocities
        return CostTerms(
            pose=half_ts * float(np.sum(w.pose * pose_error**2)),
            velocity=half_ts * float(np.sum(w.velocity * velocity_error**2)),
            torque_rate=half_ts * float(np.sum(w.torque_rate * torque_rates**2)),
            joint_range=self._joint_range_sum(joint_positions, len(poses)),
            via_point=self._via_point_sum(poses),
        )

    def _via_point_sum(self, poses: np.ndarray) -> float:
        via = self.via_points
        if via is None:
            return 0.0
        return via.scale * float(np.sum(via.w_pose * via.errors(poses[via.steps]) ** 2))

    def derivatives(
        self,
        kinematics: dict[str, np.ndarray],
        torque_rates: np.ndarray,
        joint_positions: np.ndarray | None = None,
    ) -> dict[str, np.ndarray]:
        """Gradients and Gauss-Newton Hessians of l_0..l_N with respect to x = [q, qd, tau], u.

        ``kinematics`` is :meth:`ArmKinematics.trajectory_derivatives` along the N+1 states.
        The residuals r = [e, ev] have Jacobians dr/dq = [d_pose_dq; d_velocity_dq] and
        dr/dqd = [0; J]; the Hessian is Ts (dr/dx)' W (dr/dx), the residuals' own curvature
        omitted (Gauss-Newton, as Crocoddyl does for residual costs). The joint-range term
        (which needs ``joint_positions`` (N+1, 7)) adds its exact gradient to the q rows of
        ``lx`` and its exact, diagonal Hessian to ``lxx``. Returns ``lx`` (N+1, 21),
        ``lxx`` (N+1, 21, 21), ``lu`` (N, 7), ``luu`` (N, 7, 7), ``lux`` (N, 7, 21).
        """
        poses = kinematics["pose"]
        self._check_lengths(poses, torque_rates)
        jacobian = kinematics["jacobian"]
        count, nv = jacobian.shape[0], jacobian.shape[2]
        residual = np.concatenate(
            [self.pose_errors(poses), kinematics["pose_velocity"] - self.reference_pose_velocities],
            axis=1,
        )
        # The residuals depend on (q, qd) only: their Jacobian's nonzero block (T, 12, 14).
        residual_jacobian = np.zeros((count, 12, 2 * nv))
        residual_jacobian[:, :6, :nv] = kinematics["d_pose_dq"]
        residual_jacobian[:, 6:, :nv] = kinematics["d_velocity_dq"]
        residual_jacobian[:, 6:, nv:] = jacobian
        weight = self.timestep * np.concatenate([self.weights.pose, self.weights.velocity])
        weighted_transpose = np.swapaxes(residual_jacobian, 1, 2) * weight  # (dr/dx)' W
        lx = np.zeros((count, 3 * nv))
        lx[:, : 2 * nv] = (weighted_transpose @ residual[..., None])[..., 0]
        lxx = np.zeros((count, 3 * nv, 3 * nv))
        lxx[:, : 2 * nv, : 2 * nv] = weighted_transpose @ residual_jacobian
        if self.joint_range is not None:
            positions = self._joint_positions(joint_positions, count)
            lx[:, :nv] += self.joint_range.gradient(positions)
            diagonal = np.arange(nv)
            lxx[:, diagonal, diagonal] += self.joint_range.hessian_diagonal(positions)
        if self.via_points is not None:
            via = self.via_points
            d_pose = kinematics["d_pose_dq"][via.steps]  # (V, 6, nv)
            weighted = np.swapaxes(d_pose, 1, 2) * (2 * via.scale * via.w_pose)  # (V, nv, 6)
            lx[via.steps, :nv] += (weighted @ via.errors(poses[via.steps])[..., None])[..., 0]
            lxx[via.steps, :nv, :nv] += weighted @ d_pose
        w3 = self.timestep * self.weights.torque_rate
        return {
            "lx": lx,
            "lxx": lxx,
            "lu": torque_rates * w3,
            "luu": np.broadcast_to(np.diag(w3), (len(torque_rates), nv, nv)).copy(),
            "lux": np.zeros((len(torque_rates), nv, 3 * nv)),
        }

    def _check_lengths(self, poses: np.ndarray, torque_rates: np.ndarray) -> None:
        if len(poses) != self.horizon + 1 or len(torque_rates) != self.horizon:
            raise ValueError(
                f"expected {self.horizon + 1} poses and {self.horizon} torque rates for a "
                f"horizon of {self.horizon}, got {len(poses)} and {len(torque_rates)}"
            )


def trajectory_cost(
    cost: TrackingCost, kinematics: ArmKinematics, states: np.ndarray, torque_rates: np.ndarray
) -> CostTerms:
    """J of eq. (7) for states (N+1, 21) and controls (N, 7), with its terms (the joint-range
    term's included where ``cost`` has one)."""
    nv = kinematics.model.nv
    poses, pose_velocities = kinematics.trajectory(states[:, :nv], states[:, nv : 2 * nv])
    return cost.trajectory_terms(poses, pose_velocities, torque_rates, states[:, :nv])
