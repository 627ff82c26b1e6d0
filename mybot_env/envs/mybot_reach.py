"""Random point-to-point reaches of the MyBot arm: a new start, target and reference per reset."""

from __future__ import annotations

from dataclasses import replace
from typing import Any, ClassVar

import numpy as np

from mybot_env.arm_parameters import JOINT_NAMES, JOINT_RANGES
from mybot_env.envs.mybot_arm import MyBotArmEnv
from mybot_env.inverse_kinematics import InverseKinematicsError, solve_inverse_kinematics
from mybot_env.reference import ReferenceTrajectory, compute_reference, initial_guess
from mybot_env.task import Task

START_JOINT_BOX = np.array(
    [[-0.6, 0.3], [-0.2, 0.5], [-0.5, 0.5], [-0.8, 0.0], [-0.4, 0.4], [-0.4, 0.4], [-0.4, 0.4]]
)
"""Joint ranges (rad) start postures are drawn from: around the hanging arm, elbow q4 <= 0."""

TARGET_JOINT_BOX = np.array(
    [[-1.2, 0.3], [-0.2, 0.6], [-0.6, 0.6], [-1.6, -0.2], [-0.5, 0.5], [-0.5, 0.5], [-0.5, 0.5]]
)
"""Joint ranges (rad) target postures are drawn from: the arm raised forward, elbow bent."""

HAND_PITCH_SPREAD = 0.4
"""WRY is drawn as -(SHY + ELY) +- this (rad): the hand stays within about 0.4 rad of hanging
pitch, away from the Z-Y-X Euler singularity at theta = +-pi/2 that would make the pose cost
ill-conditioned (the paper's own target keeps the hand hanging the same way)."""

SAMPLING_IK_ITERATIONS = 200
"""IK iterations a sampled pose may take; a slower one is discarded and redrawn."""

MAX_SAMPLING_ATTEMPTS = 50
"""Draws per pose before reset gives up (each succeeds with probability above 0.85)."""

_SHY, _ELY, _WRY = (JOINT_NAMES.index(name) for name in ("SHY", "ELY", "WRY"))
_POSE_OPTIONS = ("start_pose", "target_pose")


class MyBotArmReachEnv(MyBotArmEnv):
    r"""Random reaches with the paper's arm, cost and horizon (``MyBotArmReach-v0``).

    Everything is as in :class:`MyBotArmEnv` (action and observation spaces, reward, episode
    end, keywords, public attributes) except that each ``reset`` draws a new task: a start
    pose p0 and a target pose pN, then recomputes the reference of Sec. III (IK, minimum-jerk
    path, computed torque) for them on the env's model. ``task`` is the template for N, Ts, the
    weights, the IK settings and the gains; its p0 and pN are used only before the first reset.
    ``env.task``, ``env.reference`` and ``env.cost`` are the current episode's.

    ## Sampling (IK always succeeds)

    p0 and pN are forward-kinematics poses of joint configurations drawn uniformly from
    :data:`START_JOINT_BOX` and :data:`TARGET_JOINT_BOX` (inside the joint ranges, elbow
    q4 <= 0), the wrist pitch WRY set to keep the hand's pitch near hanging
    (:data:`HAND_PITCH_SPREAD`). A drawn pose is kept only if damped least-squares IK from
    the seed :func:`mybot_env.reference.compute_reference` uses (the zero posture for p0,
    :func:`mybot_env.reference.initial_guess` for pN) reaches it within
    :data:`SAMPLING_IK_ITERATIONS`; the reference's own IK then succeeds on the same iterates.
    After :data:`MAX_SAMPLING_ATTEMPTS` failed draws for one pose, reset raises RuntimeError.
    All draws use the generator seeded by ``reset(seed=...)``. A reset takes about 17 ms
    here (the paper env's: 40 us), mostly the computed-torque reference.

    ## Joint ranges

    Random targets and starts come closer to the joint ranges than the paper task does, and a
    plan that presses against a range meets MuJoCo's non-smooth limit constraint. The task's
    joint-range term (``Task.joint_range_weight``, ``Task.joint_range_margin``, on by default,
    :mod:`mybot_env.joint_range_cost`) is part of each episode's cost and of the reward
    (``info["reward_joint_range"]``): it keeps plans a margin inside the ranges, or no closer
    to a range than the start posture where that lies inside the margin.

    ## Reset options

    ``reset(options={"start_pose": p0, "target_pose": pN})`` sets either pose or both
    ([x, y, z, psi, theta, phi], Z-Y-X Euler angles); the other is drawn. A pose of the wrong
    shape, a non-finite one, an unknown option or a pose the IK cannot reach raises ValueError.
    """

    nearest_to_seed: ClassVar[bool] = False
    """Whether each episode's IK ends at the posture nearest its seed (``MyBotArmReach-v1``)
    rather than where eq. (3)'s iteration stops; a template task that sets
    ``ik_nearest_to_seed`` turns it on too."""

    def _episode_reference(self, options: dict[str, Any]) -> ReferenceTrajectory:
        unknown = sorted(set(options) - set(_POSE_OPTIONS))
        if unknown:
            raise ValueError(
                f"unknown reset option(s) {unknown}; MyBotArmReach-v0 and v1 accept {_POSE_OPTIONS}"
            )
        template = self.task
        start_pose = self._pose_option(options, "start_pose")
        target_pose = self._pose_option(options, "target_pose")
        if start_pose is None:
            start_pose = self._sample_pose(START_JOINT_BOX, np.zeros(self.model.nq))
        if target_pose is None:
            target_pose = self._sample_pose(TARGET_JOINT_BOX, initial_guess(template))
        task = self.with_env_ik(replace(template, start_pose=start_pose, target_pose=target_pose))
        try:
            return compute_reference(self.model, task)
        except InverseKinematicsError as error:
            raise ValueError(f"reset options {sorted(options)}: {error}") from error

    @classmethod
    def with_env_ik(cls, task: Task) -> Task:
        """``task`` with this env's choice of IK: nearest to the seed where the class
        (:attr:`nearest_to_seed`) or the task asks for it."""
        return replace(task, ik_nearest_to_seed=cls.nearest_to_seed or task.ik_nearest_to_seed)

    @classmethod
    def task_from_observation(cls, template: Task, task_observation: np.ndarray) -> Task:
        """The task that the observation names (see :class:`MyBotArmEnv`), with this env's
        choice of IK (:meth:`with_env_ik`)."""
        return cls.with_env_ik(super().task_from_observation(template, task_observation))

    @staticmethod
    def _pose_option(options: dict[str, Any], name: str) -> np.ndarray | None:
        if name not in options:
            return None
        try:
            pose = np.asarray(options[name], dtype=float)
        except (TypeError, ValueError) as error:
            raise ValueError(
                f"reset option {name} must be 6 numbers, got {options[name]!r}"
            ) from error
        if pose.shape != (6,) or not np.all(np.isfinite(pose)):
            raise ValueError(
                f"reset option {name} must be 6 finite numbers [x, y, z, psi, theta, phi], "
                f"got {options[name]!r}"
            )
        return pose

    def _sample_pose(self, joint_box: np.ndarray, ik_seed: np.ndarray) -> np.ndarray:
        """A pose of a drawn joint configuration that the reference's IK reaches from its seed."""
        task = self.with_env_ik(self.task)
        for _ in range(MAX_SAMPLING_ATTEMPTS):
            q = self.np_random.uniform(joint_box[:, 0], joint_box[:, 1])
            hand_pitch = self.np_random.uniform(-HAND_PITCH_SPREAD, HAND_PITCH_SPREAD)
            q[_WRY] = np.clip(hand_pitch - q[_SHY] - q[_ELY], *JOINT_RANGES[_WRY])
            pose = self.kinematics.pose(q)
            try:
                solve_inverse_kinematics(
                    self.kinematics,
                    pose,
                    ik_seed,
                    JOINT_RANGES,
                    damping=task.ik_damping,
                    max_iterations=min(SAMPLING_IK_ITERATIONS, task.ik_max_iterations),
                    tolerance=task.ik_tolerance,
                    nearest_to_seed=task.ik_nearest_to_seed,
                )
            except InverseKinematicsError:
                continue
            return pose
        raise RuntimeError(
            f"no reachable pose in {MAX_SAMPLING_ATTEMPTS} draws from the joint box "
            f"{joint_box.tolist()}: the IK settings of the task (damping {task.ik_damping}, "
            f"tolerance {task.ik_tolerance}) may be too strict"
        )


class MyBotArmReachPortableEnv(MyBotArmReachEnv):
    r"""``MyBotArmReach-v1``: the reaches of ``MyBotArmReach-v0`` with a reference that does not
    depend on the round-off of the IK.

    On a reach whose start or target IK presses against the joint ranges for many iterations,
    v0's eq. (3) iteration stops at a point of the arm's self-motion that moves with the
    round-off of its arithmetic: where that round-off differs, the same seed gives another
    start posture, reference and optimum. Here each IK instead ends at the posture nearest its
    seed (the zero posture for p0, :func:`~mybot_env.reference.initial_guess` for pN) along the
    self-motion, inside the ranges (:mod:`mybot_env.self_motion`). Everything else (spaces,
    reward, sampling boxes, keywords, reset options) is v0's; the same seed draws the same
    joint configurations as long as the sampling IK accepts the same draws. That acceptance
    (eq. 3 reaching the pose within :data:`SAMPLING_IK_ITERATIONS`) tips with round-off on rare
    draws whose iteration is erratic (moving the seed by 1e-12 tips some). Eq. (3)'s iteration
    therefore runs in compiled loops without BLAS or LAPACK (:mod:`mybot_env.inverse_kinematics`),
    so its round-off, and with it each seed's task (p0, pN), is the same bit for bit with every
    BLAS kernel: OpenBLAS's default and Nehalem kernels draw the same tasks on the 200
    validation, 1,000 test and 1,000 fresh seeds. The walks make a reset slower than v0's.
    """

    nearest_to_seed: ClassVar[bool] = True
