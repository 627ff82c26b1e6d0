"""The shipped policies are SB3 policy directories: they load with SB3 alone, act on their env's
observations, reproduce their committed benchmarks and name no path of one machine."""

from __future__ import annotations

import json
import re
from dataclasses import replace
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3 import PPO

from mybot.agents.benchmark import benchmark_policy
from mybot.agents.evaluation import evaluate_policy_cost
from mybot.agents.learning.policy import ResidualEnsemble, ResidualPolicy
from mybot.agents.optimum import load_optimum
from mybot.agents.policies import RunPolicy
from mybot.experiments.cli import main

ROOT = Path(__file__).resolve().parents[2]
POLICIES = ROOT / "experiments" / "policies"
SHIPPED = sorted(path.name for path in POLICIES.iterdir() if path.is_dir())
RESULTS = ROOT / "docs" / "results"


def _scores(name: str, split: str, positions: tuple[int, ...]):
    """The policy's scores on the committed benchmark's tasks at ``positions``, and those rows."""
    factory = RunPolicy(POLICIES / name)
    folder = "benchmark" if split == "test" else split
    committed = json.loads((RESULTS / folder / name / "benchmark.json").read_text())
    stored = load_optimum(split)
    table = replace(stored, tasks=[stored.tasks[k] for k in positions])
    result = benchmark_policy(
        factory, split=split, optimum=table, env_kwargs=factory.env_kwargs(), progress=False
    )
    return zip(result.tasks, [committed["tasks"][k] for k in positions], strict=True)


def test_the_shipped_policies_are_the_kept_three():
    assert SHIPPED == ["reach-best", "reach-distilled-2000", "reach-ppo-scratch"]


@pytest.mark.parametrize("name", SHIPPED)
def test_sb3_loads_every_shipped_policy_and_it_acts_on_its_envs_observations(name):
    record = json.loads((POLICIES / name / "run.json").read_text())
    model = PPO.load(POLICIES / name / "model.zip", device="cpu")
    env = gym.make(record["env_id"], **record["env_kwargs"])
    observation, _ = env.reset(seed=0)
    action, _ = model.predict(observation, deterministic=True)
    assert action.shape == env.action_space.shape and np.all(np.abs(action) <= 1)


def test_reach_best_is_one_ppo_policy_averaging_its_six_networks():
    model = PPO.load(POLICIES / "reach-best" / "model.zip", device="cpu")
    policy = model.policy
    assert isinstance(policy, ResidualPolicy) and isinstance(policy.network, ResidualEnsemble)
    observations = np.random.default_rng(0).standard_normal((5, policy.network.observation_dim))
    with th.no_grad():
        members = np.mean(
            [member(th.as_tensor(observations)).numpy() for member in policy.network.members], 0
        )
    actions, _ = model.predict(observations, deterministic=True)
    assert len(policy.network.members) == 6
    assert np.allclose(actions, np.clip(members / 8.0, -1, 1), rtol=0, atol=1e-12)


@pytest.mark.parametrize(
    ("name", "split", "positions"),
    [
        ("reach-best", "validation", (0, 1, 2)),
        ("reach-best", "test", (0, 2, 3, 500)),
        ("reach-distilled-2000", "test", (0, 3)),
        ("reach-ppo-scratch", "test", (0, 3)),
    ],
)
def test_shipped_policy_reproduces_its_committed_scores(name, split, positions):
    """Rows of the committed ``mybot benchmark`` JSON, scored again (torch's kernels leave
    round-off below 1e-6 relative): the ratio, the normalized score, the final error and both
    successes."""
    for task, stored in _scores(name, split, positions):
        assert task.seed == stored["seed"]
        assert task.ratio == pytest.approx(stored["ratio"], rel=1e-6)
        assert task.normalized_score == pytest.approx(stored["normalized_score"], rel=1e-6)
        assert task.final_error == pytest.approx(stored["final_error"], rel=1e-6)
        assert (task.success, task.success_1cm) == (stored["success"], stored["success_1cm"])


def test_no_run_record_names_a_path_of_one_machine():
    absolute = re.compile(r"(?<![\w.~:/])/(work|tmp|home|root|Users|mnt|data)\b")
    for path in POLICIES.glob("*/run.json"):
        text = path.read_text()
        assert not absolute.search(text), f"{path} names {absolute.search(text).group(0)}"


def test_converted_policies_record_their_env_and_lineage():
    for name in ("reach-best", "reach-distilled-2000"):
        record = json.loads((POLICIES / name / "run.json").read_text())
        assert record["env_kwargs"] == {"reference_residual": True, "residual_scale": 8.0}
        built = record["built_by"]
        assert built["command"].startswith("converted from the legacy policy.pt/policy.json")
        assert re.fullmatch(r"[0-9a-f]{40}", built["commit"]) and built["seeds"] == [0]
        assert "stable-baselines3" in built["versions"]
    best = json.loads((POLICIES / "reach-best" / "run.json").read_text())["built_by"]
    assert best["training"]["method"].startswith("DAgger on the reaches where it meets")
    assert best["converted_from"]["members"] == 6


def test_evaluate_takes_a_shipped_policy_with_its_env_and_keywords(tmp_path):
    path = tmp_path / "best.json"
    argv = ["evaluate", "--policy", str(POLICIES / "reach-best"), "--episodes", "1"]
    assert main([*argv, "--json", str(path)]) == 0
    record = json.loads((POLICIES / "reach-best" / "run.json").read_text())
    model = PPO.load(POLICIES / "reach-best" / "model.zip", device="cpu")
    direct = evaluate_policy_cost(model, record["env_id"], [0], record["env_kwargs"])
    numbers = json.loads(path.read_text())
    assert numbers["summary"]["cost"]["mean"] == pytest.approx(direct.mean("cost"), rel=1e-12)
