"""The arm's self-motion: the posture nearest a given one among all that reach a pose.

A pose fixes six coordinates of the seven joints, so the postures that reach it form a curve,
the self-motion. Damped least squares (eq. 3) stops at whichever point of the curve its path
meets first. Where the iteration presses against the joint ranges for many steps, that point
depends on the round-off of its matrix products: the same reach can start from postures 0.2
rad apart on two CPUs.

:func:`nearest_on_self_motion` removes that dependence. From any point of the curve it walks
along the curve, inside the ranges, to the posture nearest ``posture`` (a local minimum of
|q - posture| on the curve, where the curve's tangent is orthogonal to q - posture, or the
point where a joint range stops the walk). Each step moves along the null direction of the
Jacobian by the tangent component of ``posture - q`` over its secant slope along the curve (a
Newton step in one dimension, at most :data:`MAX_STEP`), and returns to the pose by
Gauss-Newton; a step is kept only if it comes nearer (or the wanted step is below
:data:`LOCAL_STEP`), and is halved otherwise. Two starting points in the same basin end at the
same posture to about :data:`STEP_TOLERANCE`. Of 1,101 poses drawn as the reach env draws
them, walks from eq. (3)'s end point and from its end point with the seed moved by 1e-12 ended
within 1.0e-10 rad on 1,100; on the other, at the wrist's singularity (WRY = pi/2, where the
curve branches), they ended in different basins.
"""

from __future__ import annotations

import numpy as np

from mybot_env.kinematics import ArmKinematics, posture_error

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


def null_direction(jacobian: np.ndarray) -> np.ndarray:
    """Unit vector spanning the null space of the 6 x 7 geometric Jacobian: the tangent of
    the self-motion (the right-singular vector of the smallest singular value)."""
    return np.linalg.svd(jacobian)[2][-1]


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
    :data:`POSE_TOLERANCE`.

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
    distance = float(np.linalg.norm(q - posture))
    tangent: np.ndarray | None = None
    slope, previous = 1.0, None
    for iteration in range(max_iterations):
        # Orient the tangent like the last one (an SVD's sign is arbitrary), so that the
        # tangent component g of posture - q is one function along the curve.
        direction = null_direction(kinematics.jacobian(q))
        tangent = direction if tangent is None or direction @ tangent >= 0.0 else -direction
        wanted = float(tangent @ (posture - q))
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
            if trial is not None and (local or np.linalg.norm(trial - posture) < distance):
                break
            step /= 2.0
        else:
            return q, iteration  # no step comes nearer: a local minimum at a range or a kink
        previous = (wanted, step)
        q, distance = trial, float(np.linalg.norm(trial - posture))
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
    are free (a joint at a range that the correction would push further out is held there),
    then projected onto the ranges; None unless it reaches POSE_TOLERANCE."""
    for _ in range(RETURN_ITERATIONS):
        error = posture_error(kinematics, q, target_pose)
        if np.linalg.norm(error) < POSE_TOLERANCE:
            return q
        jacobian = kinematics.jacobian(q)
        free = np.ones(len(q), dtype=bool)
        while True:
            correction = np.zeros(len(q))
            correction[free] = np.linalg.lstsq(jacobian[:, free], error, rcond=None)[0]
            pushing = ((q <= lower) & (correction < 0)) | ((q >= upper) & (correction > 0))
            if not pushing.any():
                break
            free &= ~pushing
        q = np.clip(q + correction, lower, upper)
    return None
