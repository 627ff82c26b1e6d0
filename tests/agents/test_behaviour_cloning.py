"""Behaviour cloning (and DAgger) of SB3 policies on DDP demonstrations."""

from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3 import PPO, SAC, TD3
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecNormalize

from mybot.agents.behaviour_cloning import (
    BehaviourCloningConfig,
    behaviour_clone,
    fit_observation_normalization,
)
from mybot.agents.collection import collect_demonstrations
from mybot.agents.demonstrations import Demonstrations, load_demonstrations
from mybot.agents.evaluation import evaluate_policy_cost
from mybot.agents.expert import DDPExpert

torch.set_num_threads(1)
ENV_ID = "mybot_env:MyBotArm-v0"
FAST = BehaviourCloningConfig(epochs=40, batch_size=50, learning_rate=1e-3)


@pytest.fixture(scope="module")
def demos(tmp_path_factory) -> Demonstrations:
    directory = tmp_path_factory.mktemp("demos")
    return load_demonstrations(collect_demonstrations(ENV_ID, 1, directory, progress=False))


def _cost(policy, normalize=None) -> float:
    return evaluate_policy_cost(policy, ENV_ID, [0], normalize_observation=normalize).mean("cost")


class _Random:
    def __init__(self) -> None:
        self.rng = np.random.default_rng(0)

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        return self.rng.uniform(-1, 1, 7), state


def _ppo(env=None):
    env = env or make_vec_env(ENV_ID, 1)
    return PPO("MlpPolicy", env, n_steps=64, seed=0, policy_kwargs={"log_std_init": -3.0})


def test_bc_lowers_the_loss_and_beats_a_random_policy(demos):
    model = _ppo()
    before = _cost(model)
    result = behaviour_clone(model, demos, FAST)
    assert len(result.losses) == FAST.epochs and result.fit_sizes == [200]
    assert result.losses[-1] < 0.01 * result.losses[0]
    assert result.action_mse < 1e-5
    cloned, random = _cost(model), _cost(_Random())
    assert random > 20  # uniform actions saturate the torque rate
    assert cloned < 0.1 * random and cloned < before


def test_log_prob_loss_fits_the_ppo_gaussian_and_shrinks_its_spread(demos):
    model = _ppo()
    result = behaviour_clone(model, demos, replace(FAST, loss="log_prob"))
    assert result.loss == "log_prob" and result.losses[-1] < result.losses[0]
    assert model.policy.log_std.max().item() < -3.0


@pytest.mark.parametrize("cls", [SAC, TD3])
def test_actors_are_fitted_in_the_scaled_action_space(cls, demos):
    model = cls("MlpPolicy", make_vec_env(ENV_ID, 1), buffer_size=10, seed=0)
    result = behaviour_clone(model, demos, FAST)
    assert result.losses[-1] < 0.01 * result.losses[0]
    observations = torch.as_tensor(demos.observations[:5], dtype=torch.float32)
    with torch.no_grad():
        actions = model.policy.actor(observations, deterministic=True) if cls is SAC else None
        actions = model.policy.actor(observations) if cls is TD3 else actions
    target = model.policy.scale_action(demos.actions[:5])
    np.testing.assert_allclose(actions.numpy(), target, atol=3e-3)
    if cls is TD3:  # the target actor starts from the clone
        for a, b in zip(
            model.policy.actor.parameters(), model.policy.actor_target.parameters(), strict=True
        ):
            torch.testing.assert_close(a, b)


def test_sac_log_prob_loss_decreases(demos):
    model = SAC("MlpPolicy", make_vec_env(ENV_ID, 1), buffer_size=10, seed=0)
    result = behaviour_clone(model, demos, replace(FAST, loss="log_prob"))
    # The squashed-Gaussian log-likelihood spikes from epoch to epoch: judge the last ten.
    assert np.median(result.losses[-10:]) < result.losses[0] - 10


def test_vecnormalize_statistics_come_from_the_demonstrations(demos):
    env = VecNormalize(make_vec_env(ENV_ID, 1))
    fit_observation_normalization(env, demos.observations)
    np.testing.assert_allclose(env.obs_rms.mean, demos.observations.mean(axis=0))
    np.testing.assert_allclose(env.obs_rms.var, demos.observations.var(axis=0))
    assert env.obs_rms.count == len(demos)
    model = _ppo(env)
    behaviour_clone(model, demos, FAST, vec_normalize=env)
    # Fitted on normalized inputs: raw observations would give other actions.
    normalized, _ = model.predict(env.normalize_obs(demos.observations), deterministic=True)
    raw, _ = model.predict(demos.observations, deterministic=True)
    assert np.mean((normalized - demos.actions) ** 2) < 1e-5 < np.mean((raw - demos.actions) ** 2)


def test_dagger_aggregates_expert_labels_of_visited_states(demos):
    model = TD3("MlpPolicy", make_vec_env(ENV_ID, 1), buffer_size=10, seed=0)
    expert = DDPExpert(ENV_ID)
    config = replace(FAST, dagger_iterations=2)
    plain = TD3("MlpPolicy", make_vec_env(ENV_ID, 1), buffer_size=10, seed=0)
    behaviour_clone(plain, demos, FAST)
    result = behaviour_clone(model, demos, config, expert=expert, env=gym.make(ENV_ID))
    assert result.fit_sizes == [200, 400, 600]
    assert len(result.losses) == 3 * FAST.epochs and len(result.dagger_episode_costs) == 2
    assert _cost(model) < _cost(plain)


def test_clear_errors(demos):
    td3 = TD3("MlpPolicy", make_vec_env(ENV_ID, 1), buffer_size=10)
    with pytest.raises(ValueError, match='needs loss="mse"'):
        behaviour_clone(td3, demos, replace(FAST, loss="log_prob"))
    with pytest.raises(ValueError, match="collected on another env"):
        behaviour_clone(td3, replace(demos, observations=demos.observations[:, :40]), FAST)
    with pytest.raises(ValueError, match="needs an expert"):
        behaviour_clone(td3, demos, replace(FAST, dagger_iterations=1))
    with pytest.raises(ValueError, match="epochs must be a positive integer"):
        BehaviourCloningConfig(epochs=0)
    with pytest.raises(ValueError, match="loss must be one of"):
        BehaviourCloningConfig(loss="l1")
    with pytest.raises(ValueError, match="dagger_beta"):
        BehaviourCloningConfig(dagger_beta=1.0)
