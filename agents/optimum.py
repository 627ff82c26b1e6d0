"""The DDP optimum of every task of a split, computed once and stored with the package.

Benchmarks compare a policy's cost with :func:`load_optimum` instead of planning again. Each
entry holds the planned task's poses, so a changed env (a different draw for the same seed)
is detected rather than compared against the wrong optimum (:meth:`OptimumTable.check_task`).
Each entry also holds J of the reference replayed without optimization (the computed-torque
torque rates of eq. 9), the floor of the normalized score (:mod:`mybot.agents.benchmark`).
``mybot optimum --split test`` regenerates the stored file (:func:`compute_optimum`).
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import asdict, dataclass, field, replace
from datetime import UTC, datetime
from importlib import resources
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import mybot_env  # noqa: F401  (registers the ids)
from mybot.agents.collection import package_versions
from mybot.agents.learning.rollout import rollout
from mybot.agents.parallel import Backend, run_units
from mybot.agents.policies import ZeroResidual
from mybot.agents.task_splits import TASK_FAMILY_ENV_ID, split_seeds
from mybot.agents.unit_store import ResultStore
from mybot.planning.plan import plan

OPTIMUM_FORMAT = "mybot-optimum"
OPTIMUM_VERSION = 1
POSE_TOLERANCE = 1e-9
"""How far (m, rad) a task's redrawn poses may lie from the stored ones."""


@dataclass(frozen=True)
class TaskOptimum:
    """The converged DDP plan of one task, measured by replaying it through ``env.step``.

    ``cost`` is J (eq. 7, minus the replay's return), ``torque_change`` Ts sum_i |u_i|_1 in
    N m, ``final_position_error`` |p_N - p*_N| in m, ``status`` the solver's
    :class:`~mybot.optimizers.ddp.DDPStatus` value, ``cost_terms`` each term of J
    (:data:`~mybot.agents.learning.rollout.COST_TERMS`; empty in a table written before they were
    recorded), ``reference_cost`` J of the reference replayed (eq. 9's torque rates, the zero
    action of the reference-residual env; None in a table written before it was recorded).
    """

    seed: int
    cost: float
    torque_change: float
    final_position_error: float
    status: str
    iterations: int
    start_pose: list[float]
    target_pose: list[float]
    cost_terms: dict[str, float] = field(default_factory=dict)
    reference_cost: float | None = None


@dataclass(frozen=True)
class OptimumTable:
    """The optimum of each task of one split of ``env_id`` (made with ``env_kwargs``)."""

    split: str
    env_id: str
    env_kwargs: dict[str, Any]
    tasks: list[TaskOptimum]
    versions: dict[str, str] = field(default_factory=dict)
    created: str = ""

    def by_seed(self) -> dict[int, TaskOptimum]:
        return {task.seed: task for task in self.tasks}

    def check_task(self, seed: int, env: gym.Env) -> TaskOptimum:
        """The entry of ``seed``, after checking that ``env`` (just reset with that seed)
        drew the same task.

        Raises
        ------
        KeyError
            If the table has no such seed.
        ValueError
            If the env's start or target pose differs from the stored one: the stored optimum
            belongs to another task; regenerate it with ``mybot optimum``.
        """
        entry = self.by_seed()[seed]
        task = env.unwrapped.task
        for name in ("start_pose", "target_pose"):
            drawn, stored = getattr(task, name), np.asarray(getattr(entry, name))
            if not np.allclose(drawn, stored, rtol=0.0, atol=POSE_TOLERANCE):
                raise ValueError(
                    f"seed {seed} drew {name} {drawn.tolist()} but the stored optimum was "
                    f"planned for {stored.tolist()}: the env's sampling changed; regenerate "
                    "the table with `mybot optimum`"
                )
        return entry

    def to_json(self) -> dict[str, Any]:
        return {
            "format": OPTIMUM_FORMAT,
            "version": OPTIMUM_VERSION,
            "split": self.split,
            "env_id": self.env_id,
            "env_kwargs": self.env_kwargs,
            "created": self.created,
            "versions": self.versions,
            "tasks": [asdict(task) for task in self.tasks],
        }

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> OptimumTable:
        if data.get("format") != OPTIMUM_FORMAT or data.get("version") != OPTIMUM_VERSION:
            raise ValueError(
                f"not a {OPTIMUM_FORMAT} v{OPTIMUM_VERSION} file "
                f"(format {data.get('format')!r}, version {data.get('version')!r})"
            )
        tasks = [TaskOptimum(**task) for task in data["tasks"]]
        return cls(
            data["split"], data["env_id"], data["env_kwargs"], tasks, data["versions"],
            data["created"],
        )  # fmt: skip


OTHER_OPTIMUM = 1e-5
"""Relative J by which the solve from eq. (9) must beat the default plan to replace it in the
table: above the two solves' stopping tolerances (both stop once the model expects less than
1e-6 J; on 480 reaches their J differed by at most 1.8e-6 where they found one optimum)."""


def optimum_of_task(
    seed: int, env_id: str = TASK_FAMILY_ENV_ID, env_kwargs: dict[str, Any] | None = None
) -> TaskOptimum:
    """Plan the task that ``env.reset(seed=seed)`` draws and replay the plan through the env.

    The plan is :func:`~mybot.planning.plan.plan`'s default, from the coarse-grid optimum,
    unless the same solve from eq. (9)'s controls (``coarse_factor=None``) ends more than
    :data:`OTHER_OPTIMUM` cheaper. A local method's optimum depends on where it starts: the two
    agree to the stopping tolerance on nearly every reach (then the table holds the plan the DDP
    expert acts on), but on one of 480 random reaches of v0 (seed 3098) the coarse start settled in
    another local optimum 4.1 % higher, with the wrist turned 2.4 rad the other way, and the
    table is what learned policies are measured against."""
    env = gym.make(env_id, **(env_kwargs or {}))
    try:
        env.reset(seed=seed)
        unwrapped = env.unwrapped
        result = plan(task=unwrapped.task, model=unwrapped.model)
        from_reference = plan(task=unwrapped.task, model=unwrapped.model, coarse_factor=None)
        if from_reference.cost < (1.0 - OTHER_OPTIMUM) * result.cost:
            result = from_reference
        replay = rollout(env, seed, PlanReplay(unwrapped.action_from_torque_rate(result.U)))
        return TaskOptimum(
            seed=seed,
            cost=replay.cost,
            torque_change=unwrapped.task.timestep * replay.torque_rate_l1,
            final_position_error=replay.final_position_error,
            status=str(result.status.value),
            iterations=int(result.iterations),
            start_pose=unwrapped.task.start_pose.tolist(),
            target_pose=unwrapped.task.target_pose.tolist(),
            cost_terms=replay.cost_terms,
            reference_cost=reference_cost(seed, env_id, env_kwargs),
        )
    finally:
        env.close()


def reference_cost(
    seed: int, env_id: str = TASK_FAMILY_ENV_ID, env_kwargs: dict[str, Any] | None = None
) -> float:
    """J of the reference replayed on the task ``env.reset(seed=seed)`` draws: the zero action
    of the reference-residual env, so every torque rate is eq. (9)'s u*_i (the cost that
    ``mybot benchmark --reference`` scores)."""
    env = gym.make(env_id, **{**(env_kwargs or {}), "reference_residual": True})
    try:
        return rollout(env, seed, ZeroResidual()).cost
    finally:
        env.close()


class PlanReplay:
    """A plan's actions (N, 7) in order, one per ``predict`` (SB3's signature), from the
    first again on an episode's first step."""

    def __init__(self, actions: np.ndarray) -> None:
        self.actions = actions
        self.step = 0

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        if episode_start is not None and bool(np.asarray(episode_start).reshape(-1)[0]):
            self.step = 0
        action = self.actions[self.step]
        self.step += 1
        return action, state


def compute_optimum(
    split: str = "test",
    count: int | None = None,
    backend: Backend | int | None = None,
    progress: bool = True,
    store: Path | None = None,
) -> OptimumTable:
    """Plan every task of ``split`` (its first ``count``) with the default DDP preset, one
    task per work unit on ``backend`` (:mod:`mybot.agents.parallel`; an int: local processes,
    None: one per core). With ``store``, each finished task is kept in that directory
    (:class:`~mybot.agents.unit_store.ResultStore`) and not planned again."""
    seeds = split_seeds(split, count)
    done: dict[int, TaskOptimum] = {}
    results = None
    if store is not None:
        results = ResultStore(store, {"split": split, "env_id": TASK_FAMILY_ENV_ID})
        done = {k: TaskOptimum(**results.read(f"seed_{s:06d}")) for k, s in enumerate(seeds)
                if f"seed_{s:06d}" in results.names()}  # fmt: skip

    def keep(index: int, task: TaskOptimum) -> None:
        done[index] = task
        if results is not None:
            results.write(f"seed_{task.seed:06d}", asdict(task))

    description = f"optimum of {split}"
    run_units(optimum_of_task, seeds, keep, backend, set(done), progress, description)
    tasks = [done[k] for k in range(len(seeds))]
    return OptimumTable(
        split=split,
        env_id=TASK_FAMILY_ENV_ID,
        env_kwargs={},
        tasks=tasks,
        versions=package_versions(),
        created=datetime.now(UTC).isoformat(timespec="seconds"),
    )


def stored_optimum_path(split: str) -> Path:
    """Where the package keeps the optimum of ``split``."""
    directory = resources.files("mybot.agents") / "data"
    return Path(str(directory / f"optimum-{split}.json"))


def write_optimum(table: OptimumTable, path: Path) -> Path:
    """Write ``table`` as JSON, atomically (a reader never sees half a file)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_suffix(path.suffix + ".partial")
    partial.write_text(json.dumps(table.to_json(), indent=1) + "\n")
    os.replace(partial, path)
    return path


def load_optimum(split: str = "test", path: Path | None = None) -> OptimumTable:
    """The stored optimum of ``split`` (or the table at ``path``).

    Raises
    ------
    FileNotFoundError
        If no optimum of that split is stored; ``mybot optimum --split SPLIT`` computes one.
    """
    if path is None:
        split_seeds(split, 1)  # an unknown split: a clear error naming the splits
        path = stored_optimum_path(split)
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(
            f"no stored optimum at {path}; compute it with `mybot optimum --split {split}`"
        )
    return OptimumTable.from_json(json.loads(path.read_text()))


def kept_optimum(
    out: Path,
    split: str,
    count: int,
    workers: int,
    source: Path | None = None,
) -> OptimumTable:
    """The optimum of the first ``count`` tasks of ``split``, kept in ``out`` as
    ``optimum-SPLIT.json``: copied there from ``source`` or, without one, planned once
    (:func:`compute_optimum` on ``workers`` processes), so that a rerun of a command with the
    same ``out`` plans nothing.

    Raises
    ------
    ValueError
        If the kept table holds another split's tasks, or fewer than ``count``.
    """
    path = Path(out) / f"optimum-{split}.json"
    if not path.is_file():
        path.parent.mkdir(parents=True, exist_ok=True)
        if source is not None:
            shutil.copyfile(source, path)
        else:
            write_optimum(compute_optimum(split, count, workers), path)
    table = load_optimum(split, path)
    if table.split != split:
        raise ValueError(
            f"{path} holds the optimum of the {table.split} split, not of {split}: give the "
            f"{split} split's table, or remove the file to plan it"
        )
    if len(table.tasks) < count:
        raise ValueError(
            f"{path} holds {len(table.tasks)} {split} tasks, fewer than --{split}-tasks {count}: "
            "ask for fewer, or remove the file to plan it again"
        )
    return replace(table, tasks=table.tasks[:count])
