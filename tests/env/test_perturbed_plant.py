"""The ``plant`` keyword: a seeded perturbed plant that steps while the reference, the cost and the
observation stay the nominal model's (mybot_env.envs.perturbed_plant)."""

import copy
import pickle
import warnings

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import mybot_env  # noqa: F401  (registers the ids)
from mybot_env.envs import MyBotArmEnv, MyBotArmReachEnv
from mybot_env.envs.perturbed_plant import MEASURED, PlantParameters, PlantPerturbation
from mybot_env.envs.reference_residual import STATE_ERROR
from mybot_env.model import load_model
from mybot_env.registration import PORTABLE_REACH_ENV_ID

INERTIAL = PlantPerturbation(mass_scale=0.2, inertia_scale=0.3, com_offset=0.02)
PLANT_KEYS = ("mass_scale", "inertia_scale", "com_offset", "damping", "frictionloss")


def run(env, actions):
    """Observations, rewards, infos and true states of ``actions`` from the current reset."""
    observations, rewards, infos, states = [], [], [], []
    for action in actions:
        observation, reward, terminated, truncated, info = env.step(action)
        observations.append(observation)
        rewards.append(reward)
        infos.append(info)
        states.append(env.unwrapped.state)
        if terminated or truncated:
            break
    return np.array(observations), np.array(rewards), infos, np.array(states)


def full_mass_matrix(model, q):
    """M(q) of ``model`` from its composite rigid bodies only (no factorization, so a model
    with massless links works too)."""
    data = mujoco.MjData(model)
    data.qpos[:] = q
    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)
    mujoco.mj_crb(model, data)
    matrix = np.empty((model.nv, model.nv))
    mujoco.mj_fullM(model, data, matrix)
    return matrix


def test_the_seed_decides_the_plant_and_not_the_task():
    env = MyBotArmReachEnv(plant=INERTIAL)
    nominal = MyBotArmReachEnv()
    first = env.reset(seed=1)[1]
    again = env.reset(seed=1)[1]
    other = env.reset(seed=2)[1]
    for key in PLANT_KEYS:
        np.testing.assert_array_equal(first[f"plant_{key}"], again[f"plant_{key}"])
    assert not np.array_equal(first["plant_mass_scale"], other["plant_mass_scale"])
    assert not np.array_equal(first["plant_com_offset"], other["plant_com_offset"])
    # within the documented ranges, and what the plant model holds (Table I's values scaled)
    table = load_model()
    assert np.all(np.abs(other["plant_mass_scale"] - 1) <= 0.2)
    assert np.all(np.abs(other["plant_inertia_scale"] - 1) <= 0.3)
    assert np.all(np.linalg.norm(other["plant_com_offset"], axis=1) <= 0.02)
    plant = env.plant_model
    np.testing.assert_allclose(plant.body_mass[1:], table.body_mass[1:] * other["plant_mass_scale"])
    np.testing.assert_allclose(
        plant.body_ipos[1:], table.body_ipos[1:] + other["plant_com_offset"], atol=1e-15
    )
    np.testing.assert_array_equal(env.model.body_mass, table.body_mass)  # nominal untouched
    # the task of a seed is the nominal env's: the plant draws from a stream of its own
    nominal.reset(seed=2)
    np.testing.assert_array_equal(env.reference.states, nominal.reference.states)
    # a fixed plant seed: the plant of the first episode after reset(seed=s), every episode
    fixed = MyBotArmEnv(plant=PlantPerturbation(mass_scale=0.2, com_offset=0.02, seed=1))
    for seed in (5, None):
        info = fixed.reset(seed=seed)[1]
        np.testing.assert_array_equal(info["plant_mass_scale"], first["plant_mass_scale"])
        np.testing.assert_array_equal(info["plant_com_offset"], first["plant_com_offset"])


def test_zero_mismatch_is_the_nominal_env_bit_for_bit():
    kwargs = {"reset_noise_scale": 0.05}
    nominal, zero = MyBotArmReachEnv(**kwargs), MyBotArmReachEnv(plant={}, **kwargs)
    observation, info = nominal.reset(seed=4)
    zero_observation, zero_info = zero.reset(seed=4)
    assert zero_observation.tobytes() == observation.tobytes()
    assert zero_info["position_error"] == info["position_error"]
    for key in ("mass_scale", "inertia_scale"):
        np.testing.assert_array_equal(zero_info[f"plant_{key}"], np.ones(7))
    actions = np.random.default_rng(0).uniform(-1.2, 1.2, (200, 7))  # some clipped
    outcome, zero_outcome = run(nominal, actions), run(zero, actions)
    assert len(outcome[1]) == 200
    for ours, theirs in zip(zero_outcome[:2], outcome[:2], strict=True):
        assert ours.tobytes() == theirs.tobytes()
    assert zero_outcome[3].tobytes() == outcome[3].tobytes()
    for zero_info, info in zip(zero_outcome[2], outcome[2], strict=True):
        assert set(zero_info) == set(info) | {"applied_torque_rate"}
        for key, value in info.items():
            assert np.asarray(zero_info[key]).tobytes() == np.asarray(value).tobytes(), key
        np.testing.assert_array_equal(zero_info["applied_torque_rate"], info["torque_rate"])


def test_scales_change_the_mass_matrix_as_the_rigid_body_sums_say():
    nominal, q = load_model(), np.array([0.3, -0.2, 0.5, -1.0, 0.4, 0.7, -0.3])
    # one scale s for every link's mass and inertia, the CoMs kept: M(q) scales by s
    s = 1.25
    uniform = PlantParameters(
        np.full(7, s), np.full(7, s), np.zeros((7, 3)), np.zeros(7), np.zeros(7)
    ).applied_to(nominal)
    np.testing.assert_allclose(
        full_mass_matrix(uniform, q), s * full_mass_matrix(nominal, q), rtol=1e-13, atol=1e-16
    )
    # the env's drawn per-link scales: M(q) = sum over links of mu_l M_mass,l + iota_l M_rot,l,
    # each part from a nominal copy with only that link's mass (or rotational inertia)
    env = MyBotArmEnv(plant=PlantPerturbation(mass_scale=0.4, inertia_scale=0.4))
    info = env.reset(seed=3)[1]
    expected = np.zeros((7, 7))
    for link in range(1, 8):
        for field, scale in (("body_mass", "mass_scale"), ("body_inertia", "inertia_scale")):
            part = copy.copy(nominal)
            part.body_mass[:] = 0.0
            part.body_inertia[:] = 0.0
            getattr(part, field)[link] = getattr(nominal, field)[link]
            expected += info[f"plant_{scale}"][link - 1] * full_mass_matrix(part, q)
    plant_matrix = full_mass_matrix(env.plant_model, q)
    np.testing.assert_allclose(plant_matrix, expected, rtol=1e-12, atol=1e-15)
    assert not np.allclose(plant_matrix, full_mass_matrix(nominal, q), rtol=1e-2)


def test_start_torque_holds_the_true_arm_while_the_reference_stays_nominal():
    plant = PlantPerturbation(mass_scale=0.3, inertia_scale=0.3, com_offset=0.03, damping=0.2)
    env, nominal = MyBotArmReachEnv(plant=plant), MyBotArmReachEnv()
    observation = env.reset(seed=6)[0]
    nominal.reset(seed=6)
    np.testing.assert_array_equal(env.reference.states, nominal.reference.states)
    x0 = env.reference.states[0]
    state = env.state
    np.testing.assert_array_equal(state[:14], x0[:14])
    assert np.abs(state[14:] - x0[14:]).max() > 0.05  # the true arm needs another torque
    np.testing.assert_allclose(env.data.qacc, 0.0, atol=1e-9)  # at rest on the plant
    # the gravity torque of the plant, computed apart; the nominal torque would let it fall
    data = mujoco.MjData(env.plant_model)
    data.qpos[:] = x0[:7]
    mujoco.mj_forward(env.plant_model, data)
    np.testing.assert_allclose(state[14:], data.qfrc_bias, rtol=1e-12, atol=1e-12)
    data.act[:] = x0[14:]
    mujoco.mj_forward(env.plant_model, data)
    assert np.abs(data.qacc).max() > 0.1
    # what the controller sees: the true state and errors to the nominal reference
    np.testing.assert_array_equal(observation[:21], state)
    np.testing.assert_allclose(observation[21:33], 0.0, atol=1e-15)


def test_the_delay_shifts_the_applied_torque_rate_by_k_steps():
    k, steps = 3, 30
    delayed = MyBotArmEnv(plant=PlantPerturbation(mass_scale=0.1, action_delay=k))
    undelayed = MyBotArmEnv(plant=PlantPerturbation(mass_scale=0.1))
    delayed.reset(seed=8)
    undelayed.reset(seed=8)
    actions = np.random.default_rng(2).uniform(-0.5, 0.5, (steps, 7))
    shifted = np.concatenate([np.zeros((k, 7)), actions[:-k]])
    _, _, delayed_infos, delayed_states = run(delayed, actions)
    _, _, infos, states = run(undelayed, shifted)
    assert delayed_states.tobytes() == states.tobytes()
    commanded = np.array([info["torque_rate"] for info in delayed_infos])
    applied = np.array([info["applied_torque_rate"] for info in delayed_infos])
    np.testing.assert_array_equal(applied[:k], 0.0)
    np.testing.assert_array_equal(applied[k:], commanded[:-k])
    np.testing.assert_array_equal(commanded, actions * 64.0)
    for delayed_info, info in zip(delayed_infos, infos, strict=True):  # same true errors
        assert delayed_info["reward_pose"] == info["reward_pose"]
        assert delayed_info["torque_change"] == info["torque_change"]


def test_observation_noise_leaves_the_arm_and_torque_noise_follows_the_seed():
    actions = np.random.default_rng(3).uniform(-0.5, 0.5, (200, 7))

    def episode(seed, **fields):
        env = MyBotArmEnv(plant=PlantPerturbation(mass_scale=0.1, **fields))
        first = env.reset(seed=seed)[0]
        observations, rewards, infos, states = run(env, actions)
        return np.vstack([first, observations]), rewards, infos, states

    clean = episode(0)
    noisy = episode(0, observation_noise=1e-3)
    assert noisy[3].tobytes() == clean[3].tobytes()  # the arm's trajectory
    assert noisy[1].tobytes() == clean[1].tobytes()  # the reward is of the true state
    noise = noisy[0][:, MEASURED] - clean[0][:, MEASURED]
    assert 0.9e-3 < noise.std() < 1.1e-3 and abs(noise.mean()) < 1e-4
    np.testing.assert_array_equal(noisy[0][:, MEASURED.stop :], clean[0][:, MEASURED.stop :])

    jittered = episode(0, torque_rate_noise=0.5)
    again = episode(0, torque_rate_noise=0.5, observation_noise=1e-3)
    other = episode(1, torque_rate_noise=0.5)
    assert again[3].tobytes() == jittered[3].tobytes()  # its own stream: same seed, same arm
    assert not np.array_equal(other[3], jittered[3])
    assert not np.array_equal(jittered[3], clean[3])
    jitter = np.array([i["applied_torque_rate"] - i["torque_rate"] for i in jittered[2]])
    assert 0.45 < jitter.std() < 0.55 and abs(jitter.mean()) < 0.05


@pytest.mark.parametrize(
    ("plant", "message"),
    [
        ({"mass_scale": -0.1}, "mass_scale must be a finite number >= 0"),
        ({"inertia_scale": 1.0}, "inertia_scale must be < 1"),
        ({"com_offset": float("nan")}, "com_offset must be a finite number >= 0"),
        ({"damping": [0.1, 0.2]}, r"damping must be a number or 7 numbers \(Nm s/rad\)"),
        ({"frictionloss": -1.0}, "frictionloss must be a finite number >= 0"),
        ({"action_delay": 1.5}, "action_delay must be a whole number of steps >= 0"),
        ({"action_delay": -1}, "action_delay must be a whole number of steps >= 0"),
        ({"action_delay": True}, "action_delay must be a whole number of steps >= 0"),
        ({"torque_rate_noise": -0.1}, "torque_rate_noise must be a finite number >= 0"),
        ({"observation_noise": np.ones(46)}, "observation_noise must be a number or 33"),
        ({"seed": -3}, "seed must be None or an int >= 0"),
        ({"mass": 0.1}, r"unknown plant field\(s\) \['mass'\]"),
        ("strong", "plant must be None, a PlantPerturbation or a dict"),
    ],
)
def test_bad_plants_raise_what_was_wrong(plant, message):
    with pytest.raises(ValueError, match=message):
        MyBotArmEnv(plant=plant)


def test_pickle_resumes_the_plant_and_residuals_observe_the_measured_state():
    plant = PlantPerturbation(
        mass_scale=0.2, frictionloss=0.05, action_delay=2, torque_rate_noise=0.3,
        observation_noise=1e-3,
    )  # fmt: skip
    env = gym.make(PORTABLE_REACH_ENV_ID, reference_residual=True, plant=plant)
    env.reset(seed=9)
    actions = np.random.default_rng(4).uniform(-1, 1, (8, 7))
    for action in actions[:4]:
        observation = env.step(action)[0]
    arm = env.unwrapped
    measured = observation[:21] - arm.reference.states[arm.step_index]
    np.testing.assert_array_equal(observation[STATE_ERROR], measured)
    assert not np.array_equal(observation[:21], arm.state)  # noisy, not the true state
    clones = [pickle.loads(pickle.dumps(env)), copy.deepcopy(env)]
    outcomes = [run(e, actions[4:]) for e in [env, *clones]]
    for outcome in outcomes[1:]:
        for ours, theirs in zip(outcome[:2], outcomes[0][:2], strict=True):
            assert ours.tobytes() == theirs.tobytes()
        assert outcome[3].tobytes() == outcomes[0][3].tobytes()


def test_gymnasium_check_env_on_a_perturbed_env():
    plant = PlantPerturbation(
        mass_scale=0.2, inertia_scale=0.2, com_offset=0.01, damping=0.1, frictionloss=0.05,
        action_delay=1, torque_rate_noise=0.2, observation_noise=1e-3,
    )  # fmt: skip
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(gym.make(PORTABLE_REACH_ENV_ID, plant=plant).unwrapped, skip_render_check=True)
    known = ("observation space minimum value is -infinity", "maximum value is infinity")
    assert [str(w.message) for w in caught if not any(k in str(w.message) for k in known)] == []
