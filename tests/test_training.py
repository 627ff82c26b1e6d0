"""SB3 training with warm starts, checkpoints, resume and the ``mybot train`` command."""

import json
from importlib.resources import files
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from stable_baselines3.common.callbacks import BaseCallback

from mybot.agents.collection import collect_demonstrations
from mybot.agents.training import (
    ALGORITHMS,
    WARM_STARTS,
    TrainingConfig,
    load_hyperparameters,
    load_trained,
    resume_training,
    train,
    validate_hyperparameters,
)
from mybot.experiments.cli import main
from mybot.experiments.commands import train as train_command

torch.set_num_threads(1)
ENV_ID = "mybot_env:MyBotArm-v0"
TINY = {
    "ppo": {"n_steps": 64, "batch_size": 64, "n_epochs": 1},
    "sac": {"buffer_size": 2000, "learning_starts": 64, "batch_size": 32},
    "td3": {"buffer_size": 2000, "learning_starts": 64, "batch_size": 32, "noise_std": 0.01},
}
"""Per-algorithm settings small enough for tests of seconds."""


def tiny(algo: str, **extra) -> dict:
    return {
        "policy": "MlpPolicy",
        "normalize": True,
        "policy_kwargs": {"net_arch": [16, 16]},
        "behaviour_cloning": {"epochs": 5, "batch_size": 50},
        **TINY[algo],
        **extra,
    }


def tiny_config(tmp_path: Path, algo: str, **extra) -> Path:
    path = tmp_path / f"{algo}.yml"
    path.write_text(yaml.safe_dump({ENV_ID: tiny(algo, **extra)}))
    return path


def config(tmp_path: Path, algo: str, **fields) -> TrainingConfig:
    settings = {
        "algo": algo,
        "env_id": ENV_ID,
        "out": tmp_path / "run",
        "hyperparameters": tiny(algo),
        "total_timesteps": 256,
        "checkpoint_freq": 0,
        "eval_freq": 0,
        "eval_episodes": 1,
        "progress": False,
    }
    return TrainingConfig(**{**settings, **fields})


@pytest.fixture(scope="module")
def demos(tmp_path_factory) -> Path:
    directory = tmp_path_factory.mktemp("demos") / "paper"
    return collect_demonstrations(ENV_ID, 1, directory, progress=False)


class InterruptAfter(BaseCallback):
    """Raises KeyboardInterrupt (as Ctrl-C does) once the agent has taken ``steps`` steps."""

    def __init__(self, steps: int) -> None:
        super().__init__()
        self.steps = steps

    def _on_step(self) -> bool:
        if self.num_timesteps >= self.steps:
            raise KeyboardInterrupt
        return True


# ------------------------------------------------------------------------------ configs
@pytest.mark.parametrize("algo", sorted(ALGORITHMS))
@pytest.mark.parametrize("env_id", ["MyBotArm-v0", "mybot_env:MyBotArmReach-v0"])
def test_packaged_configs_are_valid(algo, env_id):
    path = Path(str(files("mybot.experiments") / "configs" / f"{algo}.yml"))
    entry = load_hyperparameters(path, algo, env_id)
    assert validate_hyperparameters(algo, entry).n_timesteps >= 10_000


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ({ENV_ID: {"learning_rte": 1e-3}}, "unknown ppo hyperparameter 'learning_rte'"),
        ({ENV_ID: {"seed": 3}}, r"'seed' is set by the seed \(--seed\)"),
        ({ENV_ID: {"policy": "LstmPolicy"}}, "policy must be one of"),
        ({ENV_ID: {"policy_kwargs": "dict(net_arch=[64])"}}, "must be a yaml mapping"),
        ({ENV_ID: {"normalize": "{'norm_obs': True}"}}, "normalize must be true, false"),
        ({ENV_ID: {"normalize": {"norm_obz": True}}}, "unknown normalize keys"),
        ({ENV_ID: {"n_envs": 0}}, "n_envs must be a positive integer"),
        ({ENV_ID: {"noise_std": 0.1}}, "unknown ppo hyperparameter 'noise_std'"),
        ({ENV_ID: {"critic_warmup_steps": 10}}, "unknown ppo hyperparameter 'critic_warmup_st"),
        ({ENV_ID: {"behaviour_cloning": {"epoch": 3}}}, "unknown behaviour_cloning keys"),
        ({ENV_ID: {"behaviour_cloning": {"epochs": -1}}}, "epochs must be a positive"),
        ({"mybot_env:MyBotArmReach-v0": {}}, "no hyperparameters for 'mybot_env:MyBotArm-v0'"),
        ([1, 2], "expected a mapping from env ids"),
    ],
)
def test_config_errors_are_clear(tmp_path, content, message):
    path = tmp_path / "ppo.yml"
    path.write_text(yaml.safe_dump(content))
    with pytest.raises(ValueError, match=message):
        load_hyperparameters(path, "ppo", ENV_ID)


def test_unreadable_config_files_and_unknown_algorithms(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        load_hyperparameters(tmp_path / "missing.yml", "ppo", ENV_ID)
    (tmp_path / "bad.yml").write_text("a: [1, 2\n")
    with pytest.raises(ValueError, match="not valid yaml"):
        load_hyperparameters(tmp_path / "bad.yml", "ppo", ENV_ID)
    with pytest.raises(ValueError, match=r"algo must be one of \['ppo', 'sac', 'td3'\]"):
        validate_hyperparameters("a2c", {})
    with pytest.raises(ValueError, match="noise_type must be one of"):
        validate_hyperparameters("td3", {"noise_type": "pink", "noise_std": 0.1})
    with pytest.raises(ValueError, match="invalid PPO hyperparameters"):
        train(config(tmp_path, "ppo", hyperparameters={"n_steps": 64, "batch_size": "big"}))


# ------------------------------------------------------------------------- warm starts
def test_warm_start_errors(tmp_path, demos):
    with pytest.raises(ValueError, match="needs demonstrations: pass --demos"):
        train(config(tmp_path, "sac", warm_start="bc"))
    with pytest.raises(ValueError, match="use --warm-start bc with ppo"):
        train(config(tmp_path, "ppo", warm_start="demos", demos=demos))
    with pytest.raises(ValueError, match="warm_start is 'none'"):
        train(config(tmp_path, "ppo", demos=demos))
    with pytest.raises(ValueError, match="does not exist: collect demonstrations"):
        train(config(tmp_path, "sac", warm_start="bc", demos=tmp_path / "nothing"))
    with pytest.raises(ValueError, match="collected on mybot_env:MyBotArm-v0"):
        train(config(tmp_path, "sac", warm_start="bc", demos=demos, env_id="Pendulum-v1"))
    with pytest.raises(ValueError, match="warm_start must be one of"):
        train(config(tmp_path, "sac", warm_start="dagger", demos=demos))


def test_bc_and_seeded_sac_records_its_warm_start(tmp_path, demos):
    result = train(config(tmp_path, "sac", warm_start="bc+demos", demos=demos))
    assert result.seeding.transitions == 200 and result.model.learning_starts == 0
    assert result.behaviour_cloning.losses[-1] < result.behaviour_cloning.losses[0]
    run = json.loads((tmp_path / "run" / "run.json").read_text())
    assert run["status"] == "finished" and run["num_timesteps"] == 256
    assert run["replay_seeding"]["transitions"] == 200
    assert len(run["behaviour_cloning"]["losses"]) == 5
    assert set(run["costs"]) == {"warm_start", "final"}
    # The buffer holds the 200 seeded transitions, then the agent's own 256.
    assert result.model.replay_buffer.pos == 456
    # Observation statistics were fitted to the demonstrations before training.
    assert result.vec_normalize.obs_rms.count >= 200 + 256


# ------------------------------------------------------------------ artifacts and resume
def test_model_and_vecnormalize_round_trip(tmp_path):
    result = train(config(tmp_path, "ppo", eval_freq=128))
    out = tmp_path / "run"
    assert {p.name for p in out.iterdir()} >= {
        "run.json",
        "model.zip",
        "vecnormalize.pkl",
        "checkpoint",
        "tb",
        "eval",
    }
    assert list((out / "tb").glob("PPO_1/events.out.tfevents.*"))
    assert (out / "eval" / "evaluations.npz").is_file()
    agent = load_trained(out)
    np.testing.assert_array_equal(
        agent.vec_normalize.obs_rms.mean, result.vec_normalize.obs_rms.mean
    )
    np.testing.assert_array_equal(agent.vec_normalize.obs_rms.var, result.vec_normalize.obs_rms.var)
    observations = np.random.default_rng(0).normal(size=(8, 46))
    expected, _ = result.model.predict(
        result.vec_normalize.normalize_obs(observations), deterministic=True
    )
    actions, _ = agent.predict(observations)
    np.testing.assert_array_equal(actions, expected)
    with pytest.raises(ValueError, match="already holds a run"):
        train(config(tmp_path, "ppo"))


@pytest.mark.parametrize("algo", ["sac", "ppo"])
def test_interrupted_training_checkpoints_and_resumes_to_the_target(tmp_path, algo):
    out = tmp_path / "run"
    result = train(config(tmp_path, algo), callbacks=[InterruptAfter(128)])
    assert result.interrupted and result.num_timesteps == 128
    run = json.loads((out / "run.json").read_text())
    assert run["status"] == "interrupted" and not (out / "model.zip").exists()
    checkpoint = out / "checkpoint"
    assert json.loads((checkpoint / "checkpoint.json").read_text()) == {"num_timesteps": 128}
    assert (checkpoint / "vecnormalize.pkl").is_file()
    assert (checkpoint / "replay_buffer.pkl").is_file() == (algo == "sac")
    with pytest.raises(ValueError, match="no final model.zip"):
        load_trained(out)
    assert load_trained(out, checkpoint=True).model.num_timesteps == 128

    resumed = resume_training(out, progress=False, algo=algo)
    assert not resumed.interrupted and resumed.num_timesteps >= 256
    assert json.loads((out / "run.json").read_text())["status"] == "finished"
    if algo == "sac":  # the buffer went on from the checkpoint's 127 stored transitions
        assert resumed.model.replay_buffer.pos == 127 + (256 - 128)
    assert load_trained(out).model.num_timesteps == resumed.num_timesteps
    with pytest.raises(ValueError, match="holds a sac run, not td3|holds a ppo run, not td3"):
        resume_training(out, algo="td3")


def test_resume_needs_a_run(tmp_path):
    with pytest.raises(ValueError, match="holds no training run"):
        resume_training(tmp_path)


# ---------------------------------------------------------------------------------- CLI
@pytest.mark.parametrize("algo", sorted(ALGORITHMS))
def test_cli_trains_each_algorithm(tmp_path, algo, capsys):
    out = tmp_path / "out"
    argv = ["train", "--algo", algo, "--timesteps", "256", "--seed", "1", "--out", str(out)]
    argv += ["--config", str(tiny_config(tmp_path, algo)), "--eval-freq", "0", "--no-progress"]
    assert main([*argv, "--eval-episodes", "1"]) == 0
    assert "trained 256 steps" in capsys.readouterr().out
    assert (out / "model.zip").is_file() and (out / "vecnormalize.pkl").is_file()
    run = json.loads((out / "run.json").read_text())
    assert (run["algo"], run["seed"], run["config_file"]) == (
        algo,
        1,
        str(tmp_path / f"{algo}.yml"),
    )


def test_cli_choices_match_the_library():
    assert tuple(ALGORITHMS) == train_command.ALGORITHMS
    assert train_command.WARM_STARTS == WARM_STARTS


def test_cli_warm_start_and_resume(tmp_path, demos, capsys):
    out = tmp_path / "out"
    argv = ["train", "--algo", "td3", "--timesteps", "256", "--out", str(out), "--no-progress"]
    argv += ["--config", str(tiny_config(tmp_path, "td3")), "--eval-freq", "0"]
    assert main([*argv, "--warm-start", "bc+demos", "--demos", str(demos)]) == 0
    # Resuming a finished run to a larger target continues it.
    assert main([*argv[:4], "384", *argv[5:], "--resume"]) == 0
    assert "trained 384 steps" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="mybot train: .*warm_start is 'none'"):
        main(["train", "--algo", "ppo", "--demos", str(demos), "--out", str(tmp_path / "x")])


@pytest.mark.parametrize("algo", ["sac", "td3"])
def test_critic_warmup_trains_the_critic_only(tmp_path, algo):
    class Snapshot(BaseCallback):
        def _on_training_start(self) -> None:
            self.actor = {k: v.clone() for k, v in self.model.actor.state_dict().items()}
            self.critic = {k: v.clone() for k, v in self.model.critic.state_dict().items()}

        def _on_step(self) -> bool:
            return True

    snapshot = Snapshot()
    hyper = tiny(algo, learning_starts=16, critic_warmup_steps=1000)
    result = train(config(tmp_path, algo, hyperparameters=hyper, total_timesteps=128), [snapshot])
    for key, value in result.model.actor.state_dict().items():
        torch.testing.assert_close(value, snapshot.actor[key], rtol=0, atol=0)
    assert any(
        not torch.equal(value, snapshot.critic[key])
        for key, value in result.model.critic.state_dict().items()
    )
    assert result.model.actor.optimizer.step.__func__ is type(result.model.actor.optimizer).step
    with pytest.raises(ValueError, match="critic_warmup_steps must be an integer >= 0"):
        validate_hyperparameters(algo, {"critic_warmup_steps": -1})
