"""The robustness study: the oracle on each reach's plant, controllers scored against it through
the one rollout loop, a resumable store of units, one-line errors."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

from mybot.agents.benchmark import is_success
from mybot.agents.learning.rollout import rollout
from mybot.agents.policies import ZeroResidual
from mybot.agents.task_splits import TASK_FAMILY_ENV_ID, split_of
from mybot.experiments.studies import robustness
from mybot.planning.plan import plan
from mybot_env.arm_parameters import JOINT_RANGES
from mybot_env.envs.perturbed_plant import PlantPerturbation

LEVELS = (0.0, 0.05)
CONTROLLERS = "reference,closed_loop,oracle_replay"


def arguments(out, *more: str) -> list[str]:
    return ["--out", str(out), "--reaches", "1", "--levels", "0,0.05", "--workers", "1",
            "--controllers", CONTROLLERS, "--no-progress", *more]  # fmt: skip


class CountedPlan:
    """``plan`` that counts its calls (the oracles the study plans)."""

    def __init__(self) -> None:
        self.calls = 0

    def __call__(self, *args, **kwargs):
        self.calls += 1
        return plan(*args, **kwargs)


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    out = tmp_path_factory.mktemp("robustness")
    counted = CountedPlan()
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(robustness, "plan", counted)
        assert robustness.main(arguments(out)) == 0
    return out, json.loads((out / robustness.JSON_FILE).read_text()), counted.calls


def unit_at(data, level):
    (unit,) = [unit for unit in data["units"] if unit["level"] == level]
    return unit


def row_of(data, controller, level):
    (row,) = [r for r in data["summary"] if r["controller"] == controller and r["level"] == level]
    return row


def test_the_reaches_lie_outside_every_split_and_level_zero_is_the_nominal_arm():
    for seed in robustness.reach_seeds(3):
        with pytest.raises(ValueError, match="no split"):
            split_of(seed)
    assert robustness.perturbation(0.0) == PlantPerturbation()
    assert robustness.perturbation(0.1).action_delay == robustness.ACTION_DELAY


def test_one_oracle_per_unit_and_its_replay_is_the_oracle_at_level_zero(study):
    out, data, calls = study
    assert calls == len(LEVELS)
    assert {path.name for path in out.iterdir()} >= {"robustness.md", "robustness.png", "units"}
    nominal = unit_at(data, 0.0)
    assert nominal["controllers"]["oracle_replay"]["ratio"] == pytest.approx(1.0, rel=1e-9)
    assert nominal["oracle"]["replayed_cost"] == pytest.approx(nominal["oracle"]["cost"], rel=1e-9)
    # The nominal arm's oracle is the nominal optimum, planned independently.
    env = gym.make(TASK_FAMILY_ENV_ID)
    env.reset(seed=robustness.FIRST_SEED)
    task = env.unwrapped.task
    assert nominal["oracle"]["cost"] == pytest.approx(plan(task, model=env.unwrapped.model).cost,
                                                      rel=1e-9)  # fmt: skip
    # Delay and noise make the same plan worse on the perturbed arm.
    assert unit_at(data, 0.05)["controllers"]["oracle_replay"]["ratio"] > 1.0


def test_the_table_equals_an_independent_rollout(study):
    out, data, _ = study
    level, seed = 0.05, robustness.FIRST_SEED
    env = gym.make(TASK_FAMILY_ENV_ID, plant=robustness.perturbation(level),
                   reference_residual=True)  # fmt: skip
    played = rollout(env, seed, ZeroResidual())
    q = np.vstack([played.states, env.unwrapped.state])[:, :7]
    margin = np.min(np.minimum(q - JOINT_RANGES[:, 0], JOINT_RANGES[:, 1] - q))
    oracle = unit_at(data, level)["oracle"]
    ratio = played.cost / oracle["cost"]
    row = row_of(data, "reference", level)
    assert row["mean_ratio"] == pytest.approx(ratio, rel=1e-12)
    assert row["p90_ratio"] == pytest.approx(ratio, rel=1e-12)
    assert row["worst_joint_margin"] == pytest.approx(margin, abs=1e-12)
    assert row["success_rate"] == float(
        is_success(played.final_position_error, oracle["final_error"])
    )
    line = f"| reference | 0.05 | 1 | {ratio:.3f} | {ratio:.3f} |"
    assert line in (out / robustness.TABLE_FILE).read_text()


def test_a_rerun_resumes_without_recomputing(study, monkeypatch, capsys):
    out, data, _ = study
    counted = CountedPlan()
    monkeypatch.setattr(robustness, "plan", counted)
    assert robustness.main(arguments(out)) == 0
    assert counted.calls == 0
    assert json.loads((out / robustness.JSON_FILE).read_text()) == data
    (out / robustness.UNITS_DIR / "reach_300000_level_0.0.json").unlink()
    assert robustness.main(arguments(out)) == 0
    assert counted.calls == 1  # the missing unit alone
    again = json.loads((out / robustness.JSON_FILE).read_text())
    for before, after in zip(data["units"], again["units"], strict=True):
        for name, score in before["controllers"].items():
            assert after["controllers"][name]["cost"] == score["cost"]
    capsys.readouterr()
    with pytest.raises(SystemExit) as info:
        robustness.main([*arguments(out)[:-3], "--controllers", "reference", "--no-progress"])
    assert info.value.code == 2
    (line,) = capsys.readouterr().err.splitlines()
    assert "another output directory" in line and counted.calls == 1


@pytest.mark.parametrize(
    ("options", "message"),
    [
        (["--reaches", "0"], "--reaches must be a positive integer"),
        (["--levels", "0,1"], "--levels must lie in [0, 1)"),
        (["--levels", "0,a"], "--levels must be comma-separated numbers"),
        (["--levels", "0.1,0.1"], "names a level twice"),
        (["--controllers", "reference,mystery"], "--controllers must be distinct names"),
        (["--workers", "0"], "--workers must be at least 1"),
        (["--controllers", "learned", "--policy", "nonexistent"], "nonexistent"),
    ],
)
def test_bad_arguments_are_one_line_errors(tmp_path, capsys, options, message):
    with pytest.raises(SystemExit) as info:
        robustness.main(["--out", str(tmp_path / "out"), "--no-progress", *options])
    assert info.value.code == 2
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith("robustness: error: ") and message in line
    assert not (tmp_path / "out" / robustness.JSON_FILE).exists()
