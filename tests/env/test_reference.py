"""The reference of Sec. III: IK (eq. 3), minimum jerk (eq. 4), computed torque (eqs. 5-6)."""

import numpy as np
import pytest

from mybot_env.arm_parameters import JOINT_RANGES
from mybot_env.cost import TrackingCost, trajectory_cost
from mybot_env.dynamics import rollout
from mybot_env.inverse_kinematics import (
    InverseKinematicsError,
    posture_error,
    solve_inverse_kinematics,
)
from mybot_env.kinematics import ArmKinematics
from mybot_env.model import load_model
from mybot_env.reference import compute_reference, minimum_jerk_path
from mybot_env.task import Task


def test_ik_reaches_both_paper_postures_below_tolerance(paper_reference):
    task = paper_reference.task
    assert paper_reference.start_ik.residual < 1e-6
    assert paper_reference.target_ik.residual < 1e-6
    assert paper_reference.target_ik.iterations <= task.ik_max_iterations
    assert paper_reference.target_ik.joint_positions[3] < 0  # ELY bends forward only


def test_ik_solution_really_has_the_target_pose(model, paper_reference):
    kinematics = ArmKinematics(model)
    q = paper_reference.target_ik.joint_positions
    np.testing.assert_allclose(kinematics.pose(q), paper_reference.task.target_pose, atol=1e-6)
    assert np.all(q >= JOINT_RANGES[:, 0]) and np.all(q <= JOINT_RANGES[:, 1])


def test_ik_solves_random_reachable_poses(model):
    kinematics = ArmKinematics(model)
    rng = np.random.default_rng(4)
    for _ in range(5):
        q_true = rng.uniform(JOINT_RANGES[:, 0] * 0.5, JOINT_RANGES[:, 1] * 0.5)
        q_true[3] = rng.uniform(-2.0, -0.3)
        target = kinematics.pose(q_true)
        result = solve_inverse_kinematics(kinematics, target, q_true + 0.05, JOINT_RANGES)
        assert np.linalg.norm(posture_error(kinematics, result.joint_positions, target)) < 1e-6


def test_unreachable_target_raises_with_residual_and_iterations(model):
    kinematics = ArmKinematics(model)
    with pytest.raises(
        InverseKinematicsError, match=r"posture error .* after 200 iterations"
    ) as info:
        solve_inverse_kinematics(
            kinematics,
            np.array([1.0, 0.1, 0, 0, 0, 0]),
            np.zeros(7),
            JOINT_RANGES,
            max_iterations=200,
        )
    assert info.value.residual > 0.5
    assert info.value.iterations == 200


def test_minimum_jerk_boundary_conditions_and_derivatives():
    q0, qN = np.zeros(7), np.linspace(-1, 1, 7)
    path = minimum_jerk_path(q0, qN, horizon=200, timestep=0.01)
    np.testing.assert_allclose(path.positions[[0, -1]], [q0, qN], atol=1e-15)
    np.testing.assert_allclose(path.velocities[[0, -1]], 0, atol=1e-15)
    np.testing.assert_allclose(path.accelerations[[0, -1]], 0, atol=1e-13)
    # velocity and acceleration are time derivatives in seconds (T = N Ts = 2 s)
    np.testing.assert_allclose(
        np.gradient(path.positions, 0.01, axis=0)[1:-1], path.velocities[1:-1], atol=1e-3
    )
    np.testing.assert_allclose(
        np.gradient(path.velocities, 0.01, axis=0)[1:-1], path.accelerations[1:-1], atol=1e-3
    )
    np.testing.assert_allclose(path.velocities[100], 1.875 * qN / 2.0)  # peak 15/8 dq/T


def test_reference_shapes(paper_reference):
    r = paper_reference
    assert r.states.shape == (201, 21) and r.actions.shape == (200, 7)
    assert r.poses.shape == (201, 6) and r.pose_velocities.shape == (201, 6)
    np.testing.assert_allclose(r.times, np.arange(201) * 0.01)


def test_reference_reaches_the_target_and_starts_and_ends_at_rest(paper_reference):
    r = paper_reference
    assert np.linalg.norm(r.poses[-1, :3] - r.task.target_pose[:3]) < 1e-3
    np.testing.assert_allclose(r.poses[0], r.task.start_pose, atol=1e-12)
    np.testing.assert_array_equal(r.states[0, 7:14], 0)
    assert np.abs(r.states[-1, 7:14]).max() < 1e-2  # rad/s: computed torque tracks the rest state


def test_reference_tracks_the_minimum_jerk_path(paper_reference):
    error = paper_reference.states[:, :7] - paper_reference.desired.positions
    assert np.abs(error).max() < 5e-3


def test_reference_controls_reproduce_reference_states(model, paper_reference):
    """Eq. (9) controls rolled through the shared step give back x* (to round-off)."""
    states = rollout(model, paper_reference.states[0], paper_reference.actions)
    np.testing.assert_allclose(states, paper_reference.states, atol=1e-10)


def test_reference_torque_is_computed_torque(model, paper_reference):
    """tau*_i satisfies eq. (5) at x*_i: M (qdd_d + Kv e_v + Kp e) + C qd + g, from MuJoCo."""
    import mujoco

    data = mujoco.MjData(model)
    r, i = paper_reference, 57
    data.qpos[:], data.qvel[:] = r.states[i, :7], r.states[i, 7:14]
    mujoco.mj_forward(model, data)
    command = (
        r.desired.accelerations[i]
        + 10 * (r.desired.velocities[i] - data.qvel)
        + 100 * (r.desired.positions[i] - data.qpos)
    )
    data.qacc[:] = command
    mujoco.mj_inverse(model, data)  # M qacc + C qd + g (no constraint active inside the ranges)
    np.testing.assert_allclose(r.states[i, 14:], data.qfrc_inverse, atol=1e-12)


def test_reference_cost_is_only_the_torque_rate_term(model, paper_reference):
    r = paper_reference
    cost = TrackingCost(r.task.weights, r.poses, r.pose_velocities, r.task.timestep)
    terms = trajectory_cost(cost, ArmKinematics(model), r.states, r.actions)
    assert terms.pose == terms.velocity == 0.0
    expected = 0.5 * 0.01 * np.sum(0.001 * r.actions**2)
    assert terms.torque_rate == pytest.approx(expected, rel=1e-12)


def test_timestep_mismatch_is_refused():
    with pytest.raises(ValueError, match="timestep"):
        compute_reference(load_model(), Task(timestep=0.005))


def test_task_validates_its_input():
    with pytest.raises(ValueError, match="target_pose"):
        Task(target_pose=np.array([0.3, 0.1, np.nan, 0, 0, 0]))
    with pytest.raises(ValueError, match="horizon"):
        Task(horizon=0)


def test_other_horizon_and_timestep(model):
    task = Task(horizon=100, timestep=0.02)
    reference = compute_reference(load_model(timestep=0.02), task)
    assert reference.states.shape == (101, 21)
    assert np.linalg.norm(reference.poses[-1, :3] - task.target_pose[:3]) < 2e-3


def test_metrics_of_the_reference(model, paper_reference):
    from mybot_env.metrics import path_length, trajectory_metrics

    r = paper_reference
    cost = TrackingCost(r.task.weights, r.poses, r.pose_velocities, r.task.timestep)
    target = r.task.target_pose
    metrics = trajectory_metrics(cost, ArmKinematics(model), r.states, r.actions, target)
    assert metrics.cost == pytest.approx(metrics.torque_rate_cost)
    assert metrics.torque_change_total == pytest.approx(np.abs(r.actions).sum() * 0.01, rel=1e-9)
    assert metrics.final_position_error < 1e-3
    straight = np.linalg.norm(r.task.target_pose[:3] - r.task.start_pose[:3])
    assert straight < metrics.path_length < 2 * straight  # a curved path, longer than the chord
    assert path_length(np.array([[0, 0, 0], [3, 4, 0], [3, 4, 12]], dtype=float)) == 17.0
