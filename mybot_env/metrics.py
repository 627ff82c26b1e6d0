"""Figures of merit of a trajectory, as the paper reports them (Sec. V-B) and our benchmarks use."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from mybot_env.cost import TrackingCost
from mybot_env.kinematics import ArmKinematics


@dataclass(frozen=True)
class TrajectoryMetrics:
    """Scalar measures of one trajectory.

    ``cost`` is J of eq. (7) and ``pose_cost``, ``velocity_cost``, ``torque_rate_cost`` its
    three terms (W1, W2, W3); ``torque_change_total`` is sum_i sum_j |tau_j(i+1) - tau_j(i)| in
    N m (the paper's "total amount of torque change"); ``final_position_error`` is
    |p_N[:3] - pN[:3]| to the task's target in m (Fig. 4); ``path_length`` is the length of the
    end-effector path in m (Fig. 3).
    """

    cost: float
    pose_cost: float
    velocity_cost: float
    torque_rate_cost: float
    torque_change_total: float
    final_position_error: float
    path_length: float

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def position_error_norms(poses: np.ndarray, target_pose: np.ndarray) -> np.ndarray:
    """|p_i[:3] - pN[:3]| along a trajectory (the curve of the paper's Fig. 4)."""
    return np.linalg.norm(poses[:, :3] - target_pose[:3], axis=1)


def path_length(poses: np.ndarray) -> float:
    """Length in m of the polyline through the end-effector positions."""
    return float(np.sum(np.linalg.norm(np.diff(poses[:, :3], axis=0), axis=1)))


def trajectory_metrics(
    cost: TrackingCost,
    kinematics: ArmKinematics,
    states: np.ndarray,
    torque_rates: np.ndarray,
    target_pose: np.ndarray,
) -> TrajectoryMetrics:
    """Measure states (N+1, 21) reached under torque rates (N, 7) against ``cost``'s reference."""
    nv = kinematics.model.nv
    poses, pose_velocities = kinematics.trajectory(states[:, :nv], states[:, nv : 2 * nv])
    terms = cost.trajectory_terms(poses, pose_velocities, torque_rates, states[:, :nv])
    return TrajectoryMetrics(
        cost=terms.total,
        pose_cost=terms.pose,
        velocity_cost=terms.velocity,
        torque_rate_cost=terms.torque_rate,
        torque_change_total=float(np.abs(np.diff(states[:, 2 * nv :], axis=0)).sum()),
        final_position_error=float(position_error_norms(poses[-1:], target_pose)[0]),
        path_length=path_length(poses),
    )
