"""Tuning trials as work units: batched ask-and-tell on any backend, and its resumption."""

import time
from collections.abc import Callable

import numpy as np
import optuna
import pytest
from optuna.storages import fail_stale_trials
from optuna.trial import TrialState

from mybot.agents.parallel import LocalPool
from mybot.experiments import tuning_studies
from mybot.experiments.tuning_studies import (
    open_storage,
    open_study,
    run_study_batched,
    study_name,
)
from mybot.experiments.weight_tuning import factors_to_weights, score_weights, w3_scale_factors
from mybot_env.task import Task

SHORT_TASK = Task(target_pose=np.array([0.08, 0.1, -0.38, 0.0, 0.0, 0.0]), horizon=30)
"""A 0.3 s reach of a few cm: plans in a fraction of a second."""
MAX_ITERATIONS = 20
SEEDS = [w3_scale_factors(scale) for scale in (1.0, 10.0, 0.1)]
BUDGET = 0.05
BATCH, TRIALS = 3, 5
COMPLETE, RUNNING, WAITING, FAIL = (
    TrialState.COMPLETE,
    TrialState.RUNNING,
    TrialState.WAITING,
    TrialState.FAIL,
)


def _open(url: str, budget: float | None = None) -> optuna.Study:
    enqueue = SEEDS if budget is None else SEEDS[:1]
    return open_study(open_storage(url), study_name("test", budget), budget, {}, enqueue)


def _run(study: optuna.Study, backend, trials: int = TRIALS, budget: float | None = None):
    run_study_batched(
        study, [SHORT_TASK], budget, MAX_ITERATIONS, trials, backend, BATCH, progress=False
    )


class _InProcess:
    """A backend of this process that yields the results in reverse order, or calls
    ``event()`` (in the driver) before running unit number ``at`` of a batch."""

    slots, shares_filesystem = 1, True

    def __init__(self, at: int | None = None, event: Callable[[], None] = lambda: None):
        self.at, self.event = at, event

    def __enter__(self):
        return self

    def __exit__(self, *exc_info):
        pass

    def completed(self, function, units):
        if self.at is None:
            yield from reversed([(index, function(unit)) for index, unit in units])
            return
        for k, (index, unit) in enumerate(units):
            if k == self.at:
                self.event()
            yield index, function(unit)


def _outputs(study: optuna.Study) -> list:
    return [(t.number, t.state, t.params, t.values, t.user_attrs) for t in study.trials]


def _complete(study: optuna.Study) -> list:
    return study.get_trials(states=(COMPLETE,))


def test_batched_studies_are_the_same_on_one_and_two_workers_in_any_order(tmp_path):
    outputs = {}
    with LocalPool(2) as pool:  # one pool for all its studies
        for name, backend in (("one", 1), ("two", pool), ("reversed", _InProcess())):
            url = f"sqlite:///{tmp_path / f'{name}.sqlite3'}"
            studies = [_open(url), _open(url, BUDGET)]
            for study, budget in zip(studies, (None, BUDGET), strict=True):
                _run(study, backend, budget=budget)
            outputs[name] = [_outputs(study) for study in studies]
    assert outputs["two"] == outputs["one"]
    assert outputs["reversed"] == outputs["one"]
    front, budget = outputs["one"]
    assert [trial[1] for trial in front + budget] == [COMPLETE] * (2 * TRIALS)
    assert [trial[2] for trial in front[: len(SEEDS)]] == SEEDS
    for number, _, params, values, _ in front:  # each trial scored its own weights
        score = score_weights(
            factors_to_weights(params, SHORT_TASK.weights), [SHORT_TASK], MAX_ITERATIONS
        )
        expected = [score.torque_change_reduction_pct, score.final_position_error_m]
        assert values == pytest.approx(expected, rel=1e-9), number


def _interrupt() -> None:
    raise KeyboardInterrupt


def test_an_interrupted_batch_resumes_to_n_trials_with_none_lost_or_repeated(tmp_path):
    url = f"sqlite:///{tmp_path / 'study.sqlite3'}"
    study = _open(url)
    with pytest.raises(KeyboardInterrupt):
        _run(study, _InProcess(at=1, event=_interrupt))
    assert [t.state for t in study.trials[:BATCH]] == [COMPLETE, FAIL, FAIL]
    assert [t.state for t in study.trials[BATCH:]] == [WAITING, WAITING]

    resumed = _open(url)  # a new process: the same command again
    _run(resumed, 1)
    done = _complete(resumed)
    assert len(done) == TRIALS
    params = [tuple(sorted(t.params.items())) for t in done]
    assert len(set(params)) == TRIALS  # no trial evaluated twice
    assert [t.params for t in done[: len(SEEDS)]] == SEEDS  # the two interrupted ones redone
    assert not resumed.get_trials(states=(RUNNING, WAITING))


class _Killed(BaseException):
    """The driver dies: nothing of it runs any more (not even an except clause)."""


@pytest.mark.filterwarnings("ignore::optuna.exceptions.ExperimentalWarning")
def test_a_live_batch_keeps_its_heartbeat_and_a_killed_ones_trials_are_redone(
    tmp_path, monkeypatch
):
    monkeypatch.setattr(tuning_studies, "HEARTBEAT_INTERVAL_S", 1)
    monkeypatch.setattr(tuning_studies, "HEARTBEAT_GRACE_S", 2)
    url = f"sqlite:///{tmp_path / 'study.sqlite3'}"
    study = _open(url)

    def another_process_looks_then_the_driver_dies() -> None:
        time.sleep(3.5)  # longer than the grace: only the heartbeats keep the batch alive
        fail_stale_trials(_open(url))
        assert [t.state for t in study.trials] == [COMPLETE, RUNNING, RUNNING]
        raise _Killed

    with pytest.raises(_Killed):
        _run(study, _InProcess(at=1, event=another_process_looks_then_the_driver_dies))
    resumed = _open(url)  # the same command again
    deadline = time.monotonic() + 20.0  # its heartbeats stopped with it: stale after the grace
    while True:  # (under load the last beat may land late, so look again until the deadline)
        time.sleep(0.5)
        fail_stale_trials(resumed)  # (the first thing a run does)
        states = [t.state for t in resumed.trials[1:BATCH]]
        if states == [FAIL, FAIL] or time.monotonic() > deadline:
            break
    assert states == [FAIL, FAIL]
    _run(resumed, 1)
    done = _complete(resumed)
    assert len(done) == TRIALS
    assert [t.params for t in done[: len(SEEDS)]] == SEEDS
    assert len({tuple(sorted(t.params.items())) for t in done}) == TRIALS


def test_a_trial_that_raises_is_failed_alone_and_not_redone(tmp_path, monkeypatch):
    def fails_on_w3_times_10(weights, tasks, max_iterations):
        if weights.torque_rate[0] == pytest.approx(10 * SHORT_TASK.weights.torque_rate[0]):
            raise ArithmeticError("this trial's plan failed")
        return score_weights(weights, tasks, max_iterations)

    monkeypatch.setattr(tuning_studies, "score_weights", fails_on_w3_times_10)
    url = f"sqlite:///{tmp_path / 'study.sqlite3'}"
    with pytest.raises(ArithmeticError, match="plan failed") as raised:
        _run(_open(url), 1)
    assert "in the trial's worker" in "".join(raised.value.__notes__)
    monkeypatch.undo()
    resumed = _open(url)
    _run(resumed, 1)
    states = [t.state for t in resumed.trials]
    assert states[:BATCH] == [COMPLETE, FAIL, FAIL]
    done = _complete(resumed)
    assert len(done) == TRIALS
    assert SEEDS[1] not in [t.params for t in done]  # the raising trial is not queued again
    assert done[1].params == SEEDS[2]  # the one it stopped is


def test_a_batch_size_below_one_is_refused(tmp_path):
    study = _open(f"sqlite:///{tmp_path / 'study.sqlite3'}")
    with pytest.raises(ValueError, match="batch must be a positive integer"):
        run_study_batched(study, [SHORT_TASK], None, MAX_ITERATIONS, TRIALS, 1, 0)
