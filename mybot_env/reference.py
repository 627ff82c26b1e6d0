"""The paper's reference trajectory (Sec. III): IK, minimum-jerk path, computed torque with RK4."""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from mybot_env.arm_parameters import JOINT_RANGES
from mybot_env.dynamics import get_state, set_state, step
from mybot_env.inverse_kinematics import InverseKinematicsResult, solve_inverse_kinematics
from mybot_env.kinematics import ArmKinematics
from mybot_env.task import Task
from mybot_env.via_point_path import minimum_jerk_via_path


@dataclass(frozen=True)
class MinimumJerkPath:
    """Desired joint positions, velocities and accelerations (N+1, nv) of eq. (4)."""

    positions: np.ndarray
    velocities: np.ndarray
    accelerations: np.ndarray


def minimum_jerk_path(
    q0: np.ndarray, qN: np.ndarray, horizon: int, timestep: float
) -> MinimumJerkPath:
    """Eq. (4) in seconds: with s = i/N and T = N Ts,

    q_d = q0 + dq (10 s^3 - 15 s^4 + 6 s^5),  qdot_d = dq/T (30 s^2 - 60 s^3 + 30 s^4),
    qddot_d = dq/T^2 (60 s - 180 s^2 + 120 s^3).  (The paper divides by N and N^2, i.e. T in
    units of samples.)
    """
    s = np.arange(horizon + 1)[:, None] / horizon
    duration = horizon * timestep
    delta = np.asarray(qN) - np.asarray(q0)
    return MinimumJerkPath(
        positions=q0 + delta * (10 * s**3 - 15 * s**4 + 6 * s**5),
        velocities=delta / duration * (30 * s**2 - 60 * s**3 + 30 * s**4),
        accelerations=delta / duration**2 * (60 * s - 180 * s**2 + 120 * s**3),
    )


@dataclass(frozen=True)
class ReferenceTrajectory:
    """The reference x*, u*, p*, pdot* that DDP starts from and the cost (eq. 7) tracks.

    ``states`` (N+1, 21) = [q, qdot, tau]; ``actions`` (N, 7) are eq. (9)'s torque rates
    (tau*_{i+1} - tau*_i) / Ts; ``poses`` and ``pose_velocities`` (N+1, 6) are the end
    effector's; ``times`` (N+1,) in seconds. ``desired`` is the minimum-jerk path it follows and
    ``start_ik`` / ``target_ik`` the IK solutions of p0 and pN; ``via_ik`` those of the task's
    via points, in order (empty without via points).
    """

    task: Task
    states: np.ndarray
    actions: np.ndarray
    poses: np.ndarray
    pose_velocities: np.ndarray
    times: np.ndarray
    desired: MinimumJerkPath
    start_ik: InverseKinematicsResult
    target_ik: InverseKinematicsResult
    via_ik: tuple[InverseKinematicsResult, ...] = ()

    @property
    def initial_state(self) -> np.ndarray:
        return self.states[0]


def computed_torque(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    desired_position: np.ndarray,
    desired_velocity: np.ndarray,
    desired_acceleration: np.ndarray,
    kp: float,
    kv: float,
) -> np.ndarray:
    """Eq. (5): tau = M(q) [qdd_d + Kv (qd_d - qd) + Kp (q_d - q)] + C(q, qd) qd + g(q).

    ``data`` holds the current q and qdot; M comes from ``mj_fullM`` and C qd + g is MuJoCo's
    ``qfrc_bias``.
    """
    mujoco.mj_forward(model, data)
    mass_matrix = np.empty((model.nv, model.nv))
    mujoco.mj_fullM(model, data, mass_matrix)
    command = (
        desired_acceleration
        + kv * (desired_velocity - data.qvel)
        + kp * (desired_position - data.qpos)
    )
    return mass_matrix @ command + data.qfrc_bias


def initial_guess(task: Task) -> np.ndarray:
    """IK seed for the target: the elbow slightly bent (q4 < 0), away from the straight-arm
    singularity and on the side the paper allows."""
    seed = np.zeros(len(JOINT_RANGES))
    seed[3] = -0.5
    return seed


def via_point_desired_path(task: Task, knot_positions: np.ndarray) -> MinimumJerkPath:
    """The minimum-jerk path (:mod:`mybot_env.via_point_path`) through ``knot_positions``
    (V+2, nv): q0, the task's via postures and qN, at 0, the via times and T, sampled at
    t_i = i Ts. Sample k of a via step is the start of its segment, so q_d(t_k) is the via
    posture itself."""
    steps = np.array([0, *task.via_steps, task.horizon])
    path = minimum_jerk_via_path(knot_positions, steps * task.timestep)
    samples = np.arange(task.horizon + 1)
    segment = np.minimum(np.searchsorted(steps, samples, side="right") - 1, len(steps) - 2)
    positions, velocities, accelerations = path.evaluate(samples * task.timestep, segment)
    return MinimumJerkPath(positions, velocities, accelerations)


def compute_reference(model: mujoco.MjModel, task: Task) -> ReferenceTrajectory:
    """Build the reference of Sec. III for ``task`` on ``model`` (whose timestep must be Ts).

    1. Damped least-squares IK (eq. 3) of p0 (from the zero posture) and pN; with
       ``task.ik_nearest_to_seed``, each then moves along the self-motion to the posture
       nearest its seed.
    2. Minimum-jerk joint path between them (eq. 4).
       With via points (``task.via_points``), the IK of each via pose is seeded by the
       solution before it along the chain p0, via 1, ..., via V, pN (pN's by the last via
       solution instead of :func:`initial_guess`), and the path is the minimum-jerk one through
       them (:func:`via_point_desired_path`: continuous velocity and acceleration). Without
       via points steps 1 and 2 are the paper's, bit for bit.
    3. Computed torque (eq. 5) along it, integrated by the model's RK4 with the torque held over
       each step (eq. 6); tau*_i is eq. (5) evaluated at the reached state x*_i.
    4. u*_i = (tau*_{i+1} - tau*_i) / Ts (eq. 9), so rolling u* out through
       :func:`mybot_env.dynamics.step` from x*_0 reproduces x* to round-off.
    """
    if not np.isclose(model.opt.timestep, task.timestep, rtol=0, atol=1e-15):
        raise ValueError(
            f"model timestep {model.opt.timestep} differs from task timestep {task.timestep}; "
            "load the model with load_model(timestep=task.timestep)"
        )
    kinematics = ArmKinematics(model)
    ik_settings = dict(
        joint_ranges=JOINT_RANGES,
        damping=task.ik_damping,
        max_iterations=task.ik_max_iterations,
        tolerance=task.ik_tolerance,
        nearest_to_seed=task.ik_nearest_to_seed,
    )
    start_ik = solve_inverse_kinematics(
        kinematics, task.start_pose, np.zeros(model.nq), **ik_settings
    )
    via_ik: list[InverseKinematicsResult] = []
    for point in task.via_points:
        seed = (via_ik[-1] if via_ik else start_ik).joint_positions
        via_ik.append(solve_inverse_kinematics(kinematics, point.pose, seed, **ik_settings))
    target_seed = via_ik[-1].joint_positions if via_ik else initial_guess(task)
    target_ik = solve_inverse_kinematics(kinematics, task.target_pose, target_seed, **ik_settings)
    if via_ik:
        knots = [start_ik, *via_ik, target_ik]
        desired = via_point_desired_path(task, np.array([ik.joint_positions for ik in knots]))
    else:
        desired = minimum_jerk_path(
            start_ik.joint_positions, target_ik.joint_positions, task.horizon, task.timestep
        )

    data = mujoco.MjData(model)
    states = np.empty((task.horizon + 1, 3 * model.nv))
    data.qpos[:] = desired.positions[0]
    data.qvel[:] = desired.velocities[0]
    for i in range(task.horizon + 1):
        data.act[:] = computed_torque(
            model,
            data,
            desired.positions[i],
            desired.velocities[i],
            desired.accelerations[i],
            task.kp,
            task.kv,
        )
        states[i] = get_state(data)
        if i < task.horizon:
            step(model, data, np.zeros(model.nu))  # torque held over the step (eq. 6)
            set_state(data, get_state(data))

    nv = model.nv
    actions = np.diff(states[:, 2 * nv :], axis=0) / task.timestep
    poses, pose_velocities = kinematics.trajectory(states[:, :nv], states[:, nv : 2 * nv])
    return ReferenceTrajectory(
        task=task,
        states=states,
        actions=actions,
        poses=poses,
        pose_velocities=pose_velocities,
        times=np.arange(task.horizon + 1) * task.timestep,
        desired=desired,
        start_ik=start_ik,
        target_ik=target_ik,
        via_ik=tuple(via_ik),
    )
