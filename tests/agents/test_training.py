"""SB3 training with warm starts, checkpoints, resume and the ``mybot train`` command."""

import argparse
import json
import subprocess
import sys
from importlib.resources import files
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from stable_baselines3.common.callbacks import BaseCallback

from mybot.agents.algorithms import WARM_STARTS
from mybot.agents.collection import collect_demonstrations
from mybot.agents.training.artifacts import RunRecord
from mybot.agents.training.hyperparameters import (
    ALGORITHMS,
    PROJECT_KEYS,
    PROJECT_SECTION,
    load_hyperparameters,
    validate_hyperparameters,
)
from mybot.agents.training.loading import load_trained
from mybot.agents.training.trainer import TrainingConfig, resume_training, train
from mybot.experiments.cli import main
from mybot.experiments.commands import train as train_command

torch.set_num_threads(1)
ENV_ID = "mybot_env:MyBotArm-v0"
BARE_ID = "MyBotArm-v0"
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
    """A hyperparameter file in the RL Zoo layout: the project's keys in its own section."""
    entry = tiny(algo, **extra)
    own = {key: entry.pop(key) for key in PROJECT_KEYS if key in entry}
    if "noise_std" in entry:
        entry["noise_type"] = "normal"
    path = tmp_path / f"{algo}.yml"
    path.write_text(yaml.safe_dump({BARE_ID: entry, PROJECT_SECTION: {BARE_ID: own}}))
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
    assert entry["behaviour_cloning"]["dagger_iterations"] == 6  # from the mybot section


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ({BARE_ID: {"learning_rte": 1e-3}}, "unknown ppo hyperparameter 'learning_rte'"),
        ({BARE_ID: {"seed": 3}}, r"'seed' is set by the seed \(--seed\)"),
        ({BARE_ID: {"policy": "LstmPolicy"}}, "policy must be one of"),
        ({BARE_ID: {"policy_kwargs": "dict(net_arch=[64])"}}, "must be a yaml mapping"),
        ({BARE_ID: {"normalize": "{'norm_obs': True}"}}, "normalize must be true, false"),
        ({BARE_ID: {"normalize": {"norm_obz": True}}}, "unknown normalize keys"),
        ({BARE_ID: {"n_envs": 0}}, "n_envs must be a positive integer"),
        ({BARE_ID: {"noise_std": 0.1}}, "noise_std needs a noise_type"),
        ({BARE_ID: {"noise_type": "normal", "noise_std": 0.1}}, "unknown ppo hyperparameter"),
        ({BARE_ID: {}, "mybot": {BARE_ID: {"critic_warmup_steps": 10}}}, "unknown ppo hyper"),
        ({BARE_ID: {}, "mybot": {BARE_ID: {"behaviour_cloning": {"epoch": 3}}}}, "unknown beh"),
        ({BARE_ID: {}, "mybot": {BARE_ID: {"behaviour_cloning": {"epochs": -1}}}}, "epochs must"),
        ({BARE_ID: {}, "mybot": {BARE_ID: {"n_steps": 64}}}, r"unknown keys \['n_steps'\]"),
        ({BARE_ID: {}, "mybot": [1]}, "mybot must map env ids"),
        # RL Zoo hands these to PPO.__init__, and finds no entry under a prefixed id
        ({BARE_ID: {"behaviour_cloning": {}}}, "belong in the 'mybot' section"),
        ({ENV_ID: {}}, "write the bare env id 'MyBotArm-v0'"),
        ({"MyBotArmReach-v0": {}}, "no hyperparameters for 'mybot_env:MyBotArm-v0'"),
        ({"mybot": {}}, "its env ids: none"),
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


def test_run_record_round_trips_and_rejects_other_files(tmp_path):
    record = RunRecord(
        algo="sac",
        env_id=ENV_ID,
        seed=3,
        total_timesteps=256,
        warm_start="bc",
        demos="demos",
        config_file=None,
        hyperparameters=tiny("sac"),
        checkpoint_freq=0,
        eval_freq=0,
        eval_episodes=1,
        versions={"torch": torch.__version__},
        costs={"warm_start": 0.5},
    )
    record.write(tmp_path)
    assert RunRecord.read(tmp_path) == record
    (tmp_path / "run.json").write_text(json.dumps({"algo": "sac", "colour": "red"}))
    with pytest.raises(ValueError, match=r"not a run record .*unexpected keys \['colour'\]"):
        RunRecord.read(tmp_path)
    (tmp_path / "run.json").write_text(json.dumps({"algo": "sac"}))
    with pytest.raises(ValueError, match="not a complete run record"):
        RunRecord.read(tmp_path)


def test_resume_needs_a_run(tmp_path):
    with pytest.raises(ValueError, match="holds no training run"):
        resume_training(tmp_path)


# ---------------------------------------------------------------------------------- CLI
@pytest.mark.parametrize(("algo", "env_id"), [("ppo", BARE_ID), ("sac", ENV_ID), ("td3", BARE_ID)])
def test_cli_trains_each_algorithm_under_either_env_id(tmp_path, algo, env_id, capsys):
    out = tmp_path / "out"
    argv = ["train", "--algo", algo, "--env", env_id, "--timesteps", "256", "--seed", "1"]
    argv += ["--out", str(out)]
    argv += ["--config", str(tiny_config(tmp_path, algo)), "--eval-freq", "0", "--no-progress"]
    assert main([*argv, "--eval-episodes", "1"]) == 0
    assert "trained 256 steps" in capsys.readouterr().out
    assert (out / "model.zip").is_file() and (out / "vecnormalize.pkl").is_file()
    run = json.loads((out / "run.json").read_text())
    assert (run["algo"], run["env_id"], run["seed"], run["config_file"]) == (
        algo,
        env_id,
        1,
        str(tmp_path / f"{algo}.yml"),
    )


def test_cli_offers_the_librarys_choices_without_importing_sb3():
    code = "import sys; import mybot.experiments.commands.train; print(sorted(sys.modules))"
    imported = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert "mybot.experiments.commands.train" in imported.stdout
    assert "stable_baselines3" not in imported.stdout and "'torch'" not in imported.stdout
    parser = argparse.ArgumentParser()
    train_command.add_parser(parser.add_subparsers())
    actions = {a.dest: a for a in parser._subparsers._group_actions[0].choices["train"]._actions}
    assert tuple(actions["algo"].choices) == tuple(ALGORITHMS)
    assert tuple(actions["warm_start"].choices) == WARM_STARTS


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
def test_critic_warmup_trains_the_critic_only_then_releases_the_actor(tmp_path, algo):
    warmup = 64

    def snapshot(model) -> dict:
        state = {f"actor.{k}": v.clone() for k, v in model.actor.state_dict().items()}
        state |= {f"critic.{k}": v.clone() for k, v in model.critic.state_dict().items()}
        if getattr(model, "log_ent_coef", None) is not None:
            state["log_ent_coef"] = model.log_ent_coef.detach().clone()
        return state

    class Snapshots(BaseCallback):
        def _on_training_start(self) -> None:
            self.start = snapshot(self.model)

        def _on_step(self) -> bool:
            if self.num_timesteps == warmup:  # before this step's gradient steps
                self.end_of_warmup = snapshot(self.model)
                self.adam_state = len(self.model.actor.optimizer.state)
            return True

    def changed(before: dict, after: dict, prefix: str) -> bool:
        keys = [key for key in before if key.startswith(prefix)]
        assert keys
        return any(not torch.equal(before[key], after[key]) for key in keys)

    snapshots = Snapshots()
    hyper = tiny(algo, learning_starts=16, critic_warmup_steps=warmup)
    result = train(config(tmp_path, algo, hyperparameters=hyper, total_timesteps=128), [snapshots])
    start, frozen, final = snapshots.start, snapshots.end_of_warmup, snapshot(result.model)
    assert changed(start, frozen, "critic.")  # the critic trained during the warm-up ...
    assert not changed(start, frozen, "actor.")  # ... the actor did not, nor its Adam moments
    assert snapshots.adam_state == 0
    assert changed(frozen, final, "actor.")  # released: 64 further steps move the actor
    if algo == "sac":
        assert not changed(start, frozen, "log_ent_coef") and changed(frozen, final, "log_ent")
    with pytest.raises(ValueError, match="critic_warmup_steps must be an integer >= 0"):
        validate_hyperparameters(algo, {"critic_warmup_steps": -1})
