"""The residual policy in SB3's format: the ensemble's mean, saving and loading, clear errors,
and PPO fine-tuning from a saved policy (``mybot train --init``)."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from stable_baselines3 import PPO

from mybot.agents.evaluation import evaluate_policy_cost
from mybot.agents.learning.policy import (
    ResidualEnsemble,
    ResidualNetwork,
    load_policy,
    policy_network,
    save_policy,
)
from mybot.agents.policies import RunPolicy
from mybot.agents.task_splits import TASK_FAMILY_ENV_ID
from mybot.agents.training.artifacts import RunRecord
from mybot.agents.training.trainer import TrainingConfig, train
from mybot.experiments.cli import main
from mybot_env.envs.reference_residual import STATE_ERROR

KWARGS = {"reference_residual": True, "residual_scale": 8.0}
OBSERVATION_DIM = 74


def random_network(seed: int, hidden=(16,)) -> ResidualNetwork:
    """A small random network with non-trivial gain and statistics."""
    th.manual_seed(seed)
    network = ResidualNetwork(hidden, OBSERVATION_DIM)
    with th.no_grad():
        network.label_std.uniform_(0.1, 0.3)
        network.observation_std.uniform_(0.5, 2.0)
        network.observation_mean.normal_(0.0, 0.1)
        network.feedback.normal_(0.0, 0.05)
    return network


def numpy_residual(network: ResidualNetwork, observations: np.ndarray) -> np.ndarray:
    """K (x - x*) + s * MLP((o - m) / d), computed with numpy from the network's tensors."""
    buffers = {name: value.double().numpy() for name, value in network.state_dict().items()}
    hidden = (observations - buffers["observation_mean"]) / buffers["observation_std"]
    layers = sorted({int(name.split(".")[1]) for name in buffers if name.startswith("mlp.")})
    for position, index in enumerate(layers):
        hidden = hidden @ buffers[f"mlp.{index}.weight"].T + buffers[f"mlp.{index}.bias"]
        if position < len(layers) - 1:
            hidden = hidden / (1 + np.exp(-hidden))  # SiLU
    linear = observations[:, STATE_ERROR] @ buffers["feedback"].T
    return linear + hidden * buffers["label_std"]


@pytest.fixture()
def ensemble() -> ResidualEnsemble:
    ensemble = ResidualEnsemble((16,), 3, OBSERVATION_DIM)
    for seed, member in enumerate(ensemble.members):
        member.load_state_dict(random_network(seed).state_dict())
    return ensemble


def test_the_saved_ensemble_acts_with_its_members_mean_residual(ensemble, tmp_path):
    observations = np.random.default_rng(0).standard_normal((12, OBSERVATION_DIM))
    mean = np.mean([numpy_residual(m, observations) for m in ensemble.members], axis=0)
    directory = save_policy(ensemble, KWARGS, tmp_path / "ensemble", {"seeds": [0, 1, 2]})
    model = PPO.load(directory / "model.zip", device="cpu")
    actions, _ = model.predict(observations, deterministic=True)
    assert np.allclose(actions, np.clip(mean / 8.0, -1, 1), rtol=1e-6, atol=1e-9)
    network = policy_network(load_policy(directory))
    assert isinstance(network, ResidualEnsemble) and len(network.members) == 3
    loaded = network.state_dict()
    for name, mine in ensemble.state_dict().items():
        assert th.equal(mine, loaded[name]) and mine.dtype == loaded[name].dtype  # float64 K


def test_run_json_records_env_and_a_portable_built_by(tmp_path):
    record = {"seeds": [4], "method": "test", "prior": str(tmp_path / "prior-run")}
    directory = save_policy(random_network(0), KWARGS, tmp_path / "policy", record)
    run = RunRecord.read(directory)
    assert (run.algo, run.env_id, run.seed) == ("ppo", TASK_FAMILY_ENV_ID, 4)
    assert run.env_kwargs == KWARGS
    assert run.built_by["prior"] == "prior-run" and run.built_by["seeds"] == [4]
    assert {"command", "commit", "versions"} <= set(run.built_by)
    assert RunPolicy(directory).env_kwargs() == KWARGS
    assert not (directory / "vecnormalize.pkl").exists()


def test_a_network_of_another_env_or_without_a_scale_is_refused(tmp_path):
    with pytest.raises(ValueError, match="lack residual_scale"):
        save_policy(random_network(0), {"reference_residual": True}, tmp_path / "a", {})
    with pytest.raises(ValueError, match="observations of size 74"):
        save_policy(random_network(0), {**KWARGS, "joint_range_observation": True}, tmp_path, {})


def test_what_is_not_a_policy_directory_raises_a_value_error_naming_the_file(tmp_path):
    with pytest.raises(ValueError, match=r"run\.json is missing; a policy directory holds"):
        RunPolicy(tmp_path)
    directory = save_policy(random_network(0), KWARGS, tmp_path / "policy", {})
    (directory / "model.zip").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match=r"model\.zip is not a loadable SB3 PPO model"):
        load_policy(directory)
    (directory / "run.json").write_text("{broken")
    with pytest.raises(ValueError, match=r"run\.json is not valid JSON"):
        RunPolicy(directory)


def test_train_init_continues_the_saved_policy_with_ppo(tmp_path):
    init = save_policy(random_network(1), KWARGS, tmp_path / "init", {"seeds": [1]})
    hyperparameters = {
        "n_steps": 64,
        "batch_size": 64,
        "n_epochs": 1,
        "normalize": {"norm_obs": False, "norm_reward": True},
        "policy_kwargs": {"log_std_init": -5.0},
    }
    config = TrainingConfig(
        "ppo", TASK_FAMILY_ENV_ID, tmp_path / "run", hyperparameters, total_timesteps=64,
        checkpoint_freq=0, eval_freq=0, eval_episodes=1, progress=False, init=init,
    )  # fmt: skip
    result = train(config)
    start = evaluate_policy_cost(load_policy(init), TASK_FAMILY_ENV_ID, [10_000], KWARGS)
    assert result.costs["warm_start"] == pytest.approx(start.mean("cost"), rel=1e-9)
    tuned = load_policy(tmp_path / "run")
    assert th.allclose(tuned.policy.log_std.detach(), th.full((7,), -5.0), atol=1e-2)
    assert RunRecord.read(tmp_path / "run").env_kwargs == KWARGS
    assert isinstance(policy_network(tuned), ResidualNetwork)


def test_train_init_needs_ppo(tmp_path, capsys):
    init = save_policy(random_network(1), KWARGS, tmp_path / "init", {})
    with pytest.raises(SystemExit, match="sac cannot start from one: use --algo ppo"):
        main(["train", "--algo", "sac", "--init", str(init), "--out", str(tmp_path / "run")])
