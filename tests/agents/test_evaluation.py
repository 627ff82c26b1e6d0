"""Learned versus optimal: the evaluation measures J and its parts for any SB3-style policy."""

import json

import gymnasium as gym
import numpy as np
import pytest

from mybot.agents.evaluation import METRICS, evaluate_policy_cost
from mybot.agents.expert import DDPExpert
from mybot.experiments.cli import main
from mybot.planning.plan import plan
from mybot.planning.problem import MyBotProblem
from mybot_env.cost import trajectory_cost

PAPER = "mybot_env:MyBotArm-v0"


class RandomPolicy:
    """Uniform random actions from a seeded generator, with SB3's predict signature."""

    def __init__(self, seed=0):
        self.rng = np.random.default_rng(seed)
        self.inputs = []

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        self.inputs.append(np.array(observation))
        return self.rng.uniform(-1, 1, 7), state


@pytest.fixture(scope="module")
def optimum():
    return plan()


def test_the_experts_evaluation_is_the_ddp_optimum(optimum):
    expert = DDPExpert(PAPER)
    result = evaluate_policy_cost(expert, PAPER, [0, 1])
    expert.close()
    np.testing.assert_allclose(result.cost, optimum.cost, rtol=1e-9)
    env = gym.make(PAPER).unwrapped
    problem = MyBotProblem(env.model, env.reference)
    terms = trajectory_cost(problem.cost_model, problem.kinematics, optimum.X, optimum.U)
    np.testing.assert_allclose(result.torque_rate_cost, terms.torque_rate, rtol=1e-9)
    np.testing.assert_allclose(result.torque_change, 0.01 * np.abs(optimum.U).sum(), rtol=1e-9)
    final_error = np.linalg.norm(
        problem.kinematics.pose(optimum.X[-1, :7])[:3] - problem.reference.poses[-1, :3]
    )
    np.testing.assert_allclose(result.final_position_error, final_error, rtol=1e-6)
    assert result.std("cost") == pytest.approx(0, abs=1e-15)
    assert result.steps.tolist() == [200, 200] and not result.diverged.any()
    assert set(result.summary()) == set(METRICS)


def test_a_random_policy_costs_more_and_sees_normalized_observations(optimum):
    policy = RandomPolicy()
    result = evaluate_policy_cost(policy, PAPER, [0], normalize_observation=lambda obs: obs * 0 + 7)
    assert result.mean("cost") > 10 * optimum.cost
    assert len(policy.inputs) == 200 and np.all(np.array(policy.inputs) == 7)
    with pytest.raises(ValueError, match="metric must be one of"):
        result.mean("return")
    with pytest.raises(ValueError, match="at least one episode"):
        evaluate_policy_cost(policy, PAPER, [])
    with pytest.raises(ValueError, match="predict"):
        evaluate_policy_cost(object(), PAPER, [0])


def test_evaluate_command_for_the_expert_writes_json(tmp_path, capsys, optimum):
    path = tmp_path / "expert.json"
    argv = ["evaluate", "--expert", "open_loop", "--env", PAPER, "--episodes", "1"]
    assert main([*argv, "--json", str(path)]) == 0
    numbers = json.loads(path.read_text())
    assert numbers["policy"]["mode"] == "open_loop" and numbers["episodes"] == 1
    assert numbers["summary"]["cost"]["mean"] == pytest.approx(optimum.cost, rel=1e-9)
    assert "torque_change" in capsys.readouterr().out


def test_evaluate_command_loads_an_sb3_model_and_its_vecnormalize(tmp_path, capsys):
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    venv = VecNormalize(DummyVecEnv([lambda: gym.make(PAPER)]))
    PPO("MlpPolicy", venv, n_steps=16, batch_size=16, seed=0).save(tmp_path / "model.zip")
    venv.save(str(tmp_path / "vecnormalize.pkl"))
    path = tmp_path / "ppo.json"
    argv = ["evaluate", "--model", str(tmp_path), "--algo", "ppo", "--env", PAPER]  # a run dir
    assert main([*argv, "--episodes", "1", "--json", str(path)]) == 0
    numbers = json.loads(path.read_text())
    assert numbers["policy"]["vecnormalize"] == str(tmp_path / "vecnormalize.pkl")
    assert numbers["summary"]["cost"]["mean"] > 0
    with pytest.raises(SystemExit, match="--model needs --algo"):
        main(["evaluate", "--model", str(tmp_path / "model.zip")])
    with pytest.raises(SystemExit, match="there is no model file .*missing.zip"):
        main(["evaluate", "--model", str(tmp_path / "missing.zip"), "--algo", "ppo"])
