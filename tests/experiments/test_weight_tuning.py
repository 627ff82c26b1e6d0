"""Cost-weight tuning: resumable studies, the Pareto front writer and trials against replays."""

import csv
import time
from dataclasses import replace

import gymnasium as gym
import numpy as np
import optuna
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from optuna.trial import TrialState

from mybot.experiments import tuning_studies
from mybot.experiments.cli import main
from mybot.experiments.tuning_report import (
    FRONT_COLUMNS,
    best_within,
    margins,
    non_dominated,
    read_csv,
    render_markdown,
)
from mybot.experiments.tuning_studies import (
    open_storage,
    open_study,
    run_study,
    study_name,
    trial_objective,
)
from mybot.experiments.weight_tuning import (
    WEIGHT_GROUPS,
    factors_to_weights,
    score_weights,
    w3_scale_factors,
    weight_columns,
    weights_from_columns,
)
from mybot.planning.plan import plan
from mybot_env.task import CostWeights, Task

SHORT_TASK = Task(target_pose=np.array([0.08, 0.1, -0.38, 0.0, 0.0, 0.0]), horizon=30)
"""A 0.3 s reach of a few cm: plans in a fraction of a second."""
MAX_ITERATIONS = 20
SEEDS = [w3_scale_factors(scale) for scale in (1.0, 10.0, 0.1)]


def _open(url: str, config: dict | None = None) -> optuna.Study:
    config = {"task": "short"} if config is None else config
    return open_study(open_storage(url), study_name("test", None), None, config, SEEDS)


class _InterruptAt:
    """The front objective, with Ctrl-C pressed during call number ``at`` (from 0)."""

    def __init__(self, at: int) -> None:
        self.at, self.calls = at, 0
        self.objective = trial_objective([SHORT_TASK], None, MAX_ITERATIONS)

    def __call__(self, trial: optuna.Trial):
        self.calls += 1
        values = self.objective(trial)
        if self.calls - 1 == self.at:
            raise KeyboardInterrupt
        return values


def _complete(study: optuna.Study) -> list:
    return study.get_trials(states=(TrialState.COMPLETE,))


def test_an_interrupted_study_resumes_to_n_trials_with_none_lost_or_repeated(tmp_path):
    url = f"sqlite:///{tmp_path / 'study.sqlite3'}"
    k, n = 2, 5
    study = _open(url)
    with pytest.raises(KeyboardInterrupt):
        run_study(study, _InterruptAt(k), n, progress=False)
    first = _complete(study)
    assert len(first) == k
    (interrupted,) = study.get_trials(states=(TrialState.FAIL,))
    assert interrupted.params == SEEDS[k]  # the third enqueued start, interrupted mid-plan

    resumed = _open(url)  # a new process: the same command again
    run_study(resumed, trial_objective([SHORT_TASK], None, MAX_ITERATIONS), n, progress=False)
    done = _complete(resumed)
    assert len(done) == n
    assert [(t.number, t.params, t.values) for t in done[:k]] == [
        (t.number, t.params, t.values) for t in first
    ]
    params = [tuple(sorted(t.params.items())) for t in done]
    assert len(set(params)) == n  # no trial evaluated twice
    assert interrupted.params in [t.params for t in done]  # the interrupted one was redone
    assert [t.params for t in done[: len(SEEDS)]] == SEEDS  # in order, the redone one too


def test_a_trial_left_running_by_a_dead_process_is_redone(tmp_path, monkeypatch):
    monkeypatch.setattr(tuning_studies, "HEARTBEAT_INTERVAL_S", 1)
    monkeypatch.setattr(tuning_studies, "HEARTBEAT_GRACE_S", 1)
    url = f"sqlite:///{tmp_path / 'study.sqlite3'}"
    study = _open(url)
    orphan = study.ask()  # a worker takes the first enqueued start, beats once, then dies
    study._storage.record_heartbeat(orphan._trial_id)
    time.sleep(2.0)
    run_study(_open(url), trial_objective([SHORT_TASK], None, MAX_ITERATIONS), 3, progress=False)
    trials = study.get_trials()
    assert trials[orphan.number].state == TrialState.FAIL
    assert [t.params for t in trials if t.state == TrialState.COMPLETE] == [
        SEEDS[1],
        SEEDS[2],
        SEEDS[0],  # the orphan's start redone after those queued before it
    ]


def test_a_study_made_with_other_settings_is_not_resumed(tmp_path):
    url = f"sqlite:///{tmp_path / 'study.sqlite3'}"
    _open(url, {"task": "short"})
    with pytest.raises(ValueError, match="same arguments"):
        _open(url, {"task": "long"})


def _replayed(weights: CostWeights, task: Task) -> tuple[float, float]:
    """Plan with ``plan`` and replay through ``env.step``: (reduction %, final |p_N - pN|)."""
    weighted = replace(task, weights=weights)
    result = plan(task=weighted, max_iterations=MAX_ITERATIONS)
    env = gym.make("mybot_env:MyBotArm-v0", task=weighted)
    env.reset(seed=0)
    unwrapped = env.unwrapped
    before = task.timestep * np.abs(unwrapped.reference.actions).sum()
    after = 0.0
    for torque_rate in result.U:
        _, _, _, _, info = env.step(unwrapped.action_from_torque_rate(torque_rate))
        assert not info["action_clipped"]
        after += task.timestep * np.abs(info["torque_rate"]).sum()
    final_position = unwrapped.data.site_xpos[unwrapped.kinematics.site_id]
    env.close()
    return 100.0 * (before - after) / before, np.linalg.norm(final_position - task.target_pose[:3])


def test_a_trials_objective_equals_an_independent_plan_and_replay(tmp_path):
    study = optuna.create_study(directions=["maximize", "minimize"])
    factors = {g.name: 0.0 for g in WEIGHT_GROUPS}
    study.enqueue_trial(
        factors | {"w1_orientation": 1.0, "w2_linear_velocity": -1.0, "w3_ELY": 1.5}
    )
    study.optimize(trial_objective([SHORT_TASK], None, MAX_ITERATIONS), n_trials=1)
    (trial,) = study.trials
    weights = factors_to_weights(trial.params, SHORT_TASK.weights)
    assert weights.torque_rate[3] == pytest.approx(10**1.5 * 0.001)
    reduction, error = _replayed(weights, SHORT_TASK)
    assert trial.values == pytest.approx([reduction, error], rel=1e-6)

    budget = optuna.create_study()
    budget.enqueue_trial(trial.params)
    budget.optimize(trial_objective([SHORT_TASK], error / 2, MAX_ITERATIONS), n_trials=1)
    assert budget.trials[0].value == pytest.approx(-reduction + 100.0, rel=1e-6)  # 1 budget over


def test_weights_round_trip_through_their_columns():
    weights = factors_to_weights(
        {g.name: 0.1 * i for i, g in enumerate(WEIGHT_GROUPS)}, CostWeights()
    )
    again = weights_from_columns(weight_columns(weights))
    for name in ("pose", "velocity", "torque_rate"):
        np.testing.assert_array_equal(getattr(again, name), getattr(weights, name))
    with pytest.raises(ValueError, match="unknown weight group"):
        factors_to_weights({"w4": 1.0}, CostWeights())
    with pytest.raises(ValueError, match="at least one task"):
        score_weights(CostWeights(), [])


POINTS = st.lists(
    st.tuples(st.integers(-50, 50), st.integers(0, 20)), min_size=1, max_size=30
)  # small integer grids, so that ties occur


def _dominates(a: dict, b: dict) -> bool:
    no_worse = a["torque_change_reduction_pct"] >= b["torque_change_reduction_pct"] and (
        a["final_position_error_m"] <= b["final_position_error_m"]
    )
    return no_worse and (
        a["torque_change_reduction_pct"] > b["torque_change_reduction_pct"]
        or a["final_position_error_m"] < b["final_position_error_m"]
    )


@settings(max_examples=200, deadline=None)
@given(POINTS)
def test_the_front_keeps_exactly_the_non_dominated_points(points):
    rows = [
        {"torque_change_reduction_pct": float(r), "final_position_error_m": e / 100, "id": i}
        for i, (r, e) in enumerate(points)
    ]
    front = non_dominated(rows)
    kept = {row["id"] for row in front}
    for row in rows:
        dominated = any(_dominates(other, row) for other in rows)
        assert (row["id"] not in kept) == dominated
    errors = [row["final_position_error_m"] for row in front]
    assert errors == sorted(errors)
    budget = rows[0]["final_position_error_m"]
    best = best_within(rows, budget)
    assert best["id"] in kept or any(  # a tie with a kept point
        row["torque_change_reduction_pct"] == best["torque_change_reduction_pct"]
        and row["final_position_error_m"] <= budget
        for row in front
    )


def _row(reduction: float, error: float) -> dict:
    return {"torque_change_reduction_pct": reduction, "final_position_error_m": error}


def test_margins_compare_an_evaluated_point_within_each_error_with_the_interpolated_sweep():
    sweep = [_row(10.0, 0.01), _row(30.0, 0.03), _row(5.0, 0.02)]  # (5, 0.02) is dominated
    front = [_row(12.0, 0.005), _row(25.0, 0.019), _row(40.0, 0.05)]
    assert margins(front, sweep, levels=(0.005, 0.01, 0.02, 0.03)) == [
        (0.01, 10.0, 12.0, 2.0),  # 0.005 lies outside the sweep's range
        (0.02, 20.0, 25.0, 5.0),  # the sweep between its points (0.01, 10) and (0.03, 30)
        (0.03, 30.0, 25.0, -5.0),  # the front's point at 0.05 m does not count at 0.03 m
    ]


def test_tune_command_writes_the_front_and_continues_its_studies(tmp_path, capsys):
    args = ["tune", "--out", str(tmp_path), "--trials", "2", "--budgets", "0.05"]
    args += ["--max-iterations", "10", "--sweep-scales", "1", "10"]
    assert main(args) == 0
    storage = f"sqlite:///{tmp_path / 'study.sqlite3'}"
    names = sorted(s.study_name for s in optuna.get_all_study_summaries(storage))
    assert names == ["paper:budget-0.05m", "paper:front"]
    with (tmp_path / "front.csv").open() as file:
        assert tuple(csv.DictReader(file).fieldnames) == FRONT_COLUMNS
    assert (tmp_path / "tune.md").read_text() == render_markdown(tmp_path)
    assert (tmp_path / "tune.png").stat().st_size > 10_000
    assert "tuned front" in capsys.readouterr().out
    assert main([*args[:4], "3", *args[5:]]) == 0  # --trials 3: one more trial each
    for name in names:
        study = optuna.load_study(study_name=name, storage=storage)
        assert len(_complete(study)) == 3
    front = read_csv(tmp_path / "front.csv")
    assert non_dominated(front) == front


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--trials", "0"], "--trials must be at least 1"),
        (["--trials", "2", "--budgets", "0.01", "-0.05"], "--budgets must be positive"),
        (["--trials", "2", "--tasks", "3"], "need --family"),
        (["--trials", "2", "--family", "--tasks", "0"], "--tasks must be between 1"),
        (["--trials", "2", "--family", "--validation", "201"], "--validation must be between"),
        (["--trials", "2", "--max-iterations", "0"], "--max-iterations must be at least 1"),
        (["--trials", "2", "--sweep-scales", "0"], "--sweep-scales must all be positive"),
        (["--trials", "2", "--storage", "nodb://x"], "no usable database URL"),
        (["--trials", "2", "--batch", "0"], "--batch must be at least 1"),
        (["--trials", "2", "--workers", "0"], "--workers must be at least 1"),
    ],
)
def test_tune_command_rejects_bad_arguments(tmp_path, extra, message):
    with pytest.raises(SystemExit, match=message):
        main(["tune", "--out", str(tmp_path), *extra])
