"""The from-scratch baseline: chunked training scored on held-out reaches, resumable."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest

from mybot.agents.benchmark import benchmark_policy
from mybot.agents.optimum import load_optimum
from mybot.agents.policies import RunPolicy
from mybot.experiments.cli import main
from mybot.experiments.studies.scratch import main as scratch
from mybot.experiments.studies.scratch_baseline import (
    CURVE_JSON,
    RUN_FOLDER,
    chunk_targets,
    scratch_learning_curve,
)


def test_chunk_targets_end_at_the_budget_and_reject_bad_sizes():
    assert chunk_targets(300, 100) == [100, 200, 300]
    assert chunk_targets(250, 100) == [100, 200, 250]
    for timesteps, every in ((100, 0), (100, 200)):
        with pytest.raises(ValueError, match="every"):
            chunk_targets(timesteps, every)


def test_a_chunked_run_scores_its_policy_on_held_out_tasks_and_resumes(tmp_path):
    table = load_optimum("test")  # any stored optimum: two of its tasks stand in for validation
    table = replace(table, tasks=table.tasks[:2])
    calls = []

    def train(arguments):
        calls.append(arguments)
        return main(arguments)

    history = scratch_learning_curve(tmp_path, train, table, 1024, 512, progress=False)
    assert [entry["env_steps"] for entry in history] == [512, 1024]
    assert "--resume" not in calls[0] and "--resume" in calls[1]
    assert all("--no-progress" in arguments for arguments in calls)
    run = tmp_path / RUN_FOLDER
    assert json.loads((run / "run.json").read_text())["warm_start"] == "none"
    policy = RunPolicy(run)  # the last entry is the final policy's score on those tasks
    again = benchmark_policy(policy, count=2, env_kwargs=policy.env_kwargs(), optimum=table,
                             progress=False)  # fmt: skip
    assert history[-1]["mean_ratio"] == pytest.approx(again.summary()["mean_ratio"], rel=1e-12)
    assert history[-1]["mean_ratio"] > 1  # a barely trained policy is worse than the optimum

    resumed = scratch_learning_curve(tmp_path, train, table, 1024, 512, progress=False)
    assert resumed == history and len(calls) == 2  # nothing retrained
    with pytest.raises(ValueError, match="other settings"):
        scratch_learning_curve(tmp_path, train, table, 1024, 256, progress=False)
    assert json.loads((tmp_path / CURVE_JSON).read_text())["history"] == history


def test_the_study_rejects_bad_arguments(tmp_path):
    with pytest.raises(SystemExit, match="validation-tasks"):
        scratch(["--out", str(tmp_path), "--validation-tasks", "0"])
    with pytest.raises(SystemExit, match="every"):
        scratch(["--out", str(tmp_path), "--timesteps", "100", "--every", "200",
                 "--validation-optimum", str(_validation_optimum_file())])  # fmt: skip


def _validation_optimum_file():
    from mybot.agents.optimum import stored_optimum_path

    return stored_optimum_path("validation")
