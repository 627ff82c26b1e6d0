"""The from-scratch baseline of fine-tuning: an SB3 run on the reach family, scored as it learns.

:func:`scratch_learning_curve` trains one ``mybot train`` run without warm start in chunks of
``every`` env steps (each chunk resumes the run from its checkpoint) and after each chunk scores
the run's policy on the first validation reaches against their DDP optimum
(:func:`~mybot.agents.benchmark.benchmark_policy`), the score a fine-tuning run keeps per
iteration. The curve is written to ``OUT/curve.json`` after every chunk, so an interrupted run
resumes from the last scored chunk with nothing lost. The hyperparameters are a from-scratch
setting (by default RL Zoo's PPO for Reacher-v2,
``experiments/configs/ppo-reach-scratch.yml``), never the small-step settings that keep a warm
start.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from importlib.resources import files
from pathlib import Path
from typing import Any

from mybot.agents.benchmark import benchmark_policy
from mybot.agents.optimum import OptimumTable
from mybot.agents.policies import RunPolicy
from mybot.agents.task_splits import TASK_FAMILY_ENV_ID

SCRATCH_CONFIG = Path(str(files("mybot.experiments") / "configs" / "ppo-reach-scratch.yml"))
"""RL Zoo's PPO hyperparameters for Reacher-v2 on the reference-residual reach env."""
RUN_FOLDER = "run"
CURVE_JSON = "curve.json"


def chunk_targets(timesteps: int, every: int) -> list[int]:
    """The env-step totals after which the run is scored: every ``every`` steps, and at
    ``timesteps``.

    Raises
    ------
    ValueError
        Unless 1 <= ``every`` <= ``timesteps``.
    """
    if not 1 <= every <= timesteps:
        raise ValueError(f"need 1 <= every <= timesteps, got every={every}, timesteps={timesteps}")
    targets = list(range(every, timesteps + 1, every))
    return targets if targets[-1] == timesteps else [*targets, timesteps]


def _read(out: Path, settings: dict[str, Any] | None = None) -> dict[str, Any]:
    """``OUT/curve.json`` (settings and history), or an empty history with ``settings``."""
    path = out / CURVE_JSON
    return json.loads(path.read_text()) if path.is_file() else {"settings": settings, "history": []}


def _write_curve(out: Path, history: list[dict[str, Any]], settings: dict[str, Any]) -> None:
    path = out / CURVE_JSON
    partial = path.with_suffix(".json.partial")
    partial.write_text(json.dumps({"settings": settings, "history": history}, indent=1) + "\n")
    os.replace(partial, path)  # atomic: a reader never sees half a curve


def scratch_learning_curve(
    out: Path,
    train: Callable[[list[str]], int],
    validation: OptimumTable,
    timesteps: int,
    every: int,
    algo: str = "ppo",
    config: Path = SCRATCH_CONFIG,
    seed: int = 0,
    workers: int = 1,
    progress: bool = True,
) -> list[dict[str, Any]]:
    """Train ``algo`` from scratch on the reach env to ``timesteps`` env steps, scoring it on
    the tasks of ``validation`` after every :func:`chunk_targets` total; returns the history,
    one entry (``env_steps``, ``mean_ratio``, ``median_ratio``, ``p90_ratio``, ``max_ratio``,
    ``success_rate``) per chunk.

    ``train`` runs ``mybot train`` on an argument list (the CLI's ``main``), with its progress
    bar over each chunk unless ``progress`` is false. Chunks already in
    ``OUT/curve.json`` are kept; a run interrupted inside a chunk resumes from its checkpoint.

    Raises
    ------
    ValueError
        For bad chunk sizes, or a curve in ``out`` made with other settings.
    KeyboardInterrupt
        If a chunk's training stops short of its target (exit code 130: it was interrupted
        and kept its checkpoint).
    """
    settings = {"algo": algo, "config": Path(config).name, "seed": seed, "every": every}
    targets = chunk_targets(timesteps, every)
    out.mkdir(parents=True, exist_ok=True)
    stored = _read(out, settings)
    history = stored["history"]
    if stored["settings"] != settings:
        raise ValueError(f"{out / CURVE_JSON} was made with other settings: choose another --out")
    run = out / RUN_FOLDER
    seeds = [task.seed for task in validation.tasks]
    for target in targets:
        if any(entry["env_steps"] == target for entry in history):
            continue
        arguments = ["train", "--algo", algo, "--env", TASK_FAMILY_ENV_ID, "--config", str(config),
                     "--warm-start", "none", "--timesteps", str(target), "--seed", str(seed),
                     "--out", str(run), "--eval-freq", "0"]  # fmt: skip
        if not progress:
            arguments.append("--no-progress")
        if (run / "run.json").is_file():
            arguments.append("--resume")
        code = train(arguments)
        if code != 0:
            raise KeyboardInterrupt(f"training to {target} env steps stopped with code {code}")
        policy = RunPolicy(run)
        result = benchmark_policy(
            policy, validation.split, len(seeds), policy.env_kwargs(), workers,
            optimum=validation, progress=False,
        )  # fmt: skip
        history.append({"env_steps": target, **result.summary()})
        _write_curve(out, history, settings)
        print(f"env steps {target:>8}: validation {result.line()}", flush=True)
    return history
