"""The reference_residual keyword: residual torque rates on top of the reference's feedforward."""

from __future__ import annotations

from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import mybot_env  # noqa: F401
from mybot_env.cost import trajectory_cost
from mybot_env.envs import MyBotArmReachEnv
from mybot_env.envs.reference_residual import (
    JOINT_RANGE_DISTANCES,
    REFERENCE_TORQUE_RATE,
    RESIDUAL_OBSERVATION_DIM,
    STATE_ERROR,
    ReferenceResidual,
)
from mybot_env.task import Task


def _residual_env(env_id: str = "MyBotArmReach-v0", **kwargs) -> gym.Env:
    return gym.make(env_id, reference_residual=True, **kwargs)


@pytest.mark.parametrize("env_id", ["MyBotArm-v0", "MyBotArmReach-v0"])
def test_zero_residual_replays_the_reference_and_its_cost(env_id):
    env = _residual_env(env_id)
    observation, _ = env.reset(seed=7)
    arm = env.unwrapped
    reference = arm.reference
    total = 0.0
    for i in range(arm.cost.horizon):
        assert np.array_equal(observation[STATE_ERROR], arm.state - reference.states[i])
        assert np.array_equal(observation[REFERENCE_TORQUE_RATE], reference.actions[i])
        observation, reward, terminated, truncated, info = env.step(np.zeros(7))
        assert np.array_equal(info["torque_rate"], reference.actions[i])
        total += reward
    assert truncated and not terminated
    assert np.max(np.abs(observation[STATE_ERROR])) < 1e-9  # the reference is a replay
    independent = trajectory_cost(arm.cost, arm.kinematics, reference.states, reference.actions)
    assert -total == pytest.approx(independent.total, rel=1e-9)


def test_action_adds_scaled_residual_and_observation_is_the_plain_one_extended():
    plain, residual = gym.make("MyBotArmReach-v0"), _residual_env(residual_scale=4.0)
    plain_obs, _ = plain.reset(seed=3)
    residual_obs, _ = residual.reset(seed=3)
    assert residual_obs.shape == (RESIDUAL_OBSERVATION_DIM,)
    assert np.array_equal(residual_obs[: plain_obs.size], plain_obs)
    rng = np.random.default_rng(0)
    for i in range(20):
        a = rng.uniform(-1, 1, 7)
        u = plain.unwrapped.reference.actions[i] + 4.0 * a
        plain_obs, plain_reward, *_ = plain.step(plain.unwrapped.action_from_torque_rate(u))
        residual_obs, reward, _, _, info = residual.step(a)
        assert np.allclose(info["torque_rate"], u, rtol=0, atol=1e-12)
        assert reward == pytest.approx(plain_reward, rel=1e-12)
        assert np.allclose(residual_obs[: plain_obs.size], plain_obs, rtol=0, atol=1e-12)


def test_residual_env_passes_both_env_checkers_and_remakes_from_its_spec():
    env = _residual_env()
    check_env(ReferenceResidual(MyBotArmReachEnv()), skip_render_check=True)
    sb3_check_env(ReferenceResidual(MyBotArmReachEnv()), warn=False)
    again = gym.make(env.spec)
    first, _ = env.reset(seed=11)
    second, _ = again.reset(seed=11)
    assert np.array_equal(first, second)


def test_default_envs_are_unchanged_and_bad_keywords_say_what_to_do():
    assert type(gym.make("MyBotArmReach-v0").env.env.env) is MyBotArmReachEnv  # no wrapper
    with pytest.raises(ValueError, match="reference_residual must be True or False"):
        gym.make("MyBotArmReach-v0", reference_residual="yes")
    with pytest.raises(ValueError, match="only with reference_residual=True"):
        gym.make("MyBotArmReach-v0", residual_scale=2.0)
    with pytest.raises(ValueError, match="residual_scale must be a positive number"):
        _residual_env(residual_scale=0.0)
    env = _residual_env()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="7 finite numbers"):
        env.step(np.array([np.nan] * 7))
    with pytest.raises(TypeError, match="wraps a MyBotArmEnv"):
        ReferenceResidual(env)


def test_joint_range_observation_is_each_joints_distance_to_the_barriers_thresholds():
    plain, env = _residual_env(), _residual_env(joint_range_observation=True)
    plain_obs, _ = plain.reset(seed=5)
    observation, _ = env.reset(seed=5)
    assert env.observation_space.shape == observation.shape == (JOINT_RANGE_DISTANCES.stop,)
    assert np.array_equal(observation[:RESIDUAL_OBSERVATION_DIM], plain_obs)
    arm = env.unwrapped
    barrier = arm.cost.joint_range
    # push every joint one way until some crosses its threshold: a distance is negative exactly
    # when the step from that state is charged the joint-range term (l_i of x_i, eq. 7)
    crossed = False
    for _ in range(arm.cost.horizon):
        distances = observation[JOINT_RANGE_DISTANCES]
        q = arm.state[:7]
        assert np.array_equal(distances, np.concatenate([q - barrier.lower, barrier.upper - q]))
        observation, _, terminated, truncated, info = env.step(np.ones(7))
        charged = info["reward_joint_range"] < 0
        assert charged == bool(np.any(distances < 0))
        crossed |= charged
        if terminated or truncated:
            break
    assert crossed


def test_joint_range_observation_needs_the_residual_env_and_a_joint_range_term():
    with pytest.raises(ValueError, match="only with reference_residual=True"):
        gym.make("MyBotArmReach-v0", joint_range_observation=True)
    with pytest.raises(ValueError, match="joint_range_observation must be True or False"):
        _residual_env(joint_range_observation=1)
    no_barrier = replace(Task(), joint_range_weight=0.0)
    with pytest.raises(ValueError, match="needs a task with a joint-range term"):
        _residual_env("MyBotArm-v0", task=no_barrier, joint_range_observation=True)
