"""``mybot learn``: the tiny recipe end to end, its resume after an interruption, what its
policy records, and that it never reads the test split."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch as th

from mybot.agents import optimum, task_splits
from mybot.agents.benchmark import benchmark_policy
from mybot.agents.learning import dagger
from mybot.agents.learning.policy import load_policy, network_residuals, policy_network
from mybot.agents.learning.recipe import load_recipe, parse_recipe, run_recipe
from mybot.agents.policies import ReferenceReplay
from mybot.experiments.cli import main

RECIPES = Path(__file__).resolve().parents[3] / "experiments" / "recipes"
TINY = RECIPES / "tiny.yml"
PIPELINE = Path(__file__).with_name("pipeline.yml")
"""Every stage (DART, a DAgger round, fresh reaches with MPC labels) at the smallest size."""


class SealedSplits(dict):
    """The splits, with the test split's seeds behind a tripwire."""

    def __getitem__(self, name):
        assert name != "test", "the run read the test split's seeds"
        return super().__getitem__(name)


@pytest.fixture(scope="module")
def no_test_split():
    """Drawing the test split's seeds (``split_seeds("test")``, wherever it was imported) or
    reading its stored optimum (``load_optimum("test")``) fails the run: the protocol lets only
    the final benchmark see the test split."""
    stored_path = optimum.stored_optimum_path

    def sealed_path(split):
        assert split != "test", "the run read the test split's optimum"
        return stored_path(split)

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(task_splits, "SPLITS", SealedSplits(task_splits.SPLITS))
        patch.setattr(optimum, "stored_optimum_path", sealed_path)
        for sealed in (lambda: task_splits.split_seeds("test"), lambda: optimum.load_optimum()):
            with pytest.raises(AssertionError, match="the run read the test split"):
                sealed()
        assert optimum.load_optimum("validation").split == "validation"
        yield


@pytest.fixture(scope="module")
def tiny(tmp_path_factory, no_test_split):
    """The tiny recipe, run through."""
    return run_recipe(TINY, tmp_path_factory.mktemp("tiny"), 1, progress=False)


@pytest.fixture(scope="module")
def runs(tmp_path_factory, no_test_split):
    """The pipeline recipe run through, and run again in another directory interrupted inside
    its second fit, then resumed (its plans copied from the first: a finished unit)."""
    root = tmp_path_factory.mktemp("learn")
    whole = run_recipe(PIPELINE, root / "whole", 1, progress=False)
    resumed_dir = root / "resumed"
    resumed_dir.mkdir()
    shutil.copytree(root / "whole" / "plans", resumed_dir / "plans")
    fit, calls = dagger.fit, []

    def interrupted(*args, **kwargs):
        calls.append(None)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return fit(*args, **kwargs)

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(dagger, "fit", interrupted)
        with pytest.raises(KeyboardInterrupt):
            run_recipe(PIPELINE, resumed_dir, 1, progress=False)
    kept = sorted(path.name for path in (resumed_dir / "members" / "member-0").iterdir())
    resumed = run_recipe(PIPELINE, resumed_dir, 1, progress=False)
    return whole, resumed, kept


def test_an_interrupted_run_resumes_to_the_same_policy(runs):
    whole, resumed, kept = runs
    # the first round's data and weights and the second round's data were kept
    assert kept == ["distill-0.npz", "distill-0.pt", "distill-1.npz"]
    first, second = (policy_network(load_policy(r.policy)) for r in (whole, resumed))
    theirs = second.state_dict()
    for name, weights in first.state_dict().items():
        assert th.equal(weights, theirs[name]), name
    assert [t.cost for t in whole.validation.tasks] == [t.cost for t in resumed.validation.tasks]


def test_the_tiny_recipe_beats_the_reference_on_the_validation_reaches_it_scores(tiny):
    scored = tiny.validation
    count = load_recipe(TINY).validation_reaches
    reference = benchmark_policy(
        ReferenceReplay(), "validation", count, ReferenceReplay().env_kwargs(), progress=False
    )
    assert [t.seed for t in scored.tasks] == [t.seed for t in reference.tasks]
    assert [t.seed for t in scored.tasks] == list(range(100_000, 100_000 + count))
    assert [t.optimum_cost for t in scored.tasks] == [t.optimum_cost for t in reference.tasks]
    assert all(np.isfinite(t.ratio) and t.ratio > 0 for t in scored.tasks)
    written = json.loads((tiny.policy / "validation" / "benchmark.json").read_text())
    assert written["mean_ratio"] == pytest.approx(scored.summary()["mean_ratio"], rel=1e-12)
    assert count >= 10
    assert scored.summary()["mean_ratio"] < reference.summary()["mean_ratio"]
    assert scored.summary()["success_rate"] >= reference.summary()["success_rate"]


def test_the_tiny_policy_learns_from_phase_and_reference_torque_rate_from_its_phase_on(tiny):
    """Its stored labels are 0 before label_from_phase, its network has no feedback gain, and
    its MLP ignores every observation entry outside ``inputs``."""
    recipe = load_recipe(TINY)
    with np.load(tiny.policy / "members" / "member-0" / "distill-0.npz") as stored:
        phase, labels = stored["observations"][:, 33], stored["labels"]
    assert np.all(labels[phase < recipe.label_from_phase] == 0)
    assert np.any(labels[phase >= recipe.label_from_phase] != 0)
    network = policy_network(load_policy(tiny.policy))
    assert not th.any(network.feedback)
    observations = np.random.default_rng(0).normal(size=(8, recipe.observation_dim))
    moved = observations.copy()
    moved[:, 34:67] += 1.0  # start and target poses, q - q*, qdot - qdot*, tau - tau*
    moved[:, :33] -= 1.0  # the arm's state, pose and pose-velocity errors
    assert np.array_equal(
        network_residuals(network, observations), network_residuals(network, moved)
    )


def test_the_policy_records_the_recipe_commit_seeds_and_versions_and_no_path(runs, tmp_path):
    whole, _, _ = runs
    text = (whole.policy / "run.json").read_text()
    built = json.loads(text)["built_by"]
    assert built["recipe"] == {"name": "pipeline.yml", "content": PIPELINE.read_text()}
    assert built["seeds"] == [0] and built["commit"]
    assert {"numpy", "gymnasium", "mujoco"} <= set(built["versions"])
    rounds = [entry["round"] for entry in built["rounds"]["member-0"]]
    assert rounds == ["distill-0", "distill-1", "fresh-1"]
    assert str(whole.policy.parent) not in text and str(Path.home()) not in text


def test_a_run_directory_of_another_recipe_is_refused(runs, tmp_path):
    whole, _, _ = runs
    other = tmp_path / "other.yml"
    other.write_text(PIPELINE.read_text().replace("seed: 0", "seed: 1"))
    with pytest.raises(ValueError, match="holds a run of another recipe .*seed = 0, not 1"):
        run_recipe(other, whole.policy, 1, progress=False)
    with pytest.raises(SystemExit):
        main(["learn", str(other), "--out", str(whole.policy), "--workers", "1"])


def test_mybot_train_never_reads_the_test_split(no_test_split, tmp_path, capsys):
    """The trainer, with a tiny budget and its periodic evaluation on, finishes while the test
    split is sealed."""
    config = {
        "policy": "MlpPolicy",
        "n_envs": 1,
        "normalize": True,
        "env_kwargs": {"reference_residual": True},
        "policy_kwargs": {"net_arch": [16]},
        "n_steps": 32,
        "batch_size": 32,
        "n_epochs": 1,
    }
    path = tmp_path / "ppo.yml"
    path.write_text(json.dumps({"MyBotArmReach-v1": config}))  # JSON is YAML
    argv = ["train", "--algo", "ppo", "--env", "MyBotArmReach-v1", "--config", str(path)]
    argv += ["--timesteps", "64", "--eval-freq", "32", "--eval-episodes", "1", "--no-progress"]
    assert main([*argv, "--out", str(tmp_path / "run")]) == 0
    assert "trained 64 steps" in capsys.readouterr().out


def test_the_shipped_recipes_are_valid():
    best = load_recipe(RECIPES / "reach-best.yml")
    assert best.members == 6 and best.distill.reaches == 2000
    assert best.hard is not None and best.hard.anchors == 1500
    assert best.inputs is None and best.feedback and best.label_from_phase == 0.0
    tiny = load_recipe(TINY)
    assert tiny.members == 1 and tiny.inputs == ("phase", "reference_torque_rate")
    assert not tiny.feedback and tiny.label_from_phase == 0.9
    assert np.isfinite(best.distill.learning_rate)


@pytest.mark.parametrize(
    ("setting", "message"),
    [
        ({"inputs": ["phase", "elbow"]}, "inputs must be distinct parts of the observation"),
        ({"inputs": ["phase", "phase"]}, "inputs must be distinct parts of the observation"),
        ({"inputs": []}, "inputs must be distinct parts of the observation"),
        ({"inputs": ["joint_range_distances"]}, "inputs must be distinct parts"),
        ({"inputs": "phase"}, "inputs must be a list"),
        ({"inputs": [3]}, "inputs must be a name"),
        ({"feedback": "no"}, "feedback must be true or false"),
        ({"label_from_phase": 1.0}, r"label_from_phase must lie in \[0, 1\)"),
        ({"label_from_phase": -0.1}, r"label_from_phase must lie in \[0, 1\)"),
    ],
)
def test_a_bad_learning_setting_is_refused_naming_its_key(setting, message):
    with pytest.raises(ValueError, match=message):
        parse_recipe({"distill": {"reaches": 1}, **setting})


def test_joint_range_distances_are_an_input_with_the_joint_range_observation():
    joint_ranges = {"joint_range_observation": True, "inputs": ["joint_range_distances"]}
    assert parse_recipe({"distill": {"reaches": 1}, **joint_ranges}).seen[-1]
