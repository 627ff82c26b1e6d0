"""Beyond the paper: W1, W2 and W3 of eq. (7) tuned by evolutionary search (Optuna).

The paper notes that "the precision of end-effector posture is highly dependent of the values
of cost-weighting matrices" and that it "can be further minimized by optimizing the values of
cost-weighting matrices in evolutionary algorithm". This module searches the diagonals of W1,
W2 and W3 in log space: a trial draws one log10 factor per :data:`WEIGHT_GROUPS` entry on
eq. (17)'s value, plans every task with the robust iLQR (as ``mybot sweep`` does) and scores
the plans by the paper's two figures of merit, the total torque change (as a reduction against
each task's reference) and the final position error.

Groups: position and orientation of W1, linear and angular velocity of W2, and W3 *per joint*.
Per joint because the torque change sums |tau_j(i+1) - tau_j(i)| over joints whose torques
differ by an order of magnitude (shoulder against wrist): one factor per joint lets the search
spend smoothness where the torque change is, which one W3 scale (the sweep) cannot.

Two samplers, each a study of its own in one storage:

- NSGA-II (:class:`optuna.samplers.NSGAIISampler`) for the front of torque-change reduction
  (maximized) against final position error (minimized); it starts from eq. (17) scaled as the
  W3 sweep does (enqueued), so the sweep's weights are in its first generation;
- CMA-ES (:class:`optuna.samplers.CmaEsSampler`) for one objective per error budget: maximize
  the reduction subject to final error <= budget, as the penalty :func:`budget_objective`.

A trial is :func:`score_weights`, a plain function of (weights, tasks) -> :class:`WeightScore`
that a process pool can run. Studies live in an Optuna storage (by default a SQLite file):
:func:`run_study` continues a study to ``trials`` completed trials, so an interrupted run
resumes with nothing lost: a trial interrupted by Ctrl-C, or left running by a killed process
(found by its stopped heartbeat after :data:`HEARTBEAT_GRACE_S`), is failed and its parameters
are queued again. Several processes or machines may run the same study on one storage.
"""

from __future__ import annotations

import math
import pickle
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import mujoco
import numpy as np
import optuna
import sqlalchemy
from optuna.storages import RDBStorage, RetryHeartbeatStaleTrialCallback, fail_stale_trials
from optuna.trial import TrialState
from tqdm.auto import tqdm

from mybot.experiments.weight_sweep import DEFAULT_SCALES
from mybot.optimizers.ddp import solve
from mybot.optimizers.mybot_presets import preset_options
from mybot.optimizers.mybot_problem import MyBotProblem
from mybot_env.arm_parameters import JOINT_NAMES
from mybot_env.metrics import trajectory_metrics
from mybot_env.model import load_model
from mybot_env.reference import ReferenceTrajectory, compute_reference
from mybot_env.task import CostWeights, Task


@dataclass(frozen=True)
class WeightGroup:
    """Entries ``indices`` of one diagonal (``matrix``: a :class:`CostWeights` field) that
    share one log10 factor."""

    name: str
    matrix: str
    indices: tuple[int, ...]


WEIGHT_GROUPS: tuple[WeightGroup, ...] = (
    WeightGroup("w1_position", "pose", (0, 1, 2)),
    WeightGroup("w1_orientation", "pose", (3, 4, 5)),
    WeightGroup("w2_linear_velocity", "velocity", (0, 1, 2)),
    WeightGroup("w2_angular_velocity", "velocity", (3, 4, 5)),
    *(WeightGroup(f"w3_{joint}", "torque_rate", (j,)) for j, joint in enumerate(JOINT_NAMES)),
)
"""The searched groups; a trial's parameter of the same name is its log10 factor."""

LOG10_FACTOR_RANGE = (-2.0, 2.0)
"""Bounds of every log10 factor on eq. (17)'s value (1/100 to 100 times; ratios between
groups span 10^4 either way)."""

HEARTBEAT_INTERVAL_S = 10
HEARTBEAT_GRACE_S = 60
"""A running trial whose process sent no heartbeat for this long is failed and retried."""

BUDGET_PENALTY = 100.0
"""Percentage points :func:`budget_objective` adds per budget-width of excess final error."""


def factors_to_weights(log10_factors: Mapping[str, float], base: CostWeights) -> CostWeights:
    """``base`` with each group's entries times 10**factor (a missing group keeps ``base``).

    Raises
    ------
    ValueError
        For a name that is no group of :data:`WEIGHT_GROUPS`.
    """
    names = {group.name for group in WEIGHT_GROUPS}
    unknown = sorted(set(log10_factors) - names)
    if unknown:
        raise ValueError(f"unknown weight group(s) {unknown}; the groups are {sorted(names)}")
    diagonals = {name: getattr(base, name).copy() for name in ("pose", "velocity", "torque_rate")}
    for group in WEIGHT_GROUPS:
        factor = 10.0 ** log10_factors.get(group.name, 0.0)
        diagonals[group.matrix][list(group.indices)] *= factor
    return CostWeights(**diagonals)


def weight_columns(weights: CostWeights) -> dict[str, float]:
    """One value per group (its first entry; a tuned group's entries are equal)."""
    return {g.name: float(getattr(weights, g.matrix)[g.indices[0]]) for g in WEIGHT_GROUPS}


def weights_from_columns(columns: Mapping[str, float]) -> CostWeights:
    """The inverse of :func:`weight_columns`: one value per group of :data:`WEIGHT_GROUPS`.

    Raises
    ------
    KeyError
        For a missing group.
    """
    diagonals = {name: np.zeros(size) for name, size in (("pose", 6), ("velocity", 6))}
    diagonals["torque_rate"] = np.zeros(len(JOINT_NAMES))
    for group in WEIGHT_GROUPS:
        diagonals[group.matrix][list(group.indices)] = columns[group.name]
    return CostWeights(**diagonals)


def w3_scale_factors(scale: float) -> dict[str, float]:
    """The log10 factors of the W3 sweep's point ``scale`` (W3 = scale x eq. 17, W1, W2 kept):
    every group's, so that an enqueued trial draws none."""
    return {g.name: math.log10(scale) if g.matrix == "torque_rate" else 0.0 for g in WEIGHT_GROUPS}


@dataclass(frozen=True)
class TaskScore:
    """One task's converged plan, measured as ``mybot sweep`` measures it (Sec. V-B)."""

    torque_change_reduction_pct: float
    final_position_error_m: float
    path_length_m: float
    torque_change_total_Nm: float
    iterations: int
    status: str


@dataclass(frozen=True)
class WeightScore:
    """Scores of one weight set on a set of tasks; the tuned figures are the means."""

    tasks: tuple[TaskScore, ...]

    def mean(self, name: str) -> float:
        return float(np.mean([getattr(task, name) for task in self.tasks]))

    @property
    def torque_change_reduction_pct(self) -> float:
        return self.mean("torque_change_reduction_pct")

    @property
    def final_position_error_m(self) -> float:
        return self.mean("final_position_error_m")

    def summary(self) -> dict[str, float | str]:
        """The columns of ``sweep.csv`` (means over tasks; ``status`` the distinct ones) and
        the largest final error."""
        fields = ("final_position_error_m", "path_length_m", "torque_change_total_Nm")
        return {
            "torque_change_reduction_pct": self.torque_change_reduction_pct,
            **{name: self.mean(name) for name in fields},
            "iterations": self.mean("iterations"),
            "status": "+".join(sorted({task.status for task in self.tasks})),
            "max_final_position_error_m": max(t.final_position_error_m for t in self.tasks),
        }


_MODELS: dict[float, mujoco.MjModel] = {}
_REFERENCES: dict[bytes, ReferenceTrajectory] = {}


def _reference(task: Task) -> tuple[mujoco.MjModel, ReferenceTrajectory]:
    """The task's model and reference of Sec. III, computed once per process (no weights in
    it: the reference does not depend on them)."""
    model = _MODELS.setdefault(task.timestep, load_model(timestep=task.timestep))
    key = pickle.dumps(replace(task, weights=CostWeights()))
    if key not in _REFERENCES:
        _REFERENCES[key] = compute_reference(model, task)
    return model, _REFERENCES[key]


def score_weights(
    weights: CostWeights, tasks: Sequence[Task], max_iterations: int = 200
) -> WeightScore:
    """Plan each task under ``weights`` (the default preset's iLQR from eq. 9) and measure it.

    The reduction is against each task's reference; the error is |p_N[:3] - pN[:3]|.

    Raises
    ------
    ValueError
        For no tasks or ``max_iterations`` < 1.
    """
    if not tasks:
        raise ValueError("score_weights needs at least one task")
    if max_iterations < 1:
        raise ValueError(f"max_iterations must be at least 1, got {max_iterations}")
    options = preset_options("default", max_iterations=max_iterations)
    scores = []
    for task in tasks:
        model, reference = _reference(task)
        problem = MyBotProblem(model, reference, weights=weights)
        result = solve(problem, problem.initial_state, problem.initial_controls(), options)
        metrics = trajectory_metrics(
            problem.cost_model, problem.kinematics, result.X, result.U, task.target_pose
        )
        before = float(np.abs(np.diff(reference.states[:, 2 * model.nv :], axis=0)).sum())
        scores.append(
            TaskScore(
                torque_change_reduction_pct=100.0 * (before - metrics.torque_change_total) / before,
                final_position_error_m=metrics.final_position_error,
                path_length_m=metrics.path_length,
                torque_change_total_Nm=metrics.torque_change_total,
                iterations=int(result.iterations),
                status=str(result.status.value),
            )
        )
    return WeightScore(tuple(scores))


def budget_objective(score: WeightScore, budget: float) -> float:
    """To minimize: minus the reduction, plus :data:`BUDGET_PENALTY` per budget-width by which
    the final error exceeds ``budget`` (m). Equal to minus the reduction when within budget."""
    excess = max(0.0, score.final_position_error_m - budget) / budget
    return -score.torque_change_reduction_pct + BUDGET_PENALTY * excess


def suggest_factors(trial: optuna.Trial) -> dict[str, float]:
    """One log10 factor per group, in :data:`LOG10_FACTOR_RANGE`."""
    return {g.name: trial.suggest_float(g.name, *LOG10_FACTOR_RANGE) for g in WEIGHT_GROUPS}


def trial_objective(
    tasks: Sequence[Task], budget: float | None, max_iterations: int
) -> Callable[[optuna.Trial], float | tuple[float, float]]:
    """The objective of a front study (``budget=None``: reduction, error) or a budget study
    (:func:`budget_objective`); each trial stores :meth:`WeightScore.summary` as user attrs."""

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

    Raises
    ------
    ValueError
        For ``trials`` < 1.
    """
    if trials < 1:
        raise ValueError(f"trials must be at least 1, got {trials}")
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


SWEEP_SCALES = tuple(float(s) for s in np.round(np.logspace(-1.0, 2.0, 13), 4))
"""W3 factors of the baseline front (W3 alone scaled, as ``mybot sweep`` does, on a finer
grid: 0.1 to 100, four per decade)."""


def task_fingerprint(task: Task) -> list[float]:
    """What identifies a task in a study's config: p0, pN, N and Ts."""
    return [*task.start_pose.tolist(), *task.target_pose.tolist(), task.horizon, task.timestep]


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


def w3_sweep(
    tasks: Sequence[Task],
    scales: Sequence[float] = SWEEP_SCALES,
    max_iterations: int = 50,
    progress: bool = True,
) -> list[dict[str, float | str]]:
    """The baseline: :meth:`WeightScore.summary` of W3 = scale x eq. (17) for each scale,
    with the scale (``w3_scale``) and the weights' columns."""
    rows = []
    for scale in tqdm(scales, desc="W3-only sweep", unit="scale", disable=not progress):
        weights = factors_to_weights(w3_scale_factors(scale), tasks[0].weights)
        summary = score_weights(weights, tasks, max_iterations).summary()
        rows.append({"w3_scale": scale, **summary, **weight_columns(weights)})
    return rows


def reach_tasks(seeds: Sequence[int]) -> list[Task]:
    """The tasks ``MyBotArmReach-v0`` draws on ``reset(seed=s)`` for each seed (its default
    keywords: eq. 17's weights, the paper's N and Ts)."""
    import gymnasium as gym

    import mybot_env  # noqa: F401  (registers the ids)
    from mybot.agents.task_splits import REACH_ENV_ID

    env = gym.make(REACH_ENV_ID)
    try:
        tasks = []
        for seed in seeds:
            env.reset(seed=seed)
            tasks.append(env.unwrapped.task)
        return tasks
    finally:
        env.close()
