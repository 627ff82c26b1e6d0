"""Beyond the paper: the search space of W1, W2 and W3 of eq. (7) and the trial that scores
one point of it.

The paper notes that "the precision of end-effector posture is highly dependent of the values
of cost-weighting matrices" and that it "can be further minimized by optimizing the values of
cost-weighting matrices in evolutionary algorithm". The diagonals of W1, W2 and W3 are searched
in log space: a point is one log10 factor per :data:`WEIGHT_GROUPS` entry on eq. (17)'s value
(:func:`factors_to_weights`). A trial, :func:`score_weights`, plans every task with the robust
iLQR (as the W3 sweep study does) and scores the plans by the paper's two figures of merit, the
total torque change (as a reduction against each task's reference) and the final position
error; it is a plain function of (weights, tasks) -> :class:`WeightScore`, which runs as a unit
of :mod:`mybot.agents.parallel` on a local pool or a Ray cluster (:func:`trial_outcome`).
:mod:`mybot.experiments.tuning_studies` drives the evolutionary search over it.

Groups: position and orientation of W1, linear and angular velocity of W2, and W3 *per joint*.
Per joint because the torque change sums |tau_j(i+1) - tau_j(i)| over joints whose torques
differ by an order of magnitude (shoulder against wrist): one factor per joint lets the search
spend smoothness where the torque change is, which one W3 scale (the sweep) cannot.
"""

from __future__ import annotations

import math
import pickle
import traceback
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from functools import partial

import mujoco
import numpy as np

from mybot.agents.parallel import Backend, TrialUnit, map_units, run_trial
from mybot.optimizers.ddp import solve
from mybot.planning.presets import preset_options
from mybot.planning.problem import MyBotProblem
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
TRIAL_BATCH = 4 + int(3 * math.log(len(WEIGHT_GROUPS)))
"""Trials a batched search asks at once (by default): CMA-ES's population for the groups'
dimension (11), so that a batch after the first is one CMA-ES generation."""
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
    """One task's converged plan, measured as the W3 sweep study measures it (Sec. V-B)."""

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


def trial_outcome(
    unit: TrialUnit[CostWeights, Sequence[Task], WeightScore],
) -> WeightScore | Exception:
    """The unit function of a tuning trial: the trial's score, or the exception it raised
    (with its traceback as a note), so that the driver fails that trial alone."""
    try:
        return run_trial(unit)
    except Exception as error:
        error.add_note(f"in the trial's worker:\n{traceback.format_exc()}")
        return error


def budget_objective(score: WeightScore, budget: float) -> float:
    """To minimize: minus the reduction, plus :data:`BUDGET_PENALTY` per budget-width by which
    the final error exceeds ``budget`` (m). Equal to minus the reduction when within budget."""
    excess = max(0.0, score.final_position_error_m - budget) / budget
    return -score.torque_change_reduction_pct + BUDGET_PENALTY * excess


SWEEP_SCALES = tuple(float(s) for s in np.round(np.logspace(-1.0, 2.0, 13), 4))
"""W3 factors of the baseline front (W3 alone scaled, as the W3 sweep study does, on a finer
grid: 0.1 to 100, four per decade)."""


def task_fingerprint(task: Task) -> list[float]:
    """What identifies a task in a study's config: p0, pN, N and Ts."""
    return [*task.start_pose.tolist(), *task.target_pose.tolist(), task.horizon, task.timestep]


def w3_sweep(
    tasks: Sequence[Task],
    scales: Sequence[float] = SWEEP_SCALES,
    max_iterations: int = 50,
    progress: bool = True,
    backend: Backend | int | None = 1,
) -> list[dict[str, float | str]]:
    """The baseline: :meth:`WeightScore.summary` of W3 = scale x eq. (17) for each scale,
    with the scale (``w3_scale``) and the weights' columns; one trial per scale on
    ``backend`` (a :class:`~mybot.agents.parallel.Backend` or a number of local workers)."""
    weights = [factors_to_weights(w3_scale_factors(s), tasks[0].weights) for s in scales]
    trial = partial(score_weights, max_iterations=max_iterations)
    units = [TrialUnit(trial, w, tuple(tasks)) for w in weights]
    scores = map_units(run_trial, units, backend, progress, "W3-only sweep")
    return [
        {"w3_scale": scale, **score.summary(), **weight_columns(w)}
        for scale, w, score in zip(scales, weights, scores, strict=True)
    ]


def reach_tasks(seeds: Sequence[int]) -> list[Task]:
    """The tasks ``MyBotArmReach-v1`` draws on ``reset(seed=s)`` for each seed (its default
    keywords: eq. 17's weights, the paper's N and Ts)."""
    import gymnasium as gym

    import mybot_env  # noqa: F401  (registers the ids)
    from mybot.agents.task_splits import TASK_FAMILY_ENV_ID

    env = gym.make(TASK_FAMILY_ENV_ID)
    try:
        tasks = []
        for seed in seeds:
            env.reset(seed=seed)
            tasks.append(env.unwrapped.task)
        return tasks
    finally:
        env.close()
