"""RL Baselines3 Zoo (the ``zoo`` extra) trains and replays on the packaged hyperparameter file.

Runs ``python -m rl_zoo3.train`` for a few hundred steps with ``experiments/configs/ppo.yml`` and
``python -m rl_zoo3.enjoy`` on its result, as subprocesses, then checks that the agent RL Zoo
built has the file's hyperparameters and that the episode reward ``enjoy`` prints is minus the
cost J our own evaluation measures for the same model file.
"""

import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from mybot.agents.evaluation import evaluate_policy_cost
from mybot.agents.training.hyperparameters import load_hyperparameters
from mybot.agents.training.loading import load_agent

pytestmark = pytest.mark.slow  # RL Zoo trains and replays in subprocesses

CONFIG = Path(__file__).resolve().parents[2] / "experiments" / "configs" / "ppo.yml"
ZOO = ["--algo", "ppo", "--env", "MyBotArm-v0", "--gym-packages", "mybot_env", "--seed", "0"]


def zoo(module: str, *args: str, cwd: Path) -> str:
    command = [sys.executable, "-m", f"rl_zoo3.{module}", *ZOO, *args]
    done = subprocess.run(command, cwd=cwd, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, f"{' '.join(command)} failed:\n{done.stdout}\n{done.stderr}"
    return done.stdout


def test_rl_zoo_trains_with_the_packaged_config_and_enjoy_replays_it(tmp_path):
    torch.set_num_threads(1)
    zoo("train", "-conf", str(CONFIG), "-n", "256", "--log-folder", "tmp", cwd=tmp_path)
    run = tmp_path / "tmp" / "ppo" / "MyBotArm-v0_1"
    assert (run / "MyBotArm-v0.zip").is_file() and (run / "MyBotArm-v0" / "config.yml").is_file()
    # 200 steps: one whole episode, whose reward enjoy prints (to 2 decimals)
    printed = zoo("enjoy", "-f", "tmp", "--exp-id", "0", "-n", "200", "--no-render", cwd=tmp_path)
    rewards = [float(r) for r in re.findall(r"Episode Reward: (-?[\d.]+)", printed)]
    assert len(rewards) == 1 and "Episode Length 200" in printed

    agent = load_agent(
        run / "MyBotArm-v0.zip", "ppo", run / "MyBotArm-v0" / "vecnormalize.pkl", "MyBotArm-v0"
    )
    entry = load_hyperparameters(CONFIG, "ppo", "MyBotArm-v0")
    model = agent.model
    for key in ("n_steps", "batch_size", "n_envs", "target_kl", "gae_lambda"):
        assert getattr(model, key) == entry[key], key
    assert model.lr_schedule(1.0) == entry["learning_rate"]
    log_std_init = entry["policy_kwargs"]["log_std_init"]
    assert model.policy.log_std.detach().numpy() == pytest.approx(log_std_init, abs=0.05)
    cost = evaluate_policy_cost(agent, "MyBotArm-v0", [0]).mean("cost")
    assert rewards[0] == pytest.approx(-cost, abs=0.006)
