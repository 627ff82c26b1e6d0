"""Damped least-squares inverse kinematics (paper eq. 3, Table II).

The iteration's arithmetic (J J^T, the Cholesky solve, J^T x, the residual norm and the
rotation error of :func:`mybot_env.kinematics.rotation_error`) runs in compiled loops with a
fixed order of operations, not through BLAS or LAPACK, whose kernels (and so whose round-off)
differ per CPU: the iterates, and so the iterations a pose takes, are the same on every BLAS
kernel.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from mybot_env.kinematics import ArmKinematics, posture_error
from mybot_env.linalg import minimum_norm_step, norm
from mybot_env.self_motion import nearest_on_self_motion


class InverseKinematicsError(RuntimeError):
    """The damped least-squares iteration did not reach the requested posture."""

    def __init__(self, message: str, residual: float, iterations: int) -> None:
        super().__init__(message)
        self.residual = residual
        self.iterations = iterations


@dataclass(frozen=True)
class InverseKinematicsResult:
    """Joint positions reaching a pose, the final posture-error norm and the iterations used."""

    joint_positions: np.ndarray
    residual: float
    iterations: int


def solve_inverse_kinematics(
    kinematics: ArmKinematics,
    target_pose: np.ndarray,
    initial_q: np.ndarray,
    joint_ranges: np.ndarray,
    damping: float = 0.001,
    max_iterations: int = 10_000,
    tolerance: float = 1e-6,
    nearest_to_seed: bool = False,
) -> InverseKinematicsResult:
    """Iterate eq. (3), q <- q + J^T (J J^T + lambda^2 I)^-1 Delta p, until |Delta p| < tolerance.

    The 6x6 system is solved by a Cholesky factorization (J J^T + lambda^2 I is symmetric
    positive definite; the paper uses LDL^T), in the compiled loops of
    :func:`_damped_least_squares_step`. After each update q is projected onto ``joint_ranges``
    (nv, 2), which keeps ELY at q4 <= 0 as the paper requires. The residual is |Delta p|
    (:func:`posture_error_norm`).

    With ``nearest_to_seed`` the converged posture then walks along the arm's self-motion to
    the posture nearest ``initial_q`` that reaches the pose inside the ranges
    (:func:`mybot_env.self_motion.nearest_on_self_motion`): the answer no longer depends on
    where the damped iteration happened to stop, which on some poses varies with the CPU's
    round-off. ``residual`` is then the final posture error (below 1e-12) and ``iterations``
    counts both stages.

    Raises
    ------
    InverseKinematicsError
        If the residual is still above ``tolerance`` after ``max_iterations`` (an unreachable
        target, or one outside the joint ranges), or if J J^T + lambda^2 I is not positive
        definite (a zero ``damping`` at a singular Jacobian, or a Jacobian that is not finite);
        it carries the residual and iteration count.
    """
    target_pose = np.asarray(target_pose, dtype=float)
    if target_pose.shape != (6,) or not np.all(np.isfinite(target_pose)):
        raise ValueError(f"target_pose must be 6 finite numbers, got {target_pose!r}")
    lower = np.ascontiguousarray(joint_ranges[:, 0], dtype=float)
    upper = np.ascontiguousarray(joint_ranges[:, 1], dtype=float)
    q = np.clip(np.asarray(initial_q, dtype=float), lower, upper)
    for iteration in range(max_iterations + 1):
        error = posture_error(kinematics, q, target_pose)
        residual = posture_error_norm(error)
        if residual < tolerance:
            if not nearest_to_seed:
                return InverseKinematicsResult(q, residual, iteration)
            return _nearest_to_seed(kinematics, target_pose, q, initial_q, joint_ranges, iteration)
        if iteration == max_iterations:
            break
        if not _damped_least_squares_step(
            kinematics.jacobian(q), error, float(damping) ** 2, lower, upper, q
        ):
            raise InverseKinematicsError(
                f"inverse kinematics towards pose {np.array2string(target_pose, precision=4)}: "
                f"J J^T + lambda^2 I is not positive definite at iteration {iteration} (damping "
                f"{damping}); the Jacobian is singular or not finite there: use a positive "
                "damping and a finite initial q.",
                residual,
                iteration,
            )
    raise InverseKinematicsError(
        f"inverse kinematics did not reach pose {np.array2string(target_pose, precision=4)}: "
        f"posture error {residual:.3e} > tolerance {tolerance:.1e} after {max_iterations} "
        "iterations. The target may be out of reach (the arm is 0.45 m long from the shoulder "
        "at [0, 0.1, 0]) or need joints outside their ranges; try another target or initial q.",
        residual,
        max_iterations,
    )


def _nearest_to_seed(
    kinematics: ArmKinematics,
    target_pose: np.ndarray,
    q: np.ndarray,
    seed: np.ndarray,
    joint_ranges: np.ndarray,
    iterations: int,
) -> InverseKinematicsResult:
    """The self-motion walk after the damped iteration converged at q."""
    seed = np.clip(np.asarray(seed, dtype=float), joint_ranges[:, 0], joint_ranges[:, 1])
    try:
        q, steps = nearest_on_self_motion(kinematics, target_pose, q, seed, joint_ranges)
    except ValueError as error:
        raise InverseKinematicsError(
            f"inverse kinematics reached pose {np.array2string(target_pose, precision=4)} but "
            f"could not move to the posture nearest the seed: {error}",
            posture_error_norm(posture_error(kinematics, q, target_pose)),
            iterations,
        ) from error
    residual = posture_error_norm(posture_error(kinematics, q, target_pose))
    return InverseKinematicsResult(q, residual, iterations + steps)


def posture_error_norm(error: np.ndarray) -> float:
    """|Delta p|, the Euclidean norm of a posture error (6,), as the square root of its squares
    summed in index order (:func:`mybot_env.linalg.norm`)."""
    return float(norm(np.ascontiguousarray(error, dtype=float)))


@numba.njit(cache=True)
def _damped_least_squares_step(jacobian, error, damping_squared, lower, upper, q):
    """One step of eq. (3) in place: q <- clip(q + J^T (J J^T + lambda^2 I)^-1 Delta p, lower,
    upper), with J = ``jacobian`` (6, n), Delta p = ``error`` (6,) and lambda^2 =
    ``damping_squared``, by :func:`mybot_env.linalg.minimum_norm_step`. Returns False, with q
    untouched, where J J^T + lambda^2 I is not positive definite."""
    n = jacobian.shape[1]
    step = np.empty(n)
    if not minimum_norm_step(jacobian, error, damping_squared, np.arange(n), step):
        return False
    for k in range(n):
        q[k] = min(max(q[k] + step[k], lower[k]), upper[k])
    return True
