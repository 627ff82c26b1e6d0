"""Random reaches through via points: a new start, target, 1 to 3 via points and reference per
reset (the paper's further work: "a path having multiple via-points")."""

from __future__ import annotations

from dataclasses import replace
from typing import Any, ClassVar

import numpy as np

from mybot_env.arm_parameters import JOINT_RANGES
from mybot_env.envs.arguments import OBSERVATION_DIM
from mybot_env.envs.mybot_reach import (
    _ELY,
    _SHY,
    _WRY,
    HAND_PITCH_SPREAD,
    MAX_SAMPLING_ATTEMPTS,
    SAMPLING_IK_ITERATIONS,
    START_JOINT_BOX,
    TARGET_JOINT_BOX,
    MyBotArmReachEnv,
)
from mybot_env.envs.pickling import EpisodePickle
from mybot_env.inverse_kinematics import InverseKinematicsError, solve_inverse_kinematics
from mybot_env.reference import (
    ReferenceTrajectory,
    compute_reference,
    initial_guess,
    via_point_desired_path,
)
from mybot_env.task import Task, ViaPoint

MAX_VIA_POINTS = 3
"""Via-point slots of the observation; each reset draws 1 to this many via points."""

DEFAULT_VIA_POINT_WEIGHT = 1000.0
"""w_v of the env's task (Task.via_point_weight): the via-point term weighs a via pose's error
as eq. (7)'s W1 would over 1000 samples (10 s) of tracking. A larger w_v holds the via poses
closer at the price of torque change (``mybot viapoint --via-point-weight`` measures it)."""

VIA_TIME_JITTER = 0.3
"""Via point j of V sits at T (j + d) / (V + 1), d uniform in +-this, snapped to a sample."""

VIA_JOINT_SPREAD = 0.3
"""Via postures are drawn this far (rad, uniform per joint) around the joint-space line from
the start posture to the target's drawn configuration."""

VIA_JOINT_BOX = np.column_stack(
    [
        np.minimum(START_JOINT_BOX[:, 0], TARGET_JOINT_BOX[:, 0]),
        np.maximum(START_JOINT_BOX[:, 1], TARGET_JOINT_BOX[:, 1]),
    ]
)
VIA_JOINT_BOX[_ELY, 1] = TARGET_JOINT_BOX[_ELY, 1]
"""Joint ranges (rad) via postures are clipped into: the hull of the start and target boxes,
the elbow bent as for targets (q4 <= -0.2), away from the straight arm, which is both a
kinematic singularity and the end of ELY's range."""

VIA_OBSERVATION_LAYOUT: dict[str, slice] = {
    "via_phase": slice(OBSERVATION_DIM, OBSERVATION_DIM + 3),
    "via_poses": slice(OBSERVATION_DIM + 3, OBSERVATION_DIM + 21),
    "via_mask": slice(OBSERVATION_DIM + 21, OBSERVATION_DIM + 24),
}
"""Where the via points lie in the observation (see :class:`MyBotArmViaPointEnv`)."""
VIA_OBSERVATION_DIM = OBSERVATION_DIM + 8 * MAX_VIA_POINTS
_OPTIONS = ("start_pose", "target_pose", "via_points")


class MyBotArmViaPointEnv(MyBotArmReachEnv):
    r"""Random reaches that pass 1 to 3 via points (``MyBotArmViaPoint-v0``).

    As :class:`MyBotArmReachEnv` (actions, reward, episode end, keywords), except that each
    ``reset`` also draws V in {1, 2, 3} via points and the reference runs through them: IK of
    each via pose seeded along the chain p0, via 1, ..., pN and the minimum-jerk joint path
    through them (:func:`mybot_env.reference.compute_reference`). The task's via-point term
    (:mod:`mybot_env.cost`, weight ``via_point_weight`` w_v, default
    :data:`DEFAULT_VIA_POINT_WEIGHT`) is part of the reward (``info["reward_via_point"]``).

    ## Observation Space

    ``Box(-inf, inf, (70,), float64)``: the 46 entries of :class:`MyBotArmEnv`, then three
    fixed via-point slots (:data:`VIA_OBSERVATION_LAYOUT`), filled in time order and padded
    with zeros, so that the space does not depend on V and the observation stays Markov (the
    reference is a function of p0, pN, the via points and i):

    | Num   | Observation                                             | Unit   |
    |-------|---------------------------------------------------------|--------|
    | 46-48 | via phases t_j / T of slots 1-3 (0 if empty)            | -      |
    | 49-66 | via poses [x, y, z, psi, theta, phi] of slots 1-3       | m, rad |
    | 67-69 | mask: 1 for a slot in use, 0 for padding                | -      |

    ## Sampling (IK always succeeds)

    p0 and the target's configuration are drawn as in MyBotArmReach-v0. Via point j of V sits
    at the sample nearest T (j + d) / (V + 1), d uniform in +-:data:`VIA_TIME_JITTER`; its
    posture is the joint-space line from p0's IK to the target configuration at j / (V + 1)
    plus uniform noise of +-:data:`VIA_JOINT_SPREAD` rad, clipped into :data:`VIA_JOINT_BOX`
    (WRY keeping the hand's pitch, as for targets), and its pose that posture's. A draw of the
    via points is kept if the chain IK the reference runs reaches every via pose and pN within
    :data:`SAMPLING_IK_ITERATIONS` and the minimum-jerk path through them stays inside the
    joint ranges; otherwise they (and a drawn target) are drawn again, at most
    :data:`MAX_SAMPLING_ATTEMPTS` times (then RuntimeError).

    ## Reset options

    ``start_pose`` and ``target_pose`` as for MyBotArmReach-v0, and ``via_points``: a sequence
    of (time, pose) pairs (:class:`mybot_env.task.ViaPoint`, at most 3); an option not given
    is drawn. Invalid via points (times off the grid or outside (0, T), poses the IK cannot
    reach) raise ValueError.
    """

    observation_dim = VIA_OBSERVATION_DIM

    def __init__(self, via_point_weight: float = DEFAULT_VIA_POINT_WEIGHT, **kwargs: Any) -> None:
        task = kwargs.pop("task", None)
        task = replace(Task.paper() if task is None else task, via_point_weight=via_point_weight)
        super().__init__(task=task, **kwargs)
        # EzPickle: the constructor's own keyword too, so that a copy is the same env.
        EpisodePickle.__init__(self, via_point_weight=via_point_weight, task=task, **kwargs)

    @classmethod
    def task_observation(cls, task: Task) -> np.ndarray:
        """obs[34:]: [p0, pN] and the three via slots (phases, poses, mask)."""
        if len(task.via_points) > MAX_VIA_POINTS:
            raise ValueError(
                f"{cls.__name__} observes at most {MAX_VIA_POINTS} via points, the task has "
                f"{len(task.via_points)}"
            )
        phases, poses, mask = np.zeros(MAX_VIA_POINTS), np.zeros((MAX_VIA_POINTS, 6)), np.zeros(3)
        for slot, (step, point) in enumerate(zip(task.via_steps, task.via_points, strict=True)):
            phases[slot], poses[slot], mask[slot] = step / task.horizon, point.pose, 1.0
        return np.concatenate([super().task_observation(task), phases, poses.ravel(), mask])

    @classmethod
    def task_from_observation(cls, template: Task, task_observation: np.ndarray) -> Task:
        """The task of obs[34:] (:meth:`task_observation`), with ``template``'s settings."""
        task = super().task_from_observation(template, task_observation)
        phases = task_observation[12:15]
        poses = task_observation[15:33].reshape(MAX_VIA_POINTS, 6)
        used = task_observation[33:36] > 0.5
        steps = np.rint(phases * task.horizon).astype(int)
        points = tuple(
            ViaPoint(step * task.timestep, pose.copy())
            for step, pose in zip(steps[used], poses[used], strict=True)
        )
        return replace(task, via_points=points)

    def _install_reference(self, reference: ReferenceTrajectory) -> None:
        super()._install_reference(reference)
        self._obs[OBSERVATION_DIM - 12 :] = self.task_observation(self.task)

    def _episode_reference(self, options: dict[str, Any]) -> ReferenceTrajectory:
        unknown = sorted(set(options) - set(_OPTIONS))
        if unknown:
            raise ValueError(
                f"unknown reset option(s) {unknown}; MyBotArmViaPoint-v0 and v1 accept {_OPTIONS}"
            )
        template = self.with_env_ik(replace(self.task, via_points=()))
        start_pose = self._pose_option(options, "start_pose")
        target_pose = self._pose_option(options, "target_pose")
        if start_pose is None:
            start_pose = self._sample_pose(START_JOINT_BOX, np.zeros(self.model.nq))
        try:
            if "via_points" in options:
                if target_pose is None:
                    target_pose = self._sample_pose(TARGET_JOINT_BOX, initial_guess(template))
                task = replace(
                    template,
                    start_pose=start_pose,
                    target_pose=target_pose,
                    via_points=tuple(options["via_points"]),
                )
                if len(task.via_points) > MAX_VIA_POINTS:
                    raise ValueError(
                        f"at most {MAX_VIA_POINTS} via points, got {len(task.via_points)}"
                    )
            else:
                task = self._sample_via_points(
                    replace(template, start_pose=start_pose), target_pose
                )
            return compute_reference(self.model, task)
        except (InverseKinematicsError, TypeError) as error:
            raise ValueError(f"reset options {sorted(options)}: {error}") from error

    def _draw_posture(self, joint_box: np.ndarray) -> np.ndarray:
        """A configuration of ``joint_box`` with the hand's pitch near hanging (as Reach's)."""
        q = self.np_random.uniform(joint_box[:, 0], joint_box[:, 1])
        hand_pitch = self.np_random.uniform(-HAND_PITCH_SPREAD, HAND_PITCH_SPREAD)
        q[_WRY] = np.clip(hand_pitch - q[_SHY] - q[_ELY], *JOINT_RANGES[_WRY])
        return q

    def _chain(self, task: Task) -> np.ndarray | None:
        """The chain IK of the reference (p0, via points, pN) at the sampling budget: the
        knot postures (V+2, 7), or None where one does not converge."""
        settings = dict(
            joint_ranges=JOINT_RANGES,
            damping=task.ik_damping,
            max_iterations=min(SAMPLING_IK_ITERATIONS, task.ik_max_iterations),
            tolerance=task.ik_tolerance,
            nearest_to_seed=task.ik_nearest_to_seed,
        )
        knots = [np.zeros(self.model.nq)]
        try:
            for pose in [task.start_pose, *(p.pose for p in task.via_points), task.target_pose]:
                knots.append(
                    solve_inverse_kinematics(
                        self.kinematics, pose, knots[-1], **settings
                    ).joint_positions
                )
        except InverseKinematicsError:
            return None
        return np.array(knots[1:])

    def _sample_via_points(self, task: Task, target_pose: np.ndarray | None) -> Task:
        """``task`` (its p0 set) with pN (unless given) and 1 to 3 via points drawn (class
        docstring, Sampling)."""
        start = self._chain(replace(task, target_pose=task.start_pose))
        if start is None:
            raise ValueError(f"the start pose {task.start_pose.tolist()} has no IK solution")
        q0 = start[0]
        if target_pose is not None:  # a given target: the line runs to its IK from p0's
            chain = self._chain(replace(task, target_pose=target_pose))
            if chain is None:
                raise ValueError(f"the target pose {target_pose.tolist()} has no IK solution")
            q_end = chain[-1]
        lower, upper = JOINT_RANGES[:, 0], JOINT_RANGES[:, 1]
        for _ in range(MAX_SAMPLING_ATTEMPTS):
            if target_pose is None:
                q_end = self._draw_posture(TARGET_JOINT_BOX)
                candidate = replace(task, target_pose=self.kinematics.pose(q_end))
            else:
                candidate = replace(task, target_pose=target_pose)
            count = int(self.np_random.integers(1, MAX_VIA_POINTS + 1))
            points = []
            for j in range(1, count + 1):
                jitter = self.np_random.uniform(-VIA_TIME_JITTER, VIA_TIME_JITTER)
                step = round(task.horizon * (j + jitter) / (count + 1))
                q = q0 + j / (count + 1) * (q_end - q0)
                q += self.np_random.uniform(-VIA_JOINT_SPREAD, VIA_JOINT_SPREAD, size=len(q))
                hand_pitch = self.np_random.uniform(-HAND_PITCH_SPREAD, HAND_PITCH_SPREAD)
                q = np.clip(q, VIA_JOINT_BOX[:, 0], VIA_JOINT_BOX[:, 1])
                q[_WRY] = np.clip(hand_pitch - q[_SHY] - q[_ELY], lower[_WRY], upper[_WRY])
                points.append(ViaPoint(step * task.timestep, self.kinematics.pose(q)))
            candidate = replace(candidate, via_points=tuple(points))
            knots = self._chain(candidate)
            if knots is None:
                continue
            path = via_point_desired_path(candidate, knots).positions
            if np.all(path >= lower) and np.all(path <= upper):
                return candidate
        raise RuntimeError(
            f"no via points in {MAX_SAMPLING_ATTEMPTS} draws whose chain IK converges and whose "
            "minimum-jerk path stays inside the joint ranges"
        )


class MyBotArmViaPointPortableEnv(MyBotArmViaPointEnv):
    """``MyBotArmViaPoint-v1``: the via-point tasks of ``MyBotArmViaPoint-v0`` with every IK of
    the chain (p0, via points, pN) ending at the posture nearest its seed along the self-motion
    (as ``MyBotArmReach-v1``, :class:`mybot_env.envs.mybot_reach.MyBotArmReachPortableEnv`), so
    that a drawn task's reference does not depend on where the damped iteration stopped. The
    IK, the walk and the via path run without BLAS, so a seed draws the same task with every
    BLAS kernel. Spaces, reward, keywords and reset options are v0's."""

    nearest_to_seed: ClassVar[bool] = True
