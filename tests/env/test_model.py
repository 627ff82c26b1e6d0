"""The MJCF model against Table I, the frame conventions of docs/model.md and the paper's state."""

import mujoco
import numpy as np
import pytest

from mybot_env.arm_parameters import (
    COM_DISTANCES,
    JOINT_NAMES,
    JOINT_RANGES,
    LINK_LENGTHS,
    MASSES,
    MODEL_INERTIAS,
    TABLE_I_INERTIAS,
    correct_inertia,
    is_physical,
    principal_moments,
)
from mybot_env.dynamics import closed_loop_rollout, get_state, rollout, set_state, step


def body_inertia_tensor(model: mujoco.MjModel, body: int) -> np.ndarray:
    """Reassemble a body's full inertia tensor (body frame) from MuJoCo's principal form."""
    rotation = np.empty(9)
    mujoco.mju_quat2Mat(rotation, model.body_iquat[body])
    rotation = rotation.reshape(3, 3)
    return rotation @ np.diag(model.body_inertia[body]) @ rotation.T


def link_bodies(model):
    return [model.joint(name).bodyid[0] for name in JOINT_NAMES]


def test_joints_named_in_table_order_with_axes_from_their_names(model):
    assert tuple(model.joint(j).name for j in range(model.njnt)) == JOINT_NAMES
    axis_of_letter = {"X": [1, 0, 0], "Y": [0, 1, 0], "Z": [0, 0, 1]}
    for j, name in enumerate(JOINT_NAMES):
        assert model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE
        np.testing.assert_array_equal(model.jnt_axis[j], axis_of_letter[name[-1]])


def test_zero_posture_puts_end_effector_at_p0(model):
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    np.testing.assert_allclose(data.site_xpos[0], [0.0, 0.1, -0.45], atol=1e-15)
    np.testing.assert_allclose(data.xanchor[0], [0, 0, 0], atol=1e-15)  # base frame at joint 1


def test_link_lengths_follow_table_one(model):
    """Joint anchors at zero posture sit one Table I link length apart."""
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    points = np.vstack([data.xanchor, data.site_xpos])
    np.testing.assert_allclose(
        np.linalg.norm(np.diff(points, axis=0), axis=1), LINK_LENGTHS, atol=1e-15
    )


def test_masses_and_centres_of_mass_are_exactly_table_one(model):
    bodies = link_bodies(model)
    np.testing.assert_array_equal(model.body_mass[bodies], MASSES)
    np.testing.assert_allclose(
        np.linalg.norm(model.body_ipos[bodies], axis=1), COM_DISTANCES, atol=1e-15
    )
    assert model.body_ipos[bodies[0]][1] == pytest.approx(0.05)  # link 1 along +y
    assert np.all(model.body_ipos[bodies[2:], 2] <= 0)  # later links hang along -z


def test_table_one_links_4_to_7_are_unphysical_and_1_to_3_are_not():
    assert [is_physical(tensor) for tensor in TABLE_I_INERTIAS] == [True] * 3 + [False] * 4


def test_inertia_correction_is_small_and_keeps_principal_axes():
    for table, corrected in zip(TABLE_I_INERTIAS, MODEL_INERTIAS, strict=True):
        assert is_physical(corrected)
        relative_change = np.linalg.norm(corrected - table) / np.linalg.norm(table)
        assert relative_change < 0.0175  # documented: 1.73 % for links 4-7, 0 for links 1-3
        # same principal axes: the corrected tensor is diagonal in Table I's eigenbasis
        _, axes = np.linalg.eigh(table)
        in_table_axes = axes.T @ corrected @ axes
        np.testing.assert_allclose(in_table_axes - np.diag(np.diag(in_table_axes)), 0, atol=1e-15)
        a, b, c = principal_moments(corrected)
        assert a + b >= c
    for tensor in TABLE_I_INERTIAS[:3]:
        np.testing.assert_array_equal(correct_inertia(tensor), tensor)


def test_model_inertias_match_the_documented_correction(model):
    for body, expected in zip(link_bodies(model), MODEL_INERTIAS, strict=True):
        np.testing.assert_allclose(body_inertia_tensor(model, body), expected, atol=1e-10)


def test_joint_ranges_with_elbow_never_positive(model):
    np.testing.assert_array_equal(model.jnt_range, JOINT_RANGES)
    assert model.jnt_limited.all()
    assert JOINT_RANGES[3, 1] == 0.0


def test_integrator_actuators_make_act_the_joint_torque(model):
    """MuJoCo's (qpos, qvel, act) is the paper's x; ctrl = taudot; RK4 at 0.01 s; g along -z."""
    assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
    assert model.opt.timestep == 0.01
    np.testing.assert_array_equal(model.opt.gravity, [0, 0, -9.81])
    assert model.nu == model.na == 7
    assert np.all(model.actuator_dyntype == mujoco.mjtDyn.mjDYN_INTEGRATOR)
    np.testing.assert_array_equal(model.actuator_trnid[:, 0], np.arange(7))
    data = mujoco.MjData(model)
    data.act[:] = np.arange(1.0, 8.0)
    mujoco.mj_forward(model, data)
    np.testing.assert_allclose(data.qfrc_actuator, np.arange(1.0, 8.0))


def test_step_holds_torque_then_adds_rate(model):
    """Eqs. (15)-(16): q, qdot integrate under tau_i held; tau_{i+1} = tau_i + u Ts."""
    rng = np.random.default_rng(0)
    x = np.concatenate(
        [
            rng.uniform(-0.5, 0.5, 7) * [1, 1, 1, 0, 1, 1, 1] - [0, 0, 0, 0.5, 0, 0, 0],
            rng.normal(size=7),
            rng.normal(size=7),
        ]
    )
    u = rng.normal(size=7)
    data = mujoco.MjData(model)
    set_state(data, x)
    step(model, data, u)
    held = mujoco.MjData(model)
    set_state(held, x)
    mujoco.mj_step(model, held)  # ctrl = 0 keeps act constant through the RK4 stages
    np.testing.assert_array_equal(get_state(data)[:14], get_state(held)[:14])
    np.testing.assert_allclose(data.act, x[14:] + 0.01 * u, rtol=1e-15)
    np.testing.assert_array_equal(rollout(model, x, u[None])[1], get_state(data))


def test_gravity_pulls_the_horizontal_arm_down(model):
    """A physical sanity check of masses and axes: with SHY = -pi/2 (arm forward), zero
    torque makes the arm fall (SHY increases back toward hanging)."""
    x = np.zeros(21)
    x[0] = -np.pi / 2
    states = rollout(model, x, np.zeros((10, 7)))
    assert states[-1, 7] > 0.5


def test_compiled_rollouts_are_python_loops_of_step(model, paper_reference):
    """rollout and closed_loop_rollout run MuJoCo's mj_step from compiled code: the same states
    as calling step() in Python (bit for bit open loop; the feedback sums in another order)."""
    X, U = paper_reference.states, paper_reference.actions
    data = mujoco.MjData(model)
    set_state(data, X[0])
    expected = [X[0]]
    for u in U:
        step(model, data, u)
        expected.append(get_state(data))
    np.testing.assert_array_equal(rollout(model, X[0], U), expected)

    rng = np.random.default_rng(5)
    gains = 0.1 * rng.normal(size=(len(U), 7, 21))
    feedforward = U + rng.normal(size=U.shape)
    u_min, u_max = -3.0 * np.ones(7), 2.0 * np.ones(7)
    states, controls = closed_loop_rollout(model, None, X, feedforward, gains, u_min, u_max)
    mujoco.mj_resetData(model, data)
    x, expected_states, expected_controls = X[0], [X[0]], []
    for i in range(len(U)):
        u = np.clip(feedforward[i] + gains[i] @ (x - X[i]), u_min, u_max)
        set_state(data, x)
        step(model, data, u)
        x = get_state(data)
        expected_states.append(x)
        expected_controls.append(u)
    assert np.any(controls == u_max) and np.any(controls == u_min)  # the clip acted
    np.testing.assert_allclose(controls, expected_controls, rtol=0, atol=1e-12)
    np.testing.assert_allclose(states, expected_states, rtol=0, atol=1e-10)


def test_closed_loop_rollout_rejects_mismatched_shapes(model, paper_reference):
    X, U = paper_reference.states, paper_reference.actions
    gains = np.zeros((len(U), 7, 21))
    with pytest.raises(ValueError, match=r"gains has shape \(200, 7, 14\)"):
        closed_loop_rollout(model, None, X, U, gains[:, :, :14])
    with pytest.raises(ValueError, match=r"nominal_states has shape \(200, 21\)"):
        closed_loop_rollout(model, None, X[:-1], U, gains)


def test_rollouts_leave_their_inputs_alone(model, paper_reference):
    """The compiled loops write only their own outputs: read-only inputs are accepted and
    keep their values, and the returned controls are a new array."""
    X, U = paper_reference.states, paper_reference.actions
    frozen_U, frozen_X = U.copy(), X.copy()
    gains = np.zeros((len(U), 7, 21))
    for array in (frozen_U, frozen_X, gains):
        array.flags.writeable = False
    states = rollout(model, frozen_X[0], frozen_U)
    np.testing.assert_array_equal(states, rollout(model, X[0], U))
    closed, controls = closed_loop_rollout(model, None, frozen_X, frozen_U, gains)
    np.testing.assert_array_equal(closed, states)
    np.testing.assert_array_equal(controls, U)
    assert not np.shares_memory(controls, frozen_U)
    np.testing.assert_array_equal(frozen_U, U)
    np.testing.assert_array_equal(frozen_X, X)
