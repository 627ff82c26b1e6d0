"""The arm's self-motion: the posture nearest a given one among all that reach a pose.

A pose fixes six coordinates of the seven joints, so the postures that reach it form a curve,
the self-motion. Damped least squares (eq. 3) stops at whichever point of the curve its path
meets first. Where the iteration presses against the joint ranges for many steps, that point
moves with the smallest perturbation of its arithmetic (moving its seed by 1e-12 is enough),
and so with anything that changes its round-off from one machine to another.

:func:`nearest_on_self_motion` removes that dependence. From any point of the curve it walks
along the curve, inside the ranges, to the posture nearest ``posture`` (a local minimum of
|q - posture| on the curve, where the curve's tangent is orthogonal to q - posture, or the
point where a joint range stops the walk). Each step moves along the null direction of the
Jacobian by the tangent component of ``posture - q`` over its secant slope along the curve (a
Newton step in one dimension, at most :data:`MAX_STEP`), and returns to the pose by
Gauss-Newton; a step is kept only if it comes nearer (or the wanted step is below
:data:`LOCAL_STEP`), and is halved otherwise. Two starting points in the same basin end at the
same posture to about :data:`STEP_TOLERANCE`; at the wrist's singularity (WRY = pi/2), where
the curve branches, two nearby starting points can end in different basins.

The walk's linear algebra (the null direction from the Jacobian's cofactors, the least-squares
returns through Cholesky factorizations, its dot products and norms) runs in compiled loops
with a fixed order of operations (:mod:`mybot_env.linalg`), not through BLAS or LAPACK, whose
kernels differ per CPU: its steps, and so its end point, are the same bit for bit with every
BLAS kernel.
"""

from __future__ import annotations

import numba
import numpy as np

from mybot_env.kinematics import ArmKinematics, posture_error
from mybot_env.linalg import (
    cholesky_factor,
    cholesky_solve,
    determinant,
    dot,
    minimum_norm_step,
    norm,
)

MAX_STEP = 0.2
"""Largest move (rad) along the self-motion per step, so each return to the pose is short."""

STEP_TOLERANCE = 1e-10
"""The walk ends when the tangent component of posture - q is below this (rad)."""

POSE_TOLERANCE = 1e-12
"""Posture error (m, rad) each return to the pose reaches; far below any IK tolerance, so the
end point does not depend on where a looser iteration stopped."""

RETURN_ITERATIONS = 30
"""Gauss-Newton iterations allowed to return to the pose after one step along the curve."""

LOCAL_STEP = 1e-4
"""Where the wanted step is below this (rad), the walk is at a smooth minimum's doorstep: the
tangent model is exact to round-off there and a step is kept without comparing distances
(their change, about step^2, is below the resolution of a float)."""

SLOPE_RANGE = (0.05, 20.0)
"""Bounds on the secant slope of the tangent component along the curve."""

SECANT_STEP = 1e-8
"""Steps (rad) below this leave the secant slope as it is (their difference is round-off)."""

HALVINGS = 40
"""How often a step that does not come nearer is halved before the walk stops."""

RANK_TOLERANCE = 1e-12
"""A Jacobian whose cofactor vector (:func:`_cofactor_direction`) is shorter than this fraction
of the product of its row norms (Hadamard's bound on that length) counts as rank deficient:
its null space is more than one direction and its cofactors are round-off."""


def null_direction(jacobian: np.ndarray) -> np.ndarray:
    """Unit vector spanning the null space of the 6 x 7 geometric Jacobian: the tangent of
    the self-motion, of either sign (:func:`_cofactor_direction`).

    Raises
    ------
    ValueError
        If ``jacobian`` is not m x (m + 1), or is rank deficient (:data:`RANK_TOLERANCE`) or
        not finite.
    """
    jacobian = np.asarray(jacobian, dtype=float)
    if jacobian.ndim != 2 or jacobian.shape[1] != jacobian.shape[0] + 1:
        raise ValueError(
            f"null_direction needs an m x (m + 1) Jacobian (6 x 7 for the arm), got shape "
            f"{jacobian.shape}"
        )
    direction = _tangent(jacobian)
    if direction is None:
        raise ValueError(
            "the Jacobian is rank deficient or not finite: the posture is at a singularity, "
            "where the self-motion has no single direction; pass the Jacobian of another posture"
        )
    return direction


def _tangent(jacobian: np.ndarray) -> np.ndarray | None:
    """:func:`null_direction` of an m x (m + 1) Jacobian, or None where it is rank deficient."""
    direction = np.empty(jacobian.shape[1])
    relative_length = _cofactor_direction(np.ascontiguousarray(jacobian), direction)
    return direction if relative_length > RANK_TOLERANCE else None


@numba.njit(cache=True)
def _cofactor_direction(jacobian: np.ndarray, direction: np.ndarray) -> float:
    """``direction`` (m + 1,) <- n / |n| with n_k = (-1)^k det(J without column k), J =
    ``jacobian`` (m, m + 1), each determinant by Gaussian elimination with partial pivoting;
    returns |n| / prod_i |J_i|, or 0.0 where n is zero or not finite (J rank deficient, or not
    finite), ``direction`` then left unnormalized."""
    # J n = 0: (J n)_i is the cofactor expansion of J with its row i put on top, a matrix with
    # two equal rows; n != 0 exactly when J has full row rank.
    rows, columns = jacobian.shape
    minor = np.empty((rows, rows))
    for k in range(columns):
        for i in range(rows):
            for j in range(rows):
                minor[i, j] = jacobian[i, j if j < k else j + 1]
        direction[k] = determinant(minor) if k % 2 == 0 else -determinant(minor)
    length = norm(direction)
    if not length > 0.0:
        return 0.0
    bound = 1.0
    for i in range(rows):
        bound *= norm(jacobian[i])
    for k in range(columns):
        direction[k] /= length
    return length / bound


def nearest_on_self_motion(
    kinematics: ArmKinematics,
    target_pose: np.ndarray,
    q: np.ndarray,
    posture: np.ndarray,
    joint_ranges: np.ndarray,
    max_iterations: int = 500,
) -> tuple[np.ndarray, int]:
    """Walk from ``q`` (which reaches ``target_pose``) along the self-motion to the posture
    nearest ``posture`` within ``joint_ranges`` (nv, 2); return it and the steps taken.

    ``q`` should come from a converged IK; the walk keeps only postures that reach the pose to
    :data:`POSE_TOLERANCE`. It stops at a posture whose Jacobian is rank deficient
    (:data:`RANK_TOLERANCE`; the straight elbow at its range ELY = 0, where the axes of SHZ and
    WRZ align), where the self-motion branches.

    Raises
    ------
    ValueError
        If the walk has not ended after ``max_iterations`` steps.
    """
    lower, upper = joint_ranges[:, 0], joint_ranges[:, 1]
    start = np.asarray(q, dtype=float)
    # Back onto the pose to POSE_TOLERANCE; where a range stops that (rare: q pressed against
    # a range by the damped iteration), the walk starts from q itself and its first kept step
    # returns to the pose.
    q = _returned_to_pose(kinematics, target_pose, start, lower, upper)
    if q is None:
        q = start
    distance = norm(q - posture)
    tangent: np.ndarray | None = None
    slope, previous = 1.0, None
    for iteration in range(max_iterations):
        direction = _tangent(kinematics.jacobian(q))
        if direction is None:
            return q, iteration  # a singularity: the curve branches, with no single tangent
        # Orient the tangent like the last one (the cofactors' sign is arbitrary), so that the
        # tangent component g of posture - q is one function along the curve.
        tangent = direction if tangent is None or dot(direction, tangent) >= 0.0 else -direction
        wanted = dot(tangent, posture - q)
        if previous is not None and abs(previous[1]) > SECANT_STEP:
            # g's slope along the curve is 1 on a straight self-motion and less where it
            # bends away from posture; its secant keeps the step from overshooting.
            slope = float(np.clip((previous[0] - wanted) / previous[1], *SLOPE_RANGE))
        step = float(np.clip(wanted / slope, *_step_interval(q, tangent, lower, upper)))
        if abs(step) < STEP_TOLERANCE:
            return q, iteration
        local = abs(step) < LOCAL_STEP
        for _ in range(HALVINGS):
            trial = _returned_to_pose(kinematics, target_pose, q + step * tangent, lower, upper)
            if trial is not None and (local or norm(trial - posture) < distance):
                break
            step /= 2.0
        else:
            return q, iteration  # no step comes nearer: a local minimum at a range or a kink
        previous = (wanted, step)
        q, distance = trial, norm(trial - posture)
    raise ValueError(
        f"the walk along the self-motion did not end in {max_iterations} steps "
        f"(last step {step:.2e} rad); raise max_iterations"
    )


def _step_interval(
    q: np.ndarray, tangent: np.ndarray, lower: np.ndarray, upper: np.ndarray
) -> tuple[float, float]:
    """The steps t, |t| <= MAX_STEP, for which q + t * tangent stays inside the ranges."""
    low, high = -MAX_STEP, MAX_STEP
    moving = np.abs(tangent) > 1e-12
    bounds = np.stack([(lower - q)[moving], (upper - q)[moving]]) / tangent[moving]
    low = max(low, float(np.max(bounds.min(axis=0), initial=-np.inf)))
    high = min(high, float(np.min(bounds.max(axis=0), initial=np.inf)))
    return (low, high) if low <= high else (0.0, 0.0)


def _returned_to_pose(
    kinematics: ArmKinematics,
    target_pose: np.ndarray,
    q: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
) -> np.ndarray | None:
    """Gauss-Newton from q back to the pose: the least-squares correction of the joints that
    are free (a joint at a range that the correction would push further out is held there;
    :func:`_free_joint_correction`), then projected onto the ranges; None unless it reaches
    POSE_TOLERANCE (or where the free joints' Jacobian is rank deficient)."""
    correction = np.empty(len(q))
    for _ in range(RETURN_ITERATIONS):
        error = posture_error(kinematics, q, target_pose)
        if norm(error) < POSE_TOLERANCE:
            return q
        if not _free_joint_correction(kinematics.jacobian(q), error, q, lower, upper, correction):
            return None
        q = np.clip(q + correction, lower, upper)
    return None


@numba.njit(cache=True)
def _free_joint_correction(
    jacobian: np.ndarray,
    error: np.ndarray,
    q: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    correction: np.ndarray,
) -> bool:
    """``correction`` (n,) <- the least-squares solution x of J_f x = e on the free joints f
    (zero on the others), J = ``jacobian`` (m, n), e = ``error`` (m,): the minimum-norm
    J_f^T (J_f J_f^T)^-1 e where at least m joints are free (J_f of full row rank;
    :func:`mybot_env.linalg.minimum_norm_step`), else (J_f^T J_f)^-1 J_f^T e by
    :func:`mybot_env.linalg.cholesky_factor` and ``cholesky_solve``. A joint leaves f where it
    sits at its range (``lower``, ``upper``) and x would push it further out; x is solved again
    until none does. Returns False where a normal matrix is not positive definite (J_f rank
    deficient, or not finite)."""
    rows, n = jacobian.shape
    free = np.ones(n, dtype=np.bool_)
    while True:
        joints = np.nonzero(free)[0]
        m = len(joints)
        correction[:] = 0.0
        if m >= rows:
            if not minimum_norm_step(jacobian, error, 0.0, joints, correction):
                return False
        else:
            normal, solution = np.empty((m, m)), np.empty((1, m))
            for a in range(m):
                for b in range(a + 1):
                    value = 0.0
                    for i in range(rows):
                        value += jacobian[i, joints[a]] * jacobian[i, joints[b]]
                    normal[a, b] = value
                value = 0.0
                for i in range(rows):
                    value += jacobian[i, joints[a]] * error[i]
                solution[0, a] = value
            factor = np.zeros((m, m))
            if not cholesky_factor(normal, 0.0, factor):
                return False
            cholesky_solve(factor, solution)
            for a in range(m):
                correction[joints[a]] = solution[0, a]
        pushing = False
        for k in range(n):
            if (q[k] <= lower[k] and correction[k] < 0.0) or (
                q[k] >= upper[k] and correction[k] > 0.0
            ):
                free[k] = False
                pushing = True
        if not pushing:
            return True
