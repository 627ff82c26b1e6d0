"""One source of truth: the DDP optimum, replayed through ``env.step``, is the same trajectory
with the same cost (everything else rests on it)."""

import gymnasium as gym
import numpy as np
import pytest

import mybot_env  # noqa: F401  (registers the ids)
from mybot.planning.plan import plan


@pytest.fixture(scope="module")
def optimum():
    return plan(preset="default")


def test_ddp_controls_through_env_reproduce_states_and_cost(optimum):
    env = gym.make("mybot_env:MyBotArm-v0")
    observation, _ = env.reset(seed=0)
    unwrapped = env.unwrapped
    np.testing.assert_array_equal(unwrapped.state, optimum.X[0])
    total_reward, states = 0.0, [unwrapped.state]
    for u in optimum.U:
        action = unwrapped.action_from_torque_rate(u)
        assert np.all(np.abs(action) <= 1), "the DDP optimum must pass the action bound unclipped"
        observation, reward, terminated, truncated, info = env.step(action)
        assert not info["action_clipped"]
        total_reward += reward
        states.append(unwrapped.state)
    assert truncated and not terminated
    np.testing.assert_allclose(np.array(states), optimum.X, rtol=0, atol=1e-12)
    assert -total_reward == pytest.approx(optimum.cost, rel=1e-9)
    assert optimum.cost < optimum.cost_history[0]  # and it beats the reference
