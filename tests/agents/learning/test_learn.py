"""``mybot learn``: the tiny recipe end to end, its resume after an interruption, what its
policy records, and that nothing but its final test step reads the test split."""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
import torch as th

from mybot.agents import optimum, task_splits
from mybot.agents.benchmark import benchmark_policy
from mybot.agents.learning import dagger, recipe
from mybot.agents.learning.policy import load_policy, network_residuals, policy_network
from mybot.agents.learning.recipe import TEST_SPLIT_SIZE, load_recipe, parse_recipe, run_recipe
from mybot.agents.learning.scores import SCORES_COLUMNS
from mybot.agents.policies import ReferenceReplay
from mybot.experiments.cli import main

pytestmark = pytest.mark.slow  # two learning runs of a minute or more

RECIPES = Path(__file__).resolve().parents[3] / "experiments" / "recipes"
TINY = RECIPES / "tiny.yml"
PIPELINE = Path(__file__).with_name("pipeline.yml")
"""Every stage (DART, a DAgger round, fresh reaches with MPC labels) at the smallest size."""


@dataclass
class Seal:
    """Whether the final test step is running (the seal open), and what each of its calls was
    given: the policy directory and the names it held."""

    open: bool = False
    calls: list[tuple[Path, list[str]]] = field(default_factory=list)

    def check(self, split: str, what: str) -> None:
        assert split != "fresh", f"the run read the fresh split's {what}"  # never, by anything
        assert split != "test" or self.open, f"the run read the test split's {what}"


class SealedSplits(dict):
    """The splits, with the test and fresh splits' seeds behind the seal."""

    def __init__(self, splits, seal):
        super().__init__(splits)
        self.seal = seal

    def __getitem__(self, name):
        self.seal.check(name, "seeds")
        return super().__getitem__(name)


@pytest.fixture(scope="module")
def no_test_split():
    """Drawing the test split's seeds (``split_seeds("test")``, wherever it was imported) or
    reading its stored optimum (``load_optimum("test")``) fails the run anywhere but inside the
    final test step, :func:`~mybot.agents.learning.scores.score_test` (the fresh split's,
    everywhere): the protocol lets only the final benchmark see the test split. Yields the
    :class:`Seal`."""
    seal, stored_path, final_step = Seal(), optimum.stored_optimum_path, recipe.score_test

    def sealed_path(split):
        seal.check(split, "optimum")
        return stored_path(split)

    def opened_final_step(policy, *args, **kwargs):
        seal.calls.append((Path(policy), sorted(os.listdir(policy))))
        seal.open = True
        try:
            return final_step(policy, *args, **kwargs)
        finally:
            seal.open = False

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(task_splits, "SPLITS", SealedSplits(task_splits.SPLITS, seal))
        patch.setattr(optimum, "stored_optimum_path", sealed_path)
        patch.setattr(recipe, "score_test", opened_final_step)
        for sealed in (lambda: task_splits.split_seeds("test"), lambda: optimum.load_optimum()):
            with pytest.raises(AssertionError, match="the run read the test split"):
                sealed()
        with pytest.raises(AssertionError, match="the run read the fresh split"):
            task_splits.split_seeds("fresh")
        assert optimum.load_optimum("validation").split == "validation"
        yield seal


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
    assert [t.cost for t in whole.test.tasks] == [t.cost for t in resumed.test.tasks]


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


def test_the_run_ends_by_scoring_the_test_split_once_on_the_finished_policy(tiny, no_test_split):
    """The final step saw the saved, validated policy before any test score existed; it wrote
    the test benchmark of the recipe's first test reaches and the table of both splits."""
    ((policy, held),) = [call for call in no_test_split.calls if call[0] == tiny.policy]
    assert {"model.zip", "run.json", "validation"} <= set(held) and "test" not in held
    count = load_recipe(TINY).test_reaches
    assert [t.seed for t in tiny.test.tasks] == list(range(200_000, 200_000 + count))
    written = json.loads((tiny.policy / "test" / "benchmark.json").read_text())
    assert written["split"] == "test" and written["tasks_count"] == count
    header, rule, *rows = (tiny.policy / "scores.md").read_text().splitlines()
    assert header == "| " + " | ".join(SCORES_COLUMNS) + " |"
    cells = [row.strip("| ").split(" | ") for row in rows]
    assert [row[:2] for row in cells] == [["validation", "20"], ["test", str(count)]]
    recorded = json.loads((tiny.policy / "scores.json").read_text())
    for split, result in tiny.scores.items():
        assert recorded[split]["mean_ratio"] == pytest.approx(result.summary()["mean_ratio"])
    assert float(cells[1][3]) == pytest.approx(recorded["test"]["mean_ratio"], abs=1e-4)


def test_the_test_step_reads_the_policy_directory_alone(tiny, tmp_path):
    """The policy's two files copied elsewhere score the same on the first test reaches."""
    for name in ("model.zip", "run.json"):
        shutil.copyfile(tiny.policy / name, tmp_path / name)
    scored = recipe.score_test(tmp_path, 3, 1, progress=False)  # the final step, seal open
    assert [t.cost for t in scored.tasks] == [t.cost for t in tiny.test.tasks[:3]]
    assert (tmp_path / "test" / "benchmark.json").is_file()
    assert scored.policy["label"] == tiny.test.policy["label"] == "tiny (tiny.yml)"


def test_mybot_learn_prints_the_validation_and_test_rows(runs, capsys):
    whole, _, _ = runs  # finished: the command reads its units back and scores nothing
    argv = ["learn", str(PIPELINE), "--out", str(whole.policy), "--workers", "1"]
    assert main([*argv, "--no-progress"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[1] == "| " + " | ".join(SCORES_COLUMNS) + " |"
    assert [line.split(" | ")[0] for line in lines[3:]] == ["| validation", "| test"]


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
        ({"test_reaches": TEST_SPLIT_SIZE + 1}, "test_reaches must be between 0 .* and 1000"),
        ({"test_reaches": -1}, "test_reaches must be between 0"),
        ({"test_reaches": 1.5}, "test_reaches must be an integer"),
    ],
)
def test_a_bad_learning_setting_is_refused_naming_its_key(setting, message):
    with pytest.raises(ValueError, match=message):
        parse_recipe({"distill": {"reaches": 1}, **setting})


def test_joint_range_distances_are_an_input_with_the_joint_range_observation():
    joint_ranges = {"joint_range_observation": True, "inputs": ["joint_range_distances"]}
    assert parse_recipe({"distill": {"reaches": 1}, **joint_ranges}).seen[-1]
