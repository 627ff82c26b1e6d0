"""A reset seed draws the same task, bit for bit, with every BLAS kernel.

A reach reset keeps a drawn configuration only if eq. (3)'s iteration reaches its pose within
``SAMPLING_IK_ITERATIONS``; on an erratic draw the iterations it takes move with round-off, so
that iteration runs without BLAS (:mod:`mybot_env.inverse_kinematics`). A via pose is the
forward kinematics of a posture drawn around the start posture that the self-motion walk
reaches, and a draw of via points is kept only if the minimum-jerk path through them stays
inside the joint ranges: the walk (:mod:`mybot_env.self_motion`) and the path
(:mod:`mybot_env.via_point_path`) run without BLAS or LAPACK too. The tasks of a few seeds are
pinned to stored values (``data/task_sampling.json``, written by :func:`task_digest`), and fresh
interpreters with OpenBLAS's default and Nehalem kernels draw the same tasks on seeds whose task
used to differ between those kernels.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import mybot_env  # noqa: F401  (registers the ids)
from mybot_env.arm_parameters import JOINT_RANGES
from mybot_env.inverse_kinematics import (
    InverseKinematicsError,
    _damped_least_squares_step,
    solve_inverse_kinematics,
)
from mybot_env.kinematics import ArmKinematics
from mybot_env.registration import PORTABLE_REACH_ENV_ID, PORTABLE_VIA_POINT_ENV_ID

PINNED = Path(__file__).parent / "data" / "task_sampling.json"

PINNED_SEEDS = {
    PORTABLE_REACH_ENV_ID: (100_000, 100_001, 100_002, 200_000, 200_001, 200_002, 100_029, 200_975),
    PORTABLE_VIA_POINT_ENV_ID: (0, 1, 2, 67),
}
"""Validation (100,000+) and test (200,000+) reaches, two of them (100,029 and 200,975) among
:data:`SEEDS_THAT_FLIPPED`, docs/results.md's via-point task (0) and via-point tasks of
:data:`VIA_SEEDS_THAT_DIFFERED`, 67 among them."""

SEEDS_THAT_FLIPPED = (
    *(100_011, 100_029, 100_032, 100_066, 100_135, 100_142),
    *(200_134, 200_171, 200_203, 200_259, 200_279, 200_391, 200_397, 200_475, 200_514, 200_557),
    *(200_563, 200_564, 200_590, 200_676, 200_717, 200_827, 200_828, 200_829, 200_837, 200_838),
    200_975,
    *(400_008, 400_084, 400_091, 400_114, 400_204, 400_271, 400_325, 400_355, 400_438, 400_555),
    *(400_571, 400_579, 400_606, 400_681, 400_837, 400_976),
)
"""``MyBotArmReach-v1`` seeds of the validation, test and fresh splits whose task differed
between OpenBLAS's default and Nehalem kernels on an AMD EPYC (AVX2) while eq. (3)'s iteration
ran through BLAS."""

VIA_SEEDS_THAT_DIFFERED = (*range(10), 67)
"""``MyBotArmViaPoint-v1`` seeds whose task differed between those kernels while the self-motion
walk and the via-point path ran through BLAS and LAPACK: the via poses in their last bits (as on
nearly every seed), and on seed 67 the draw itself (its path's joint-range check tipped)."""

KERNEL_SEEDS = {
    PORTABLE_REACH_ENV_ID: SEEDS_THAT_FLIPPED,
    PORTABLE_VIA_POINT_ENV_ID: VIA_SEEDS_THAT_DIFFERED,
}
"""The seeds each env draws with both kernels in
:func:`test_default_and_nehalem_kernels_draw_the_same_tasks_bit_for_bit`."""


def task_digest(env_id: str, seeds) -> dict[str, dict]:
    """Each seed's start, target and via poses (via times too) as ``float.hex`` strings."""
    env = gym.make(env_id)
    digest = {}
    for seed in seeds:
        env.reset(seed=seed)
        task = env.unwrapped.task
        digest[str(seed)] = {
            "start_pose": [float(x).hex() for x in task.start_pose],
            "target_pose": [float(x).hex() for x in task.target_pose],
            "via_points": [
                [float(point.time).hex(), [float(x).hex() for x in point.pose]]
                for point in task.via_points
            ],
        }
    env.close()
    return digest


_TASK_DIGEST = """
import json, sys
sys.path.insert(0, sys.argv[1])
from test_task_sampling import task_digest
print(json.dumps(task_digest(sys.argv[2], map(int, sys.argv[3:]))))
"""


def start_task_digest(env_id: str, seeds, **environment: str) -> subprocess.Popen:
    """:func:`task_digest` in a fresh interpreter (its own BLAS kernel choice), started; any
    ``OPENBLAS_CORETYPE`` of this process is dropped unless ``environment`` sets one."""
    inherited = {name: value for name, value in os.environ.items() if name != "OPENBLAS_CORETYPE"}
    return subprocess.Popen(
        [sys.executable, "-c", _TASK_DIGEST, str(Path(__file__).parent), env_id, *map(str, seeds)],
        env=inherited | environment,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def finished_digest(process: subprocess.Popen) -> dict[str, dict]:
    """The digest a :func:`start_task_digest` process prints, once it exited cleanly."""
    stdout, stderr = process.communicate(timeout=120)
    assert process.returncode == 0, stderr
    return json.loads(stdout)


def test_pinned_seeds_draw_their_stored_tasks_bit_for_bit():
    """Start, target and via poses and via times, whatever BLAS kernel this process runs (the
    CI runs this file with Nehalem's too)."""
    pinned = json.loads(PINNED.read_text())
    for env_id, seeds in PINNED_SEEDS.items():
        drawn = task_digest(env_id, seeds)
        assert drawn.keys() == pinned[env_id].keys(), env_id
        differing = [seed for seed, task in drawn.items() if task != pinned[env_id][seed]]
        assert not differing, f"{env_id} seeds drawing another task than stored: {differing}"


@pytest.mark.parametrize("env_id", list(KERNEL_SEEDS))
def test_default_and_nehalem_kernels_draw_the_same_tasks_bit_for_bit(env_id):
    """On seeds whose task used to depend on the kernel, both draw every pose (via poses
    included) and via time alike: the hex strings are equal."""
    seeds = KERNEL_SEEDS[env_id]
    default, nehalem = (
        start_task_digest(env_id, seeds, **environment)
        for environment in ({}, {"OPENBLAS_CORETYPE": "Nehalem"})
    )
    default, nehalem = finished_digest(default), finished_digest(nehalem)
    assert list(default) == [str(seed) for seed in seeds]
    differing = [seed for seed in default if default[seed] != nehalem[seed]]
    assert not differing, f"{env_id} seeds drawing another task with Nehalem's kernels: {differing}"


def test_compiled_step_is_eq_3_with_dense_linear_algebra():
    """The loops' step equals J^T (J J^T + lambda^2 I)^-1 Delta p solved densely (numpy), to
    round-off, and projects onto the ranges."""
    rng = np.random.default_rng(0)
    lower, upper = np.full(7, -0.3), np.full(7, 0.3)
    for damping in (1e-3, 0.5):
        jacobian, error, q = rng.normal(size=(6, 7)), rng.normal(size=6), rng.uniform(-0.2, 0.2, 7)
        dense = q + jacobian.T @ np.linalg.solve(
            jacobian @ jacobian.T + damping**2 * np.eye(6), error
        )
        stepped = q.copy()
        assert _damped_least_squares_step(jacobian, error, damping**2, lower, upper, stepped)
        np.testing.assert_allclose(stepped, np.clip(dense, lower, upper), rtol=0, atol=1e-9)
        assert np.any(stepped == upper) or np.any(stepped == lower)


def test_a_system_that_is_not_positive_definite_raises(model):
    with pytest.raises(InverseKinematicsError, match="not positive definite at iteration 0"):
        solve_inverse_kinematics(
            ArmKinematics(model), np.zeros(6), np.full(7, np.nan), JOINT_RANGES
        )
