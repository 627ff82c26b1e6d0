"""Evolutionary search of the cost weights: resumable Optuna studies over the trial of
:mod:`mybot.experiments.weight_tuning`.

Two samplers, each a study of its own in one storage:

- NSGA-II (:class:`optuna.samplers.NSGAIISampler`) for the front of torque-change reduction
  (maximized) against final position error (minimized); it starts from eq. (17) scaled as the
  W3 sweep does (enqueued), so the sweep's weights are in its first generation;
- CMA-ES (:class:`optuna.samplers.CmaEsSampler`) for one objective per error budget: maximize
  the reduction subject to final error <= budget, as the penalty
  :func:`~mybot.experiments.weight_tuning.budget_objective`.

Studies live in an Optuna storage (by default a SQLite file): :func:`run_study` (the objective
in this process) and :func:`run_study_batched` (trials as units on a local pool or a Ray
cluster) continue a study to ``trials`` completed trials, so an interrupted run resumes with
nothing lost: a trial interrupted by Ctrl-C, or left running by a killed process (found by its
stopped heartbeat after :data:`HEARTBEAT_GRACE_S`), is failed and its parameters are queued
again. Several processes or machines may run the same study on one storage.

A batched run uses Optuna's ask-and-tell interface: it asks ``batch`` trials, evaluates their
weights as units of :mod:`mybot.agents.parallel` and tells each result as it arrives, then
asks the next batch. The sampler sees the same storage at every ask whatever the number of
workers and the order the units finish in, so 1 worker, N workers and a cluster give the same
trials; the batch size (not the workers) sets them.
"""

from __future__ import annotations

import threading
import time
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager, nullcontext
from functools import partial
from typing import Any

import optuna
import sqlalchemy
from optuna.storages import RDBStorage, RetryHeartbeatStaleTrialCallback, fail_stale_trials
from optuna.storages._heartbeat import is_heartbeat_enabled
from optuna.trial import TrialState
from tqdm.auto import tqdm

from mybot.agents.parallel import Backend, TrialUnit, as_backend, run_units
from mybot.experiments.weight_sweep import DEFAULT_SCALES
from mybot.experiments.weight_tuning import (
    LOG10_FACTOR_RANGE,
    TRIAL_BATCH,
    WEIGHT_GROUPS,
    WeightScore,
    budget_objective,
    factors_to_weights,
    score_weights,
    task_fingerprint,
    trial_outcome,
    w3_scale_factors,
)
from mybot_env.task import CostWeights, Task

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
        score = score_weights(suggested_weights(trial, tasks), tasks, max_iterations)
        return recorded_values(trial, score, budget)

    return objective


def suggested_weights(trial: optuna.Trial, tasks: Sequence[Task]) -> CostWeights:
    """The weights of ``trial``'s factors (:func:`suggest_factors`) on the first task's."""
    return factors_to_weights(suggest_factors(trial), tasks[0].weights)


def recorded_values(
    trial: optuna.Trial, score: WeightScore, budget: float | None
) -> float | tuple[float, float]:
    """Store ``score``'s summary as ``trial``'s user attr ``score``; the objective value(s)."""
    trial.set_user_attr("score", score.summary())
    if budget is None:
        return score.torque_change_reduction_pct, score.final_position_error_m
    return budget_objective(score, budget)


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
    """Run trials in this process, one at a time, until ``study`` holds ``trials`` completed
    ones (those already there count).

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
    numbers: list[int] = []  # this process's trials

    def tracked(trial: optuna.Trial) -> float | tuple[float, float]:
        numbers.append(trial.number)
        return objective(trial)

    def one_trial(_room: int, _bar: tqdm) -> None:
        try:
            study.optimize(tracked, n_trials=1, gc_after_trial=False)
        except KeyboardInterrupt:
            _fail_and_retry(study, numbers[-1:])
            raise

    _continue(study, trials, one_trial, progress, poll_s)


def run_study_batched(
    study: optuna.Study,
    tasks: Sequence[Task],
    budget: float | None,
    max_iterations: int,
    trials: int,
    backend: Backend | int | None = 1,
    batch: int = TRIAL_BATCH,
    progress: bool = True,
    poll_s: float = 5.0,
) -> None:
    """:func:`run_study` with the objective of :func:`trial_objective`, in batches of up to
    ``batch`` trials asked at once and evaluated as units on ``backend`` (a
    :class:`~mybot.agents.parallel.Backend` or a number of local workers).

    The trials do not depend on the backend. The driver records each trial's heartbeat while
    its unit runs, so the trials of a killed driver are failed and retried as those of a
    killed :func:`run_study`. On KeyboardInterrupt (or an error of the backend) the batch's
    unfinished trials are failed and queued again, in order, then the error propagates; a
    trial that raises is failed alone (not queued again) and its exception propagates, after
    the batch's other unfinished trials are failed and queued again.

    Raises
    ------
    ValueError
        For ``trials`` < 1 or ``batch`` < 1.
    """
    if not (isinstance(batch, int) and batch >= 1):
        raise ValueError(f"batch must be a positive integer, got {batch!r}")
    backend = as_backend(backend)
    trial = partial(score_weights, max_iterations=max_iterations)

    def one_batch(room: int, bar: tqdm) -> None:
        asked: list[optuna.Trial] = []
        told: set[int] = set()

        def tell(index: int, outcome: WeightScore | Exception) -> None:
            if isinstance(outcome, Exception):
                study.tell(asked[index], state=TrialState.FAIL)
                told.add(index)
                raise outcome
            study.tell(asked[index], recorded_values(asked[index], outcome, budget))
            told.add(index)
            bar.update()

        with _heartbeats(study) as beating:
            try:
                for _ in range(min(batch, room)):
                    with warnings.catch_warnings():  # ask-and-tell beats its own heart
                        warnings.filterwarnings("ignore", "Heartbeat of storage")
                        asked.append(study.ask())
                    beating(asked[-1])
                units = [TrialUnit(trial, suggested_weights(t, tasks), tuple(tasks)) for t in asked]
                run_units(trial_outcome, units, tell, backend, progress=False)
            except (KeyboardInterrupt, Exception):
                untold = [t.number for i, t in enumerate(asked) if i not in told]
                _fail_and_retry(study, untold)
                raise

    with backend:
        _continue(study, trials, one_batch, progress, poll_s)


def _continue(
    study: optuna.Study,
    trials: int,
    run: Callable[[int, tqdm], None],
    progress: bool,
    poll_s: float,
) -> None:
    """Call ``run(room, bar)`` to run at most ``room`` trials (room: those still missing
    beyond the completed and running ones) until ``study`` holds ``trials`` completed ones."""
    if trials < 1:
        raise ValueError(f"trials must be at least 1, got {trials}")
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
            run(trials - done - running, bar)
        bar.n = completed(study)
        bar.refresh()


def _fail_and_retry(study: optuna.Study, numbers: Sequence[int]) -> None:
    """Fail the trials ``numbers`` that are still running and queue their parameters again,
    in that order (a trial ``study.optimize`` failed on an interrupt is queued too)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        retry = RetryHeartbeatStaleTrialCallback(max_retry=None)
    trials = study.get_trials(deepcopy=False)
    for number in numbers:
        if trials[number].state == TrialState.RUNNING:
            study.tell(number, state=TrialState.FAIL)
        elif trials[number].state != TrialState.FAIL:
            continue
        retry(study, study.get_trials(deepcopy=False)[number])


@contextmanager
def _heartbeats(study: optuna.Study) -> Iterator[Callable[[optuna.Trial], None]]:
    """While open, a thread records a heartbeat of each trial passed to the yielded function
    (at once, then every heartbeat interval of the storage) for as long as it runs."""
    storage = study._storage  # Optuna has no public accessor
    if not is_heartbeat_enabled(storage):
        yield lambda trial: None
        return
    lock, stop = threading.Lock(), threading.Event()
    trial_ids: list[int] = []

    def beating(trial: optuna.Trial) -> None:
        storage.record_heartbeat(trial._trial_id)
        with lock:
            trial_ids.append(trial._trial_id)

    def beat() -> None:
        while not stop.wait(storage.get_heartbeat_interval()):
            with lock:
                ids = list(trial_ids)
            for trial_id in ids:
                if storage.get_trial(trial_id).state == TrialState.RUNNING:
                    storage.record_heartbeat(trial_id)

    thread = threading.Thread(target=beat, name="trial heartbeats", daemon=True)
    thread.start()
    try:
        yield beating
    finally:
        stop.set()
        thread.join()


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
    backend: Backend | int | None = None,
    batch: int = TRIAL_BATCH,
) -> list[optuna.Study]:
    """Run (or continue) the front study and one study per error budget to ``trials``
    completed trials each; returns them, the front first.

    With a ``backend`` (a :class:`~mybot.agents.parallel.Backend` or a number of local
    workers) the trials run as units in batches of ``batch`` (:func:`run_study_batched`:
    the same trials on any backend); without one, one at a time in this process
    (:func:`run_study`).

    The front study starts from the W3 scales of the W3 sweep study (enqueued); a budget's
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
    backend = None if backend is None else as_backend(backend)
    with nullcontext() if backend is None else backend:  # one pool for all studies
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
            if backend is None:
                run_study(study, trial_objective(tasks, budget, max_iterations), trials, progress)
            else:
                run_study_batched(
                    study, tasks, budget, max_iterations, trials, backend, batch, progress
                )
            studies.append(study)
    return studies
