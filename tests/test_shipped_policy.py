"""The shipped reach policy loads, acts, and reproduces the benchmark the README shows."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from mybot.agents.benchmark import benchmark_policy
from mybot.agents.optimum import load_optimum
from mybot.agents.policies import RunPolicy

ROOT = Path(__file__).resolve().parent.parent
SHIPPED = ROOT / "experiments" / "policies" / "reach-best"
COMMITTED = ROOT / "docs" / "results" / "benchmark" / "reach-best" / "benchmark.json"
FINE_TUNED = ROOT / "experiments" / "policies" / "reach-finetuned"
PORTABLE = (0, 2, 3)
"""Positions of test tasks to score again: three whose v0 reach moved with the CPU's round-off
(its start IK stopped at another point of the self-motion, and the policies' ratios moved by up
to 7.6 %). On v1 the task is the same on every CPU; what remains is the policies' own round-off
in torch's kernels (below 1e-6 relative here)."""


def _portable_scores(factory: RunPolicy, committed: dict, positions: tuple[int, ...]):
    """The policy's scores on the committed benchmark's tasks at ``positions``, and those."""
    stored = load_optimum("test")
    table = replace(stored, tasks=[stored.tasks[k] for k in positions])
    result = benchmark_policy(
        factory, optimum=table, env_kwargs=factory.env_kwargs(), progress=False
    )
    return zip(result.tasks, [committed["tasks"][k] for k in positions], strict=True)


def test_shipped_policy_acts_and_reproduces_its_committed_test_scores():
    factory = RunPolicy(SHIPPED)
    policy, _ = factory()
    action, _ = policy.predict(np.zeros(74))
    assert action.shape == (7,) and np.all(np.abs(action) <= 1)
    committed = json.loads(COMMITTED.read_text())
    assert committed["policy"]["env_kwargs"]["reference_residual"] is True
    for task, stored in _portable_scores(factory, committed, PORTABLE):
        assert task.seed == stored["seed"]
        assert task.ratio == pytest.approx(stored["ratio"], rel=1e-6)
        assert task.final_error == pytest.approx(stored["final_error"], rel=1e-6)


def test_readme_fine_tuning_table_quotes_the_committed_benchmarks():
    readme = (ROOT / "README.md").read_text()
    scores = {}
    names = (
        "reference", "reach-distilled", "reach-distilled-2000", "reach-ensemble",
        "reach-finetuned",
    )  # fmt: skip
    for name in (*names, "reach-ppo-scratch"):
        result = json.loads((COMMITTED.parent.parent / name / "benchmark.json").read_text())
        scores[name] = result
        row = next(line for line in readme.splitlines() if f"(`{name}`" in line)
        cells = [cell.strip() for cell in row.strip("|").split("|")]
        assert cells[2:] == [
            f"{result['mean_ratio']:.4f}",
            f"{result['median_ratio']:.4f}",
            f"{100 * result['success_rate']:.0f} %",
        ]
    prior, tuned = (scores[n]["mean_ratio"] - 1 for n in ("reach-distilled", "reach-finetuned"))
    assert f"by {100 * (1 - tuned / prior):.0f} % (from {prior:.3f} to {tuned:.3f})" in readme
    assert json.loads((FINE_TUNED / "policy.json").read_text())["training"]["prior"] == (
        "experiments/policies/reach-distilled"
    )


def test_readme_scratch_baseline_quotes_its_committed_curve_and_run():
    """The from-scratch paragraph's numbers are the committed ``mybot scratch`` curve's, and the
    shipped run is that curve's (its config, budget and no warm start)."""
    readme = (ROOT / "README.md").read_text()
    curve = json.loads((ROOT / "docs" / "results" / "scratch" / "curve.json").read_text())
    history = curve["history"]
    best = min(history, key=lambda entry: entry["mean_ratio"])
    assert f"Its best validation mean ratio is {best['mean_ratio']:.1f}" in readme
    assert f"from {history[0]['mean_ratio']:.1f} at" in readme
    run = json.loads(
        (ROOT / "experiments" / "policies" / "reach-ppo-scratch" / "run.json").read_text()
    )
    assert run["warm_start"] == "none" and run["total_timesteps"] == history[-1]["env_steps"]
    assert run["config_file"] == "experiments/configs/ppo-reach-scratch.yml"
    tuned = json.loads((FINE_TUNED / "policy.json").read_text())["training"]
    assert f"mean ratio of {tuned['validation_mean_ratio']:.3f}" in readme
    assert f"{tuned['env_steps']:,} RL steps" in readme


@pytest.mark.parametrize(
    "name",
    [
        "reach-ppo-scratch",
        "reach-distilled-2000",
        "reach-ensemble",
        "reach-ensemble-fresh",
        "reach-finetuned",
    ],  # fmt: skip
)
def test_shipped_baseline_reproduces_its_committed_test_scores(name):
    factory = RunPolicy(ROOT / "experiments" / "policies" / name)
    committed = json.loads((COMMITTED.parent.parent / name / "benchmark.json").read_text())
    for task, stored in _portable_scores(factory, committed, PORTABLE[::2]):
        assert task.seed == stored["seed"]
        assert task.ratio == pytest.approx(stored["ratio"], rel=1e-6)


def test_readme_fresh_ensemble_paragraph_quotes_its_committed_benchmarks():
    """The validation means that chose ``reach-ensemble-fresh`` and its test row are the
    committed ``mybot benchmark`` outputs; its members are the named ones."""
    readme = (ROOT / "README.md").read_text()
    validation = {
        name: json.loads(
            (ROOT / "docs" / "results" / "validation" / name / "benchmark.json").read_text()
        )
        for name in ("reach-ensemble", "reach-ensemble-fresh")
    }
    test = json.loads(
        (COMMITTED.parent.parent / "reach-ensemble-fresh" / "benchmark.json").read_text()
    )
    fresh, shipped = validation["reach-ensemble-fresh"], validation["reach-ensemble"]
    assert fresh["split"] == shipped["split"] == "validation" and len(fresh["tasks"]) == 200
    assert f"{fresh['mean_ratio']:.4f} against `reach-ensemble`'s {shipped['mean_ratio']:.4f}" in (
        " ".join(readme.split())
    )
    assert f"mean {test['mean_ratio']:.4f}, median {test['median_ratio']:.4f}" in " ".join(
        readme.split()
    )
    assert test["success_rate"] == 1.0
    record = json.loads(
        (ROOT / "experiments" / "policies" / "reach-ensemble-fresh" / "policy.json").read_text()
    )
    members = record["training"]["members"]
    assert [m["source"] for m in members[2:5]] == [
        "experiments/policies/reach-ensemble:2",
        "experiments/policies/reach-ensemble:3",
        "experiments/policies/reach-distilled",
    ]
    priors = [m["training"]["prior"] for m in (members[0], members[5])]
    assert priors == [
        "experiments/policies/reach-distilled-2000",
        "experiments/policies/reach-ensemble:3",
    ]
    assert members[5]["training"]["prior_sha256"] == members[3]["member_sha256"]


def test_the_best_policy_is_the_hard_reach_dagger_run_chosen_on_validation():
    """``reach-best`` is the validation run with the lowest mean ratio, its test row meets the
    target (mean ratio <= 1.10, every reach within 1 cm), and the README quotes both."""
    readme = " ".join((ROOT / "README.md").read_text().split())
    validation = {
        path.parent.name: json.loads(path.read_text())
        for path in (ROOT / "docs" / "results" / "validation").glob("*/benchmark.json")
    }
    chosen = min(validation, key=lambda name: validation[name]["mean_ratio"])
    assert chosen == "reach-best"
    best = json.loads((SHIPPED / "policy.json").read_text())["training"]
    assert best["method"].startswith("DAgger on the reaches where it meets a joint range")
    assert best["prior"] == "experiments/policies/reach-ensemble-fresh"
    assert best["config"]["anchor_tasks"] == 1500
    run = json.loads((ROOT / "docs/results/validation/reach-best/benchmark.json").read_text())
    assert run["policy"]["label"] == "experiments/policies/reach-best"
    test = json.loads(COMMITTED.read_text())
    assert test["mean_ratio"] <= 1.10 and test["success_rate"] == 1.0
    assert (
        f"mean {test['mean_ratio']:.4f}, median {test['median_ratio']:.4f}, p90 "
        f"{test['p90_ratio']:.4f}" in readme
    )
