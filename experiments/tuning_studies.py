"""Evolutionary search of the cost weights: resumable Optuna studies over the trial of
:mod:`mybot.experiments.weight_tuning`.

Two samplers, each a study of its own in one storage:

- NSGA-II (:class:`optuna.samplers.NSGAIISampler`) for the front of torque-change reduction
  (maximized) against final position error (minimized); it starts from eq. (17) scaled as the
  W3 sweep does (enqueued), so the sweep's weights are in its first generation;
- CMA-ES (:class:`optuna.samplers.CmaEsSampler`) for one objective per error budget: maximize
  the reduction subject to final error <= budget, as the penalty
  :func:`~mybot.experiments.weight_tuning.budget_objective`.

Studies live in an Optuna storage (by default a SQLite file): :func:`run_study` continues a
study to ``trials`` completed trials, so an interrupted run resumes with nothing lost: a trial
interrupted by Ctrl-C, or left running by a killed process (found by its stopped heartbeat
after :data:`HEARTBEAT_GRACE_S`), is failed and its parameters are queued again. Several
processes or machines may run the same study on one storage.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import optuna
import sqlalchemy
from optuna.storages import RDBStorage, RetryHeartbeatStaleTrialCallback, fail_stale_trials
from optuna.trial import TrialState
from tqdm.auto import tqdm

from mybot.experiments.weight_sweep import DEFAULT_SCALES
from mybot.experiments.weight_tuning import (
    LOG10_FACTOR_RANGE,
    WEIGHT_GROUPS,
    budget_objective,
    factors_to_weights,
    score_weights,
    task_fingerprint,
    w3_scale_factors,
)
from mybot_env.task import Task

HEARTBEAT_INTERVAL_S = 10
HEARTBEAT_GRACE_S = 60
"""A running trial whose process sent no heartbeat for this long is failed and retried."""


def suggest_factors(trial: optuna.Trial) -> dict[str, float]:
    """One log10 factor per group, in :data:`LOG10_FACTOR_RANGE`."""
    return {g.name: trial.suggest_float(g.name, *LOG10_FACTOR_RANGE) for g in WEIGHT_GROUPS}


def trial_objective(
    tasks: Sequence[Task], budget: float | None, max_iterations: int
) -> Callable[[optuna.Trial], float | tuple[float, float]]:
    """The objective of a front study (``budget=None``: reduction, error) or a budget study
    (:func:`budget_objective`); each trial stores
    :meth:`~mybot.experiments.weight_tuning.WeightScore.summary` as its user attr ``score``."""

    def objective(trial: optuna.Trial) -> float | tuple[float, float]:
        weights = factors_to_weights(suggest_factors(trial), tasks[0].weights)
        score = score_weights(weights, tasks, max_iterations)
        trial.set_user_attr("score", score.summary())
        if budget is None:
            return score.torque_change_reduction_pct, score.final_position_error_m
        return budget_objective(score, budget)

    return objective


def _sqlite_write_ahead_log(connection: Any, _: Any) -> None:
    cursor = connection.cursor()
    cursor.execute("PRAGMA journal_mode=WAL")
    cursor.execute("PRAGMA synchronous=NORMAL")
    cursor.close()


def open_storage(url: str) -> RDBStorage:
    """An Optuna RDB storage (``sqlite:///file``, ``postgresql://...``) with heartbeats, so a
    trial of a killed process is failed and retried.

    A SQLite file is opened in write-ahead-log mode without a sync per commit (a trial's
    dozen small writes otherwise cost more than its plan); several processes may share it on
    one machine's local disk, machines share a PostgreSQL or MySQL server instead.
    """
    with warnings.catch_warnings():  # heartbeats are "experimental" since Optuna 2.8
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        storage = RDBStorage(
            url,
            heartbeat_interval=HEARTBEAT_INTERVAL_S,
            grace_period=HEARTBEAT_GRACE_S,
            heartbeat_stale_trial_callback=RetryHeartbeatStaleTrialCallback(max_retry=None),
        )
    if storage.engine.url.get_backend_name() == "sqlite":
        sqlalchemy.event.listen(storage.engine, "connect", _sqlite_write_ahead_log)
        storage.engine.dispose()  # pooled connections predate the listener
    return storage


def open_study(
    storage: optuna.storages.BaseStorage,
    name: str,
    budget: float | None,
    config: Mapping[str, object],
    enqueue: Sequence[Mapping[str, float]] = (),
    seed: int = 0,
    x0: Mapping[str, float] | None = None,
) -> optuna.Study:
    """Create study ``name`` (NSGA-II for a front, CMA-ES for a budget) or load it.

    ``config`` is stored with a new study and must equal the stored one on loading (so a
    resumed study keeps its tasks and settings); ``enqueue`` (parameter sets to evaluate
    first) is queued by whichever process creates the study; ``x0`` is CMA-ES's initial mean
    (eq. 17, all factors 0, by default) and its step size 0.5 decades. The sampler's seed is
    ``seed`` plus the trials so far, so a resumed run does not replay the first run's draws.

    Raises
    ------
    ValueError
        If the stored study was made with another ``config``.
    """
    directions = ["maximize", "minimize"] if budget is None else ["minimize"]
    try:
        study = optuna.create_study(storage=storage, study_name=name, directions=directions)
        created = True
    except optuna.exceptions.DuplicatedStudyError:
        study = optuna.load_study(study_name=name, storage=storage)
        created = False
    stored = study.user_attrs.get("config")
    if created or stored is None:
        study.set_user_attr("config", dict(config))
        for params in enqueue:
            study.enqueue_trial(dict(params))
    elif stored != dict(config):
        raise ValueError(
            f"study {name!r} in this storage was made with {stored}, not {dict(config)}: "
            "rerun it with the same arguments, or use another --out / --storage"
        )
    seed += len(study.trials)
    if budget is None:
        study.sampler = optuna.samplers.NSGAIISampler(seed=seed)
    else:
        study.sampler = optuna.samplers.CmaEsSampler(
            x0={g.name: 0.0 for g in WEIGHT_GROUPS} | dict(x0 or {}), sigma0=0.5, seed=seed
        )
    return study


def completed(study: optuna.Study) -> int:
    return len(study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)))


def run_study(
    study: optuna.Study,
    objective: Callable[[optuna.Trial], float | tuple[float, float]],
    trials: int,
    progress: bool = True,
    poll_s: float = 5.0,
) -> None:
    """Run trials until ``study`` holds ``trials`` completed ones (those already there count).

    Trials that another process is running count as pending: this process waits for them
    (or for their heartbeat to stop) instead of overshooting. On KeyboardInterrupt the trial
    in progress is failed and its parameters queued again, then the interrupt propagates.
    Queued trials (enqueued starts, retries) run before any new draw, in the order queued, so
    a retry runs once ``trials`` exceeds the completed and queued trials before it.

    Raises
    ------
    ValueError
        For ``trials`` < 1.
    """
    if trials < 1:
        raise ValueError(f"trials must be at least 1, got {trials}")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        retry = RetryHeartbeatStaleTrialCallback(max_retry=None)
    numbers: list[int] = []  # this process's trials

    def tracked(trial: optuna.Trial) -> float | tuple[float, float]:
        numbers.append(trial.number)
        return objective(trial)

    bar = tqdm(
        total=trials, initial=min(completed(study), trials), desc=study.study_name,
        unit="trial", disable=not progress,
    )  # fmt: skip
    with bar:
        while (done := completed(study)) < trials:
            bar.n = done
            bar.refresh()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
                fail_stale_trials(study)
            running = len(study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)))
            if done + running >= trials:
                time.sleep(poll_s)
                continue
            try:
                study.optimize(tracked, n_trials=1, gc_after_trial=False)
            except KeyboardInterrupt:
                for number in numbers[-1:]:
                    trial = study.get_trials(deepcopy=False)[number]
                    if trial.state == TrialState.FAIL:
                        retry(study, trial)
                raise
        bar.n = completed(study)
        bar.refresh()


def study_name(scope: str, budget: float | None) -> str:
    """``SCOPE:front`` or ``SCOPE:budget-0.01m``."""
    return f"{scope}:front" if budget is None else f"{scope}:budget-{budget:g}m"


def tune(
    tasks: Sequence[Task],
    storage: optuna.storages.BaseStorage,
    trials: int,
    budgets: Sequence[float] = (0.01, 0.05),
    scope: str = "paper",
    max_iterations: int = 50,
    seed: int = 0,
    progress: bool = True,
    sweep: Sequence[Mapping[str, Any]] = (),
) -> list[optuna.Study]:
    """Run (or continue) the front study and one study per error budget to ``trials``
    completed trials each; returns them, the front first.

    The front study starts from the W3 scales of ``mybot sweep`` (enqueued); a budget's
    CMA-ES starts from (evaluates first and centres its search on) the point of ``sweep``
    (rows of :func:`w3_sweep`) that saves the most torque change within the budget, or from
    eq. (17) without one.

    Raises
    ------
    ValueError
        For no tasks, ``trials`` < 1, a budget that is not positive, or a stored study made
        with other tasks or settings.
    """
    if not tasks:
        raise ValueError("tune needs at least one task")
    if trials < 1:
        raise ValueError(f"trials must be at least 1, got {trials}")
    if any(not budget > 0 for budget in budgets):
        raise ValueError(f"error budgets must be positive (m), got {list(budgets)}")
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    config = {
        "tasks": [task_fingerprint(task) for task in tasks],
        "max_iterations": max_iterations,
        "groups": [g.name for g in WEIGHT_GROUPS],
        "log10_factor_range": list(LOG10_FACTOR_RANGE),
    }
    seeds = [w3_scale_factors(scale) for scale in DEFAULT_SCALES]
    studies = []
    for budget in (None, *budgets):
        name = study_name(scope, budget)
        within = [row for row in sweep if budget and row["final_position_error_m"] <= budget]
        x0 = None
        if within:
            best = max(within, key=lambda row: row["torque_change_reduction_pct"])
            x0 = w3_scale_factors(best["w3_scale"])
        study = open_study(
            storage, name, budget, config | {"budget": budget, "x0": x0},
            seeds if budget is None else [x0 or w3_scale_factors(1.0)], seed, x0,
        )  # fmt: skip
        run_study(study, trial_objective(tasks, budget, max_iterations), trials, progress)
        studies.append(study)
    return studies
