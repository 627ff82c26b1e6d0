"""Seeding SAC/TD3 replay buffers with demonstration transitions (agents.replay_seeding)."""

import copy
from dataclasses import replace

import numpy as np
import pytest
import torch
from stable_baselines3 import PPO, SAC, TD3
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecNormalize

from mybot.agents.collection import collect_demonstrations
from mybot.agents.demonstrations import Demonstrations, load_demonstrations
from mybot.agents.replay_seeding import seed_replay_buffer

torch.set_num_threads(1)
ENV_ID = "mybot_env:MyBotArm-v0"
SMALL = {"policy_kwargs": {"net_arch": [16]}}


@pytest.fixture(scope="module")
def demos(tmp_path_factory) -> Demonstrations:
    directory = tmp_path_factory.mktemp("demos")
    return load_demonstrations(collect_demonstrations(ENV_ID, 2, directory, progress=False))


def _agent(cls, env, **kwargs):
    return cls("MlpPolicy", env, seed=0, **{**copy.deepcopy(SMALL), **kwargs})


@pytest.mark.parametrize("cls", [SAC, TD3])
def test_buffer_holds_the_demonstrations_with_scaled_actions_and_dones(cls, demos):
    model = _agent(cls, make_vec_env(ENV_ID, 1), buffer_size=1000, learning_starts=1000)
    result = seed_replay_buffer(model, demos)
    buffer, count = model.replay_buffer, len(demos)
    assert (result.transitions, buffer.pos) == (count, count) == (400, 400)
    np.testing.assert_array_equal(buffer.observations[:count, 0], demos.observations)
    np.testing.assert_array_equal(buffer.next_observations[:count, 0], demos.next_observations)
    expected = model.policy.scale_action(demos.actions).astype(np.float32)
    np.testing.assert_array_equal(buffer.actions[:count, 0], expected)
    np.testing.assert_array_equal(buffer.rewards[:count, 0], demos.rewards.astype(np.float32))
    ends = np.flatnonzero(buffer.dones[:count, 0])
    np.testing.assert_array_equal(ends, [199, 399])  # the truncations at N
    np.testing.assert_array_equal(buffer.timeouts[:count, 0], buffer.dones[:count, 0])
    # SB3 samples done * (1 - timeout): the critic bootstraps through the time limit.
    samples = buffer._get_samples(np.arange(count))
    assert not samples.dones.any()
    assert (result.learning_starts, result.previous_learning_starts) == (600, 1000)
    assert model.learning_starts == 600


def test_without_timeout_handling_the_horizon_is_terminal(demos):
    model = _agent(
        SAC,
        make_vec_env(ENV_ID, 1),
        buffer_size=1000,
        replay_buffer_kwargs={"handle_timeout_termination": False},
    )
    seed_replay_buffer(model, demos)
    samples = model.replay_buffer._get_samples(np.array([198, 199]))
    np.testing.assert_array_equal(samples.dones.numpy().ravel(), [0.0, 1.0])


def test_a_diverged_episode_is_terminal_not_a_timeout(demos):
    terminated = np.zeros(len(demos), dtype=bool)
    terminated[199] = True
    truncated = demos.truncated.copy()
    truncated[199] = False
    diverged = replace(demos, terminated=terminated, truncated=truncated)
    model = _agent(TD3, make_vec_env(ENV_ID, 1), buffer_size=1000)
    seed_replay_buffer(model, diverged)
    buffer = model.replay_buffer
    assert (buffer.dones[199, 0], buffer.timeouts[199, 0]) == (1.0, 0.0)
    assert buffer._get_samples(np.array([199])).dones.item() == 1.0


def test_actions_go_through_scale_action_for_a_wider_box():
    # Pendulum's Box(-2, 2): the buffer must hold a / 2, SB3's scaled action.
    env = make_vec_env("Pendulum-v1", 1)
    count = 10
    rng = np.random.default_rng(0)
    actions = rng.uniform(-2, 2, (count, 1))
    actions[0] = 3.0  # beyond the bound: clipped as env.step clips, then scaled to 1
    demos = Demonstrations(
        observations=rng.normal(size=(count, 3)),
        actions=actions,
        rewards=rng.normal(size=count),
        next_observations=rng.normal(size=(count, 3)),
        terminated=np.zeros(count, dtype=bool),
        truncated=np.arange(count) == count - 1,
        episode_starts=np.arange(count) == 0,
        episode_costs=np.zeros(1),
        episode_seeds=np.zeros(1, dtype=np.int64),
        metadata={"env_id": "Pendulum-v1"},
    )
    model = _agent(SAC, env, buffer_size=100, learning_starts=5)
    result = seed_replay_buffer(model, demos)
    stored = model.replay_buffer.actions[:count, 0, 0]
    np.testing.assert_allclose(stored, np.clip(actions[:, 0], -2, 2) / 2, rtol=1e-6)
    assert stored[0] == 1.0
    assert result.learning_starts == 0  # 10 seeded >= 5: no random warm-up left


def test_raw_observations_are_stored_under_vecnormalize(demos):
    env = VecNormalize(make_vec_env(ENV_ID, 1))
    model = _agent(SAC, env, buffer_size=1000)
    seed_replay_buffer(model, demos)
    np.testing.assert_array_equal(model.replay_buffer.observations[:400, 0], demos.observations)


def test_with_two_envs_the_odd_transition_is_left_out(demos):
    odd = replace(
        demos,
        **{
            name: getattr(demos, name)[:201]
            for name in (
                "observations",
                "actions",
                "rewards",
                "next_observations",
                "terminated",
                "truncated",
                "episode_starts",
            )
        },
    )
    model = _agent(SAC, make_vec_env(ENV_ID, 2), buffer_size=1000)
    with pytest.warns(UserWarning, match="1 of 201 demonstration transitions left out"):
        result = seed_replay_buffer(model, odd)
    assert result.transitions == 200 and model.replay_buffer.pos == 100
    np.testing.assert_array_equal(model.replay_buffer.observations[0, 1], odd.observations[1])


def test_clear_errors(demos):
    with pytest.raises(ValueError, match="off-policy agent"):
        seed_replay_buffer(PPO("MlpPolicy", make_vec_env(ENV_ID, 1), n_steps=64), demos)
    with pytest.raises(ValueError, match="raise buffer_size above 400"):
        seed_replay_buffer(_agent(SAC, make_vec_env(ENV_ID, 1), buffer_size=100), demos)
    wrong = replace(demos, observations=demos.observations[:, :40])
    with pytest.raises(ValueError, match="another env"):
        seed_replay_buffer(_agent(SAC, make_vec_env(ENV_ID, 1), buffer_size=1000), wrong)
