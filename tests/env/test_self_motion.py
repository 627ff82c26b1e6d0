"""The posture nearest a seed along the self-motion, and the reach env that uses it (v1)."""

import json
import os
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest

from mybot_env.arm_parameters import JOINT_RANGES
from mybot_env.envs.mybot_reach import HAND_PITCH_SPREAD, START_JOINT_BOX, TARGET_JOINT_BOX
from mybot_env.inverse_kinematics import InverseKinematicsError, solve_inverse_kinematics
from mybot_env.kinematics import ArmKinematics, posture_error
from mybot_env.reference import compute_reference, initial_guess
from mybot_env.registration import PORTABLE_REACH_ENV_ID, PORTABLE_VIA_POINT_ENV_ID
from mybot_env.self_motion import (
    POSE_TOLERANCE,
    _free_joint_correction,
    nearest_on_self_motion,
    null_direction,
)
from mybot_env.task import Task


@pytest.fixture(scope="module")
def kinematics(model):
    return ArmKinematics(model)


def drawn_poses(kinematics, count, seed=3):
    """Poses of joint configurations drawn as the reach env draws them (its boxes, the wrist
    pitch kept near hanging, kept if eq. (3)'s iteration reaches them from the IK seed within
    200 iterations), each with its IK seed and the posture where that iteration stopped."""
    rng = np.random.default_rng(seed)
    poses = []
    while len(poses) < count:
        box, ik_seed = (
            (START_JOINT_BOX, np.zeros(7)) if len(poses) % 2 else (TARGET_JOINT_BOX, None)
        )
        ik_seed = initial_guess(Task()) if ik_seed is None else ik_seed
        q = rng.uniform(box[:, 0], box[:, 1])
        hand_pitch = rng.uniform(-HAND_PITCH_SPREAD, HAND_PITCH_SPREAD)
        q[5] = np.clip(hand_pitch - q[0] - q[3], *JOINT_RANGES[5])  # WRY = pitch - SHY - ELY
        pose = kinematics.pose(q)
        try:
            iterated = solve_inverse_kinematics(kinematics, pose, ik_seed, JOINT_RANGES, 1e-3, 200)
        except InverseKinematicsError:
            continue
        poses.append((q, pose, ik_seed, iterated.joint_positions))
    return poses


def test_null_direction_is_the_svd_null_vector(kinematics):
    """The cofactor vector spans the SVD's null space (up to its arbitrary sign), for random
    Jacobians and the arm's."""
    rng = np.random.default_rng(0)
    jacobians = [rng.normal(size=(6, 7)) for _ in range(5)]
    jacobians += [kinematics.jacobian(rng.uniform(*JOINT_RANGES.T)) for _ in range(5)]
    for jacobian in jacobians:
        direction = null_direction(jacobian)
        singular = np.linalg.svd(jacobian)[2][-1]
        np.testing.assert_allclose(direction * np.sign(direction @ singular), singular, atol=1e-12)
        np.testing.assert_allclose(jacobian @ direction, 0.0, atol=1e-14)


def test_straight_elbow_at_its_range_is_a_singularity_where_the_walk_stops(kinematics):
    """At ELY = 0 with SHZ and WRZ turned alike their axes align: J has two equal columns and no
    single null direction, so null_direction refuses it and the walk stays where it starts."""
    q = np.array([0.25, 0.43, 0.03, 0.0, 0.03, -0.08, 0.1])
    pose = kinematics.pose(q)
    with pytest.raises(ValueError, match="rank deficient"):
        null_direction(kinematics.jacobian(q))
    walked, steps = nearest_on_self_motion(kinematics, pose, q, np.zeros(7), JOINT_RANGES)
    np.testing.assert_array_equal(walked, q)
    assert steps == 0
    with pytest.raises(ValueError, match=r"m x \(m \+ 1\) Jacobian"):
        null_direction(np.ones((6, 6)))


def _lstsq_correction(jacobian, error, q, lower, upper):
    """The least-squares correction on the free joints as numpy's lstsq gives it (SVD): a joint
    at a range that the correction pushes further out is held, until none is."""
    free = np.ones(len(q), dtype=bool)
    while True:
        correction = np.zeros(len(q))
        correction[free] = np.linalg.lstsq(jacobian[:, free], error, rcond=None)[0]
        pushing = ((q <= lower) & (correction < 0)) | ((q >= upper) & (correction > 0))
        if not pushing.any():
            return correction, free.sum()
        free &= ~pushing


def test_free_joint_correction_is_numpys_least_squares():
    """Minimum-norm with 6 and 7 free joints, least squares with fewer: numpy's lstsq to
    round-off, holding the joints at a range that the correction pushes out."""
    rng = np.random.default_rng(4)
    lower, upper = np.full(7, -1.0), np.full(7, 1.0)
    free_counts = set()
    for trial in range(40):
        jacobian, error = rng.normal(size=(6, 7)), rng.normal(size=6)
        q = rng.uniform(-0.5, 0.5, 7)
        at_range = rng.choice(7, size=trial % 5, replace=False)
        q[at_range] = np.where(rng.random(len(at_range)) < 0.5, lower[at_range], upper[at_range])
        expected, free = _lstsq_correction(jacobian, error, q, lower, upper)
        correction = np.empty(7)
        assert _free_joint_correction(jacobian, error, q, lower, upper, correction)
        np.testing.assert_allclose(correction, expected, rtol=0, atol=1e-11)
        free_counts.add(int(free))
    assert {7, 6} <= free_counts and min(free_counts) < 6


def test_walk_from_two_points_of_one_self_motion_ends_at_one_posture(kinematics):
    """Path independence: from the drawn configuration and from where eq. (3)'s iteration
    stopped (two different points of the same curve), the walk ends at the same posture."""
    for drawn, pose, seed, iterated in drawn_poses(kinematics, 6):
        assert np.abs(iterated - drawn).max() > 1e-3  # really two different starting points
        from_drawn, _ = nearest_on_self_motion(kinematics, pose, drawn, seed, JOINT_RANGES)
        from_iterated, _ = nearest_on_self_motion(kinematics, pose, iterated, seed, JOINT_RANGES)
        np.testing.assert_allclose(from_drawn, from_iterated, atol=1e-8)


def test_walk_ends_on_the_pose_at_a_local_minimum_of_the_distance(kinematics):
    """The end point reaches the pose, and stepping along the curve either way (and returning
    to the pose by plain Gauss-Newton, independent of the walk's own code) moves farther away."""
    for drawn, pose, seed, _ in drawn_poses(kinematics, 6, seed=11):
        q, _ = nearest_on_self_motion(kinematics, pose, drawn, seed, JOINT_RANGES)
        assert np.linalg.norm(posture_error(kinematics, q, pose)) < POSE_TOLERANCE
        assert np.all(q >= JOINT_RANGES[:, 0]) and np.all(q <= JOINT_RANGES[:, 1])
        assert np.linalg.norm(q - seed) <= np.linalg.norm(drawn - seed)
        tangent = null_direction(kinematics.jacobian(q))
        for step in (-1e-3, 1e-3):
            neighbour = q + step * tangent
            for _ in range(20):
                jacobian = kinematics.jacobian(neighbour)
                neighbour = neighbour + np.linalg.pinv(jacobian) @ posture_error(
                    kinematics, neighbour, pose
                )
            assert np.linalg.norm(posture_error(kinematics, neighbour, pose)) < 1e-12
            assert np.linalg.norm(neighbour - seed) > np.linalg.norm(q - seed)


def test_walk_stops_at_a_joint_range(kinematics):
    """A posture beyond ELY's range (q4 <= 0) pulls the elbow-free self-motion to a range or a
    minimum inside: the end point never leaves the ranges."""
    for drawn, pose, _, _ in drawn_poses(kinematics, 4, seed=5):
        outside = drawn + np.array([0.0, 0.0, 3.0, 0.0, 3.0, 0.0, 3.0])
        q, _ = nearest_on_self_motion(kinematics, pose, drawn, outside, JOINT_RANGES)
        assert np.all(q >= JOINT_RANGES[:, 0]) and np.all(q <= JOINT_RANGES[:, 1])
        assert np.linalg.norm(posture_error(kinematics, q, pose)) < POSE_TOLERANCE


def test_ik_nearest_to_seed_is_not_where_the_iteration_stopped(kinematics):
    _, pose, seed, _ = drawn_poses(kinematics, 1, seed=7)[0]
    plain = solve_inverse_kinematics(kinematics, pose, seed, JOINT_RANGES)
    nearest = solve_inverse_kinematics(kinematics, pose, seed, JOINT_RANGES, nearest_to_seed=True)
    assert nearest.iterations > plain.iterations and nearest.residual < POSE_TOLERANCE
    assert np.linalg.norm(nearest.joint_positions - seed) < np.linalg.norm(
        plain.joint_positions - seed
    )


def test_task_refuses_a_non_boolean_choice_of_ik():
    with pytest.raises(ValueError, match="ik_nearest_to_seed must be True or False"):
        Task(ik_nearest_to_seed="yes")


def test_v1_observation_names_the_reference_the_env_tracks():
    """The DDP expert rebuilds an episode's reference from the observed poses: on v1 that
    rebuild must use v1's IK too."""
    env = gym.make(PORTABLE_REACH_ENV_ID)
    observation, _ = env.reset(seed=200_000)
    unwrapped = env.unwrapped
    task = type(unwrapped).task_from_observation(Task.paper(), observation[34:])
    assert task.ik_nearest_to_seed
    rebuilt = compute_reference(unwrapped.model, task)
    np.testing.assert_array_equal(rebuilt.states, unwrapped.reference.states)
    env.close()


SEEDS_THAT_MOVE_ON_V0 = (200_000, 200_002, 200_032)
"""Test reaches whose v0 start posture moved by 0.2 rad and more between OpenBLAS's default
and its Nehalem kernels on an AMD EPYC (AVX2), as it did between that machine and an
AVX-512 one, while eq. (3)'s iteration ran through BLAS: their IK presses against the joint
ranges, where its end point moves with any round-off."""

_RESET_DIGEST = """
import json, sys, gymnasium as gym, mybot_env
env = gym.make(sys.argv[1]); rows = []
for seed in map(int, sys.argv[2:]):
    env.reset(seed=seed); u = env.unwrapped
    rows.append([*u.task.start_pose, *u.task.target_pose, *u.reference.states[0],
                 *u.reference.states[-1]])
print(json.dumps(rows))
"""


def reset_digest(env_id: str, seeds, **environment: str) -> np.ndarray:
    """Each seed's poses and first and last reference state, from a fresh interpreter."""
    completed = subprocess.run(
        [sys.executable, "-c", _RESET_DIGEST, env_id, *map(str, seeds)],
        env={**os.environ, **environment},
        capture_output=True,
        text=True,
        check=True,
    )
    return np.array(json.loads(completed.stdout))


@pytest.mark.parametrize(
    ("env_id", "seeds"),
    [(PORTABLE_REACH_ENV_ID, SEEDS_THAT_MOVE_ON_V0), (PORTABLE_VIA_POINT_ENV_ID, (0, 2))],
)
def test_v1_draws_the_same_tasks_with_other_blas_kernels(env_id, seeds):
    """Other matrix kernels (other round-off, as on another CPU) leave every v1 task as it is:
    poses and reference to 1e-9. (Via-point seed 0 is docs/results.md's task; on v0 it drew three
    via points on one CPU and two on another.)"""
    default = reset_digest(env_id, seeds)
    other = reset_digest(env_id, seeds, OPENBLAS_CORETYPE="Nehalem")
    np.testing.assert_allclose(other, default, rtol=0, atol=1e-9)
