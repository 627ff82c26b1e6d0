"""``mybot learn``: the tiny recipe end to end, its resume after an interruption, what its
policy records, and that it never reads the test split."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch as th

from mybot.agents import benchmark, optimum
from mybot.agents.benchmark import benchmark_policy
from mybot.agents.learning import dagger, tasks
from mybot.agents.learning.policy import load_policy, policy_network
from mybot.agents.learning.recipe import load_recipe, run_recipe
from mybot.agents.policies import ReferenceReplay
from mybot.experiments.cli import main

RECIPES = Path(__file__).parents[1] / "experiments" / "recipes"
TINY = RECIPES / "tiny.yml"


@pytest.fixture(scope="module")
def no_test_split():
    """Reading the test split's optimum table, or drawing its seeds, fails the run."""
    load_optimum, split_seeds = optimum.load_optimum, tasks.split_seeds

    def guarded_table(split="test", path=None):
        assert split != "test", "the learning run read the test split's optimum"
        return load_optimum(split, path)

    def guarded_seeds(split, count=None):
        assert split != "test", "the learning run drew test reaches"
        return split_seeds(split, count)

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(optimum, "load_optimum", guarded_table)
        patch.setattr(benchmark, "load_optimum", guarded_table)
        patch.setattr(tasks, "split_seeds", guarded_seeds)
        yield


@pytest.fixture(scope="module")
def runs(tmp_path_factory, no_test_split):
    """The tiny recipe run through, and run again in another directory interrupted inside its
    second fit, then resumed (its plans copied from the first: a finished unit)."""
    root = tmp_path_factory.mktemp("learn")
    whole = run_recipe(TINY, root / "whole", 1, progress=False)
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
            run_recipe(TINY, resumed_dir, 1, progress=False)
    kept = sorted(path.name for path in (resumed_dir / "members" / "member-0").iterdir())
    resumed = run_recipe(TINY, resumed_dir, 1, progress=False)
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


def test_the_tiny_recipe_is_scored_on_its_validation_reaches_beside_the_reference(runs):
    whole, _, _ = runs
    scored = whole.validation
    count = load_recipe(TINY).validation_reaches
    reference = benchmark_policy(
        ReferenceReplay(), "validation", count, ReferenceReplay().env_kwargs(), progress=False
    )
    assert [t.seed for t in scored.tasks] == [t.seed for t in reference.tasks]
    assert [t.seed for t in scored.tasks] == list(range(100_000, 100_000 + count))
    assert [t.optimum_cost for t in scored.tasks] == [t.optimum_cost for t in reference.tasks]
    assert all(np.isfinite(t.ratio) and t.ratio > 0 for t in scored.tasks)
    written = json.loads((whole.policy / "validation" / "benchmark.json").read_text())
    assert written["mean_ratio"] == pytest.approx(scored.summary()["mean_ratio"], rel=1e-12)


def test_the_policy_records_the_recipe_commit_seeds_and_versions_and_no_path(runs, tmp_path):
    whole, _, _ = runs
    text = (whole.policy / "run.json").read_text()
    built = json.loads(text)["built_by"]
    assert built["recipe"] == {"name": "tiny.yml", "content": TINY.read_text()}
    assert built["seeds"] == [0] and built["commit"]
    assert {"numpy", "gymnasium", "mujoco"} <= set(built["versions"])
    rounds = [entry["round"] for entry in built["rounds"]["member-0"]]
    assert rounds == ["distill-0", "distill-1", "fresh-1"]
    assert str(whole.policy.parent) not in text and str(Path.home()) not in text


def test_a_run_directory_of_another_recipe_is_refused(runs, tmp_path):
    whole, _, _ = runs
    other = tmp_path / "other.yml"
    other.write_text(TINY.read_text().replace("seed: 0", "seed: 1"))
    with pytest.raises(ValueError, match="holds a run of another recipe .*seed = 0, not 1"):
        run_recipe(other, whole.policy, 1, progress=False)
    with pytest.raises(SystemExit):
        main(["learn", str(other), "--out", str(whole.policy), "--workers", "1"])


def test_the_shipped_recipes_are_valid():
    best = load_recipe(RECIPES / "reach-best.yml")
    assert best.members == 6 and best.distill.reaches == 2000
    assert best.hard is not None and best.hard.anchors == 1500
    assert load_recipe(TINY).members == 1
    assert np.isfinite(best.distill.learning_rate)
