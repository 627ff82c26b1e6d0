"""Pose, Euler convention, Jacobian (eq. 1) and their derivatives against finite differences,
and the batched trajectory kinematics against MuJoCo."""

import mujoco
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mybot_env.arm_parameters import JOINT_RANGES
from mybot_env.chain import serial_chain, site_offset
from mybot_env.frames import allocate_body_frames, body_frames, site_frame
from mybot_env.kinematics import (
    ArmKinematics,
    euler_rate_matrix,
    euler_to_rotation,
    position_hessians,
    rotation_to_euler,
)


@pytest.fixture(scope="module")
def kinematics(model):
    return ArmKinematics(model)


def random_configurations(count: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform(JOINT_RANGES[:, 0], JOINT_RANGES[:, 1], size=(count, 7))


def elementary(axis: int, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    rotation = np.eye(3)
    rotation[i, i] = rotation[j, j] = c
    rotation[i, j], rotation[j, i] = -s, s
    return rotation


angles = st.tuples(st.floats(-3.1, 3.1), st.floats(-1.5, 1.5), st.floats(-3.1, 3.1)).map(np.array)


@given(angles)
@settings(deadline=None)  # the first example compiles rotation_to_euler
def test_euler_convention_is_z_y_x(euler):
    psi, theta, phi = euler
    expected = elementary(2, psi) @ elementary(1, theta) @ elementary(0, phi)
    np.testing.assert_allclose(euler_to_rotation(euler), expected, atol=1e-14)
    np.testing.assert_allclose(rotation_to_euler(expected), euler, atol=1e-9)


@given(angles, st.tuples(*[st.floats(-2, 2)] * 3).map(np.array))
@settings(max_examples=50)
def test_euler_rate_matrix_maps_angle_rates_to_angular_velocity(euler, rates):
    """omega^ = Rdot R^T with Rdot from a finite difference along the angle rates."""
    h = 1e-6
    rdot = (euler_to_rotation(euler + h * rates) - euler_to_rotation(euler - h * rates)) / (2 * h)
    skew = rdot @ euler_to_rotation(euler).T
    omega = np.array([skew[2, 1], skew[0, 2], skew[1, 0]])
    np.testing.assert_allclose(euler_rate_matrix(euler) @ rates, omega, atol=1e-7)


def test_pose_at_zero_posture_is_p0(kinematics):
    np.testing.assert_allclose(kinematics.pose(np.zeros(7)), [0, 0.1, -0.45, 0, 0, 0], atol=1e-15)


def test_pose_of_a_known_posture(kinematics):
    """SHY = -pi/2 swings the straight arm forward along +x and pitches the hand by -pi/2."""
    q = np.zeros(7)
    q[0] = -np.pi / 2 + 0.1  # keep theta off the Euler singularity
    pose = kinematics.pose(q)
    np.testing.assert_allclose(pose[:3], [0.45 * np.cos(0.1), 0.1, -0.45 * np.sin(0.1)], atol=1e-14)
    np.testing.assert_allclose(pose[3:], [0, q[0], 0], atol=1e-14)


@pytest.mark.parametrize("q", random_configurations(5))
def test_jacobian_matches_finite_differences_of_the_pose(kinematics, q):
    """Position rows equal d p/dq; angular rows equal E(euler) d euler/dq (eq. 1)."""
    h = 1e-6
    numeric = np.empty((6, 7))
    for j in range(7):
        dq = np.zeros(7)
        dq[j] = h
        numeric[:, j] = (kinematics.pose(q + dq) - kinematics.pose(q - dq)) / (2 * h)
    jacobian = kinematics.jacobian(q)
    euler = kinematics.pose(q)[3:]
    np.testing.assert_allclose(jacobian[:3], numeric[:3], atol=1e-8)
    np.testing.assert_allclose(jacobian[3:], euler_rate_matrix(euler) @ numeric[3:], atol=1e-8)


def test_pose_velocity_is_the_time_derivative_of_position(kinematics):
    q, qdot, h = random_configurations(1, seed=3)[0], np.linspace(-1, 1, 7), 1e-6
    v = kinematics.pose_velocity(q, qdot)
    p_plus, p_minus = kinematics.pose(q + h * qdot), kinematics.pose(q - h * qdot)
    np.testing.assert_allclose(v[:3], (p_plus[:3] - p_minus[:3]) / (2 * h), atol=1e-8)


def test_trajectory_derivatives_match_finite_differences(kinematics):
    positions = random_configurations(4, seed=1)
    velocities = np.random.default_rng(2).normal(size=(4, 7))
    result = kinematics.trajectory_derivatives(positions, velocities)
    h = 1e-6
    for t, (q, qdot) in enumerate(zip(positions, velocities, strict=True)):
        pose, velocity = kinematics.pose_and_velocity(q, qdot)
        np.testing.assert_allclose(result["pose"][t], pose, atol=1e-15)
        np.testing.assert_allclose(result["pose_velocity"][t], velocity, atol=1e-14)
        np.testing.assert_allclose(result["jacobian"][t], kinematics.jacobian(q), atol=1e-15)
        for j in range(7):
            dq = np.zeros(7)
            dq[j] = h
            d_pose = (kinematics.pose(q + dq) - kinematics.pose(q - dq)) / (2 * h)
            d_velocity = (
                kinematics.pose_velocity(q + dq, qdot) - kinematics.pose_velocity(q - dq, qdot)
            ) / (2 * h)
            np.testing.assert_allclose(result["d_pose_dq"][t][:, j], d_pose, atol=1e-7)
            np.testing.assert_allclose(result["d_velocity_dq"][t][:, j], d_velocity, atol=1e-7)


def test_position_hessians_match_finite_differences_of_the_jacobian(kinematics):
    positions = random_configurations(5, seed=3)
    hessians = position_hessians(kinematics.frames(positions))
    np.testing.assert_array_equal(hessians, np.swapaxes(hessians, 1, 2))  # symmetric in (a, b)
    h = 1e-6
    for b in range(7):
        dq = np.zeros(7)
        dq[b] = h
        plus = kinematics.trajectory_derivatives(positions + dq, np.zeros((5, 7)))["jacobian"]
        minus = kinematics.trajectory_derivatives(positions - dq, np.zeros((5, 7)))["jacobian"]
        d_jv = (plus[:, :3, :] - minus[:, :3, :]) / (2 * h)  # d Jv_a / dq_b, (T, 3, a)
        np.testing.assert_allclose(hessians[:, :, b, :], np.swapaxes(d_jv, 1, 2), atol=1e-8)


def test_batched_kinematics_are_mujocos_bit_for_bit(model, kinematics):
    """The vectorized chain repeats mj_kinematics' operations: site frame, joint axes and
    anchors equal MuJoCo's exactly (so the reference's poses equal the environment's)."""
    rng = np.random.default_rng(11)
    positions = rng.uniform(-np.pi, np.pi, size=(400, 7))
    positions[:3] = 0.0  # identity rotations take MuJoCo's special cases
    positions[3:6, ::2] = 0.0
    frames = kinematics.frames(positions)
    data = mujoco.MjData(model)
    for t, q in enumerate(positions):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        site = kinematics.site_id
        np.testing.assert_array_equal(frames.site_position[t], data.site_xpos[site])
        np.testing.assert_array_equal(frames.site_rotation[t].ravel(), data.site_xmat[site])
        np.testing.assert_array_equal(frames.axes[t], data.xaxis)
        np.testing.assert_array_equal(frames.anchors[t], data.xanchor)


def test_frames_kernel_is_mj_kinematics_bit_for_bit(model):
    """The one frames kernel, which the dynamics runs too: every body's position, quaternion,
    rotation matrix and joint axis and the end-effector site frame equal mj_kinematics' at
    random postures over and beyond the joint ranges."""
    chain, site_id = serial_chain(model), model.site("end_effector").id
    site = site_offset(model, site_id)
    frames = allocate_body_frames(model.nv)
    site_xpos, site_xmat = np.empty(3), np.empty(9)
    data = mujoco.MjData(model)
    rng = np.random.default_rng(12)
    for q in np.vstack([random_configurations(50, seed=13), rng.uniform(-4, 4, (50, 7))]):
        body_frames(chain.geometry, q, frames)
        site_frame(site, frames, site_xpos, site_xmat)
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        np.testing.assert_array_equal(frames.xpos, data.xpos[1:])
        np.testing.assert_array_equal(frames.xquat, data.xquat[1:])
        np.testing.assert_array_equal(frames.xmat, data.xmat[1:])
        np.testing.assert_array_equal(frames.xaxis, data.xaxis)
        np.testing.assert_array_equal(frames.xpos, data.xanchor)
        np.testing.assert_array_equal(site_xpos, data.site_xpos[site_id])
        np.testing.assert_array_equal(site_xmat, data.site_xmat[site_id])


def test_site_must_be_on_the_last_body():
    chain = mujoco.MjModel.from_xml_string(
        "<mujoco><worldbody>"
        "<body><joint type='hinge'/><geom size='0.1'/><site name='end_effector'/>"
        "<body><joint type='hinge'/><geom size='0.1'/></body></body>"
        "</worldbody></mujoco>"
    )
    with pytest.raises(ValueError, match="last body"):
        ArmKinematics(chain)


def test_batched_trajectory_matches_mujoco_jacobian(kinematics):
    """pose, J (mj_jacSite) and J qdot along random states, to 1e-12."""
    positions = random_configurations(50, seed=4)
    velocities = np.random.default_rng(5).normal(scale=2.0, size=(50, 7))
    poses, pose_velocities = kinematics.trajectory(positions, velocities)
    result = kinematics.trajectory_derivatives(positions, velocities)
    np.testing.assert_array_equal(result["pose"], poses)
    np.testing.assert_array_equal(result["pose_velocity"], pose_velocities)
    for t, (q, qdot) in enumerate(zip(positions, velocities, strict=True)):
        pose, velocity = kinematics.pose_and_velocity(q, qdot)
        np.testing.assert_array_equal(poses[t], pose)
        np.testing.assert_allclose(pose_velocities[t], velocity, rtol=0, atol=1e-12)
        np.testing.assert_allclose(
            result["jacobian"][t], kinematics.jacobian(q), rtol=0, atol=1e-12
        )


def test_velocity_derivative_matches_differences_of_the_batched_velocity(kinematics):
    """d(J qdot)/dq of the prefix/suffix-sum formula against central differences, 50 states."""
    positions = random_configurations(50, seed=6)
    velocities = np.random.default_rng(7).normal(size=(50, 7))
    result = kinematics.trajectory_derivatives(positions, velocities)
    h = 1e-6
    for j in range(7):
        shift = np.zeros(7)
        shift[j] = h
        plus = kinematics.trajectory(positions + shift, velocities)
        minus = kinematics.trajectory(positions - shift, velocities)
        np.testing.assert_allclose(
            result["d_velocity_dq"][:, :, j], (plus[1] - minus[1]) / (2 * h), rtol=0, atol=1e-8
        )
        d_pose = (plus[0] - minus[0]) / (2 * h)
        np.testing.assert_allclose(result["d_pose_dq"][:, :, j], d_pose, rtol=0, atol=1e-7)


def test_rejects_a_model_that_is_not_a_serial_hinge_chain():
    branched = mujoco.MjModel.from_xml_string(
        "<mujoco><worldbody>"
        "<body><joint type='hinge'/><geom size='0.1'/></body>"
        "<body><joint type='hinge'/><geom size='0.1'/><site name='end_effector'/></body>"
        "</worldbody></mujoco>"
    )
    with pytest.raises(ValueError, match="serial chain"):
        ArmKinematics(branched)
