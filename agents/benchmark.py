"""Learned versus optimal on the reach task family: each task's cost beside its DDP optimum.

:func:`benchmark_policy` rolls a policy (anything with SB3's ``predict``) through each task of
a split (:mod:`mybot.agents.task_splits`) and compares its cost J (eq. 7) with the stored DDP
optimum of that task and the stored cost of its reference replayed without optimization
(:mod:`mybot.agents.optimum`), so no planning happens while scoring:

- ``ratio`` = J_policy / J_DDP (1 is optimal; the DDP expert itself scores about 1),
- ``normalized_score`` = 100 (J_ref - J_policy) / (J_ref - J_DDP), the offline-RL convention
  (D4RL's): the reference replay scores 0, the DDP optimum 100 (None where the table has no
  reference cost),
- ``success``: the final end-effector position error is at most :data:`SUCCESS_RADIUS`, or at
  most :data:`SUCCESS_TOLERANCE` beyond the optimum's own final error (the optimum trades
  exact arrival for less torque change and on a few reaches ends beyond the radius itself);
  ``success_1cm``: within :data:`SUCCESS_RADIUS` alone,
- ``torque_change`` = Ts sum_i |u_i|_1 (N m) and the final error, beside the optimum's,
- ``cost_terms``: each term of J (:data:`~mybot.agents.learning.rollout.COST_TERMS`), beside the
  optimum's.

The summary is the mean, median, 90th and 99th percentile and maximum of the ratios, the mean
and median normalized score, the two success rates (``success_rate`` by the definition above,
``success_rate_1cm`` by the radius alone: the one ``success_rate`` meant before the normalized
score came), and ``excess_by_term``: the mean ratio's excess over the optimum split by the term
it lies in,

    mean_ratio - 1 = sum_t mean_k (J_t,policy,k - J_t,DDP,k) / J_DDP,k,

since the terms of each J sum to it (in the summary where the stored optimum has its terms).
Chunks of tasks are independent work units (:mod:`mybot.agents.parallel`) on a local pool or a
Ray cluster; with a ``store`` directory each finished task is kept there, and a rerun scores
only the missing ones. The scores do not depend on where or in which chunks they were made.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import mybot_env  # noqa: F401  (registers the ids)
from mybot.agents.evaluation import evaluate_policy_cost
from mybot.agents.learning.rollout import COST_TERMS, Policy
from mybot.agents.optimum import OptimumTable, load_optimum
from mybot.agents.parallel import Backend, as_backend, run_units
from mybot.agents.unit_store import ResultStore

SUCCESS_RADIUS = 0.01
"""Final position error (m) up to which a reach counts as a success."""
SUCCESS_TOLERANCE = 0.001
"""How far (m) beyond the optimum's own final error a reach still counts as a success."""

BENCHMARK_FILE = "benchmark.json"
CSV_FILE = "benchmark.csv"
PLOT_FILE = "ratios.png"


@dataclass(frozen=True)
class TaskScore:
    """One task of the benchmark: the policy's numbers beside the optimum's."""

    seed: int
    ratio: float
    cost: float
    optimum_cost: float
    final_error: float
    optimum_final_error: float
    torque_change: float
    optimum_torque_change: float
    success: bool
    success_1cm: bool
    reference_cost: float | None
    normalized_score: float | None
    cost_terms: dict[str, float] = field(default_factory=dict)
    optimum_cost_terms: dict[str, float] = field(default_factory=dict)

    def excess(self, term: str) -> float:
        """(J_term,policy - J_term,DDP) / J_DDP: this term's share of ``ratio - 1``."""
        return (self.cost_terms[term] - self.optimum_cost_terms[term]) / self.optimum_cost


@dataclass(frozen=True)
class BenchmarkResult:
    """The scores of one policy on one split."""

    split: str
    policy: dict[str, Any]
    tasks: list[TaskScore]

    @property
    def ratios(self) -> np.ndarray:
        return np.array([task.ratio for task in self.tasks])

    @property
    def normalized_scores(self) -> np.ndarray | None:
        """Each task's normalized score, or None where a task has none."""
        scores = [task.normalized_score for task in self.tasks]
        return None if None in scores else np.array(scores)

    def summary(self) -> dict[str, Any]:
        ratios = self.ratios
        summary: dict[str, Any] = {
            "mean_ratio": float(np.mean(ratios)),
            "median_ratio": float(np.median(ratios)),
            "p90_ratio": float(np.quantile(ratios, 0.9)),
            "p99_ratio": float(np.quantile(ratios, 0.99)),
            "max_ratio": float(np.max(ratios)),
            "success_rate": float(np.mean([task.success for task in self.tasks])),
            "success_rate_1cm": float(np.mean([task.success_1cm for task in self.tasks])),
        }
        if (scores := self.normalized_scores) is not None:
            summary["mean_normalized_score"] = float(np.mean(scores))
            summary["median_normalized_score"] = float(np.median(scores))
        if all(task.cost_terms and task.optimum_cost_terms for task in self.tasks):
            summary["excess_by_term"] = {
                term: float(np.mean([task.excess(term) for task in self.tasks]))
                for term in COST_TERMS
            }
        return summary

    def to_json(self) -> dict[str, Any]:
        return {
            "split": self.split,
            "policy": self.policy,
            "success_radius_m": SUCCESS_RADIUS,
            "success_tolerance_m": SUCCESS_TOLERANCE,
            "tasks_count": len(self.tasks),
            **self.summary(),
            "tasks": [asdict(task) for task in self.tasks],
        }

    @classmethod
    def read(cls, path: Path) -> BenchmarkResult:
        """The result a :meth:`write` put in ``path`` (its ``benchmark.json``)."""
        data = json.loads(Path(path).read_text())
        tasks = [TaskScore(**task) for task in data["tasks"]]
        return cls(split=data["split"], policy=data["policy"], tasks=tasks)

    def line(self) -> str:
        s = self.summary()
        score = (
            f", normalized score {s['mean_normalized_score']:.1f}"
            if "mean_normalized_score" in s
            else ""
        )
        return (
            f"{len(self.tasks)} {self.split} tasks: mean ratio {s['mean_ratio']:.4f}, median "
            f"{s['median_ratio']:.4f}, p90 {s['p90_ratio']:.4f}, p99 {s['p99_ratio']:.4f}"
            f"{score}, success {100 * s['success_rate']:.1f} % "
            f"({100 * s['success_rate_1cm']:.1f} % within 1 cm)"
        )

    def excess_line(self) -> str | None:
        """The mean ratio's excess over 1 by term of J, largest first (None where the optimum
        has no terms)."""
        excess = self.summary().get("excess_by_term")
        if excess is None:
            return None
        parts = sorted(excess.items(), key=lambda item: -abs(item[1]))
        return "mean ratio - 1 by term: " + ", ".join(f"{t} {v:+.4f}" for t, v in parts)

    def write(self, out: Path) -> list[Path]:
        """``benchmark.json``, ``benchmark.csv`` and the ratio histogram ``ratios.png``."""
        out.mkdir(parents=True, exist_ok=True)
        (out / BENCHMARK_FILE).write_text(json.dumps(self.to_json(), indent=1) + "\n")
        rows = [_csv_row(task) for task in self.tasks]
        columns = list(dict.fromkeys(name for row in rows for name in row))  # any row's, in order
        with (out / CSV_FILE).open("w", newline="") as handle:
            writer = csv.DictWriter(handle, fieldnames=columns)
            writer.writeheader()
            writer.writerows(rows)
        plot_ratio_distribution({self.policy.get("label", "policy"): self}, out / PLOT_FILE)
        return [out / BENCHMARK_FILE, out / CSV_FILE, out / PLOT_FILE]


def _csv_row(task: TaskScore) -> dict[str, Any]:
    """One CSV row: the scalar fields, then a column per term (``<term>_cost``, and
    ``optimum_<term>_cost``)."""
    row = {k: v for k, v in asdict(task).items() if not isinstance(v, dict)}
    row.update({f"{term}_cost": value for term, value in task.cost_terms.items()})
    row.update({f"optimum_{term}_cost": v for term, v in task.optimum_cost_terms.items()})
    return row


PolicyFactory = Callable[[], tuple[Policy, Callable[[np.ndarray], np.ndarray] | None]]
"""Builds a policy (and its observation normalization, or None) inside a worker."""


@dataclass(frozen=True)
class _Unit:
    seeds: list[int]
    make_policy: PolicyFactory
    env_id: str
    env_kwargs: dict[str, Any]
    optimum: OptimumTable


class GivenPolicy:
    """A :data:`PolicyFactory` that hands out one existing (picklable) policy."""

    def __init__(self, policy: Policy) -> None:
        self.policy = policy

    def __call__(self) -> tuple[Policy, None]:
        return self.policy, None


def benchmark_policy(
    policy: Policy | PolicyFactory,
    split: str = "test",
    count: int | None = None,
    env_kwargs: dict[str, Any] | None = None,
    backend: Backend | int = 1,
    optimum: OptimumTable | None = None,
    progress: bool = True,
    label: str | None = None,
    store: Path | None = None,
) -> BenchmarkResult:
    """Score ``policy`` on the tasks of ``split`` against their stored DDP optimum.

    Parameters
    ----------
    policy : Policy or PolicyFactory
        Anything with SB3's ``predict`` (an SB3 model, a :class:`~mybot.agents.training.
        TrainedAgent`, the DDP expert), or a picklable factory returning ``(policy,
        normalize_observation)``, which each work unit calls once (so a pool or a cluster needs
        no picklable policy, e.g. :func:`mybot.agents.training.load_trained` of a run directory).
    split : str
        ``"test"`` (default) or another split that has a stored optimum.
    count : int, optional
        Score only the first ``count`` tasks of the split.
    env_kwargs : dict, optional
        ``gym.make`` keywords of the reach env the policy acts in (for example those of its
        training run); they must not change the task a seed draws, which is checked.
    backend : Backend or int
        Where the tasks are scored (:mod:`mybot.agents.parallel`): a backend, or a number of
        local processes (1: this process).
    optimum : OptimumTable, optional
        Instead of the stored one; it must hold ``split``.
    label : str, optional
        The policy's name in the JSON and the plot.
    store : path, optional
        A directory keeping each finished task's score (:class:`~mybot.agents.unit_store.
        ResultStore`); tasks already there are not scored again. A factory with a ``digest()``
        (:class:`~mybot.agents.policies.RunPolicy`: the SHA-256 of its files) ties the store to
        those weights; an object with ``predict`` is known by its ``label`` alone.

    Raises
    ------
    ValueError
        If ``count`` exceeds the stored tasks, ``optimum`` holds another split, a task drawn now
        differs from the stored one, or ``store`` holds the scores of another policy or split.
    """
    if optimum is not None and optimum.split != split:
        raise ValueError(
            f"the optimum table given holds the {optimum.split} split, not split={split!r}; pass "
            f"split={optimum.split!r} or the {split} split's table"
        )
    optimum = load_optimum(split) if optimum is None else optimum
    stored = [task.seed for task in optimum.tasks]
    if count is not None and not 1 <= count <= len(stored):
        raise ValueError(f"count must be between 1 and {len(stored)}, got {count}")
    seeds = stored if count is None else stored[:count]
    if callable(getattr(policy, "predict", None)):
        make_policy: PolicyFactory = GivenPolicy(policy)
    elif callable(policy):
        make_policy = policy
    else:
        raise ValueError(
            "policy must have SB3's predict(observation, state, episode_start, deterministic) or "
            "be a factory returning (policy, normalize_observation), got "
            f"{type(policy).__name__}"
        )
    kwargs = {**optimum.env_kwargs, **(env_kwargs or {})}
    description = {"label": label or type(policy).__name__, "env_kwargs": kwargs}
    scores: dict[int, TaskScore] = {}
    results = None
    if store is not None:
        identity = {
            "split": optimum.split,
            "policy": description,
            "optimum": optimum.created,
            "fields": [f.name for f in fields(TaskScore)],  # scores of another format never count
        }
        digest = getattr(make_policy, "digest", None)
        if callable(digest):  # a policy read from files: scores of other weights never count
            identity["policy_digest"] = digest()
        results = ResultStore(store, identity)
        for name in results.names():
            score = TaskScore(**results.read(name))
            scores[score.seed] = score

    def keep(_: int, part: list[TaskScore]) -> None:
        for score in part:
            scores[score.seed] = score
            if results is not None:
                results.write(f"seed_{score.seed:05d}", asdict(score))

    todo = [seed for seed in seeds if seed not in scores]
    backend = as_backend(backend)
    with backend:
        chunks = _chunks(todo, backend.slots)
        units = [_Unit(chunk, make_policy, optimum.env_id, kwargs, optimum) for chunk in chunks]
        run_units(_score, units, keep, backend, progress=progress, description="task chunks")
    tasks = [scores[seed] for seed in seeds]
    return BenchmarkResult(split=optimum.split, policy=description, tasks=tasks)


def _chunks(seeds: Sequence[int], slots: int) -> list[list[int]]:
    """Contiguous chunks of about four per slot (each unit builds its policy once per chunk),
    in seed order."""
    size = max(1, math.ceil(len(seeds) / (4 * max(1, slots))))
    return [list(seeds[start : start + size]) for start in range(0, len(seeds), size)]


def _score(unit: _Unit) -> list[TaskScore]:
    policy, normalize = unit.make_policy()
    env = gym.make(unit.env_id, **unit.env_kwargs)
    try:
        entries = []
        for seed in unit.seeds:
            env.reset(seed=seed)
            entries.append(unit.optimum.check_task(seed, env))
    finally:
        env.close()
    result = evaluate_policy_cost(policy, unit.env_id, unit.seeds, unit.env_kwargs, normalize)
    return [
        TaskScore(
            seed=entry.seed,
            ratio=float(result.cost[k] / entry.cost),
            cost=float(result.cost[k]),
            optimum_cost=entry.cost,
            final_error=float(result.final_position_error[k]),
            optimum_final_error=entry.final_position_error,
            torque_change=float(result.torque_change[k]),
            optimum_torque_change=entry.torque_change,
            success=is_success(float(result.final_position_error[k]), entry.final_position_error),
            success_1cm=bool(result.final_position_error[k] <= SUCCESS_RADIUS),
            reference_cost=entry.reference_cost,
            normalized_score=normalized_score(
                float(result.cost[k]), entry.cost, entry.reference_cost
            ),
            cost_terms={term: float(values[k]) for term, values in result.cost_terms.items()},
            optimum_cost_terms=dict(entry.cost_terms),
        )
        for k, entry in enumerate(entries)
    ]


def is_success(final_error: float, optimum_final_error: float) -> bool:
    """Whether a reach that ends ``final_error`` (m) from its target succeeds: within
    :data:`SUCCESS_RADIUS`, or within :data:`SUCCESS_TOLERANCE` of the optimum's own final
    error."""
    return final_error <= max(SUCCESS_RADIUS, optimum_final_error + SUCCESS_TOLERANCE)


def normalized_score(
    cost: float, optimum_cost: float, reference_cost: float | None
) -> float | None:
    """100 (J_ref - J) / (J_ref - J_DDP): 0 for the reference replayed, 100 for the optimum
    (None without a reference cost)."""
    if reference_cost is None:
        return None
    return 100.0 * (reference_cost - cost) / (reference_cost - optimum_cost)


def plot_ratio_distribution(results: dict[str, BenchmarkResult], path: Path) -> Path:
    """Empirical CDFs of the per-task optimality ratios of one or more policies."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(figsize=(6, 3.6))
    for label, result in results.items():
        ratios = np.sort(result.ratios)
        fractions = np.arange(1, len(ratios) + 1) / len(ratios)
        axes.step(ratios, fractions, where="post", label=f"{label} (mean {ratios.mean():.3f})")
    axes.axvline(1.0, color="k", linestyle=":", linewidth=1, label="DDP optimum")
    axes.set_xscale("log")
    axes.set_xlabel("J_policy / J_DDP per task")
    axes.set_ylabel("fraction of tasks")
    axes.legend(fontsize=8, loc="upper left", bbox_to_anchor=(0, -0.2), frameon=False)
    axes.grid(alpha=0.3)
    figure.savefig(path, dpi=120, bbox_inches="tight")  # the legend below the axes
    plt.close(figure)
    return path
