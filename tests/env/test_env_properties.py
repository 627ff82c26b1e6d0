"""Property-based tests of the environments: random and extreme action sequences."""

import functools
import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from mybot_env.cost import trajectory_cost
from mybot_env.dynamics import rollout
from mybot_env.envs import MyBotArmEnv, MyBotArmReachEnv
from mybot_env.kinematics import ArmKinematics
from mybot_env.model import load_model

HORIZON = 25
FLOAT32_MAX = float(np.finfo(np.float32).max)
EXTREMES = [0.0, 1.0, -1.0, 1.0000001, 1e6, -1e6, FLOAT32_MAX, -FLOAT32_MAX, 1e-45, -1e-300]


@functools.cache
def paper_env(action_scale: float = 64.0) -> MyBotArmEnv:
    return MyBotArmEnv(horizon=HORIZON, action_scale=action_scale, reset_noise_scale=0.02)


@functools.cache
def model_and_kinematics():
    model = load_model(0.01)
    return model, ArmKinematics(model)


def action_arrays(dtype) -> st.SearchStrategy[np.ndarray]:
    width = 32 if dtype == np.float32 else 64
    elements = st.one_of(
        st.floats(-1.5, 1.5, width=width),
        st.floats(-1e6, 1e6, width=width),
        st.sampled_from(EXTREMES).map(lambda x: float(np.asarray(x, dtype))),
    )
    return hnp.arrays(dtype, 7, elements=elements)


episodes_of_actions = st.sampled_from([np.float32, np.float64]).flatmap(
    lambda dtype: st.lists(action_arrays(dtype), min_size=HORIZON, max_size=HORIZON)
)


@settings(max_examples=60, deadline=None)
@given(actions=episodes_of_actions, seed=st.integers(0, 2**32 - 1))
def test_random_and_extreme_actions_stay_finite_and_cost_what_is_applied(actions, seed):
    env = paper_env()
    obs, _ = env.reset(seed=seed)
    states, applied, total_reward = [env.state], [], 0.0
    for action in actions:
        obs, reward, terminated, truncated, info = env.step(action)
        assert obs.dtype == np.float64 and env.observation_space.contains(obs)
        assert np.all(np.isfinite(obs)) and math.isfinite(reward) and reward <= 0
        assert not terminated and not info["diverged"]
        assert info["action_clipped"] == bool(np.any(np.abs(action) > 1))
        torque_rate = np.clip(action.astype(float), -1, 1) * env.action_scale
        np.testing.assert_array_equal(info["torque_rate"], torque_rate)
        w3 = env.task.weights.torque_rate
        expected_torque_term = 0.5 * env.task.timestep * float(torque_rate @ (w3 * torque_rate))
        assert math.isclose(-info["reward_torque_rate"], expected_torque_term, rel_tol=1e-12)
        states.append(env.state)
        applied.append(info["torque_rate"])
        total_reward += reward
    assert truncated

    # Minus the return is the shared cost's J, and the states are the model's own rollout.
    model, kinematics = model_and_kinematics()
    model_states = rollout(model, states[0], np.array(applied))
    np.testing.assert_array_equal(np.array(states), model_states)
    cost = trajectory_cost(env.cost, kinematics, model_states, np.array(applied))
    assert math.isclose(-total_reward, cost.total, rel_tol=1e-9)


@settings(max_examples=30, deadline=None)
@given(actions=st.lists(action_arrays(np.float64), min_size=1, max_size=HORIZON))
def test_a_huge_action_scale_ends_in_divergence_never_in_nan(actions):
    env = paper_env(action_scale=1e12)
    env.reset(seed=0)
    for action in actions:
        obs, reward, terminated, truncated, info = env.step(action)
        assert np.all(np.isfinite(obs)) and math.isfinite(reward)
        assert terminated == info["diverged"]
        if terminated or truncated:
            break


@settings(max_examples=40, deadline=None)
@given(
    action=action_arrays(np.float64),
    index=st.integers(0, 6),
    bad=st.sampled_from([math.nan, math.inf, -math.inf]),
)
def test_non_finite_entries_raise_value_error(action, index, bad):
    env = paper_env()
    env.reset(seed=0)
    action[index] = bad
    try:
        env.step(action)
    except ValueError as error:
        assert "finite" in str(error)
    else:
        raise AssertionError(f"{action} was accepted")
    assert env.step_index == 0


def normal_quotient(torque_rate: float) -> bool:
    """u / 64 keeps every bit unless it underflows to a subnormal number (|u| < 1.4e-306)."""
    return torque_rate == 0 or abs(torque_rate) / 64 >= np.finfo(np.float64).tiny


@settings(max_examples=60, deadline=None)
@given(torque_rate=hnp.arrays(np.float64, 7, elements=st.floats(-64, 64).filter(normal_quotient)))
def test_torque_rates_round_trip_exactly_through_actions(torque_rate):
    env = paper_env()
    action = env.action_from_torque_rate(torque_rate)
    assert np.all(np.abs(action) <= 1)
    np.testing.assert_array_equal(env.torque_rate_from_action(action), torque_rate)


@functools.cache
def reach_env() -> MyBotArmReachEnv:
    return MyBotArmReachEnv()


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_reach_reset_always_finds_a_reachable_task(seed):
    env = reach_env()
    obs, info = env.reset(seed=seed)
    reference = env.reference
    assert reference.start_ik.residual < env.task.ik_tolerance
    assert reference.target_ik.residual < env.task.ik_tolerance
    assert np.all(np.isfinite(obs)) and info["position_error"] == 0.0
    assert np.all(reference.states[:, 3] <= 0)
