"""What a training run leaves on disk: the layout, its run record and its checkpoints.

It is also the one format of every learned policy the project ships, whether ``mybot train``
wrote it or another learner (:func:`mybot.agents.learning.policy.save_policy`): a policy
directory holds ``model.zip`` and ``run.json``, and ``vecnormalize.pkl`` for a policy on
normalized observations (a residual policy normalizes inside and has none).

::

    OUT/run.json              the RunRecord: env, settings, hyperparameters, warm start, status,
                              costs, built_by (command, commit, seeds, versions)
    OUT/model.zip             the final agent (SB3's zip: parameters + hyperparameters)
    OUT/vecnormalize.pkl      its VecNormalize statistics (when normalize is on)
    OUT/checkpoint/           the latest checkpoint: model.zip, vecnormalize.pkl,
                              replay_buffer.pkl (SAC/TD3), checkpoint.json (its step count)
    OUT/tb/                   TensorBoard logs (ALGO_1/ ...; rollout/, train/, eval/)
    OUT/eval/evaluations.npz  periodic deterministic evaluations (EvalCallback)

The ``.pkl`` files (and the zips' pickled parts) are SB3's own pickle format: loading one can
execute code, so only load files you trust (your own runs).
"""

from __future__ import annotations

import json
import os
import re
import shlex
import shutil
import subprocess
import sys
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, Literal

from stable_baselines3.common.base_class import BaseAlgorithm

RUN_FILE = "run.json"
MODEL_FILE = "model.zip"
VECNORMALIZE_FILE = "vecnormalize.pkl"
REPLAY_BUFFER_FILE = "replay_buffer.pkl"
CHECKPOINT_DIR = "checkpoint"
CHECKPOINT_FILE = "checkpoint.json"
TENSORBOARD_DIR = "tb"
EVALUATION_DIR = "eval"

POLICY_LAYOUT = (
    f"a policy directory holds {MODEL_FILE} (an SB3 model), {RUN_FILE} (its run record) and, "
    f"for a policy on normalized observations, {VECNORMALIZE_FILE}"
)
"""What a policy directory must hold, for error messages."""

Status = Literal["warm start", "training", "interrupted", "finished"]


@dataclass
class RunRecord:
    """The content of ``OUT/run.json``: what was asked for and how far the run got.

    The settings fields are those of :class:`~mybot.agents.training.trainer.TrainingConfig`
    (paths as strings); ``hyperparameters`` is the flat entry the run was built from. ``status``
    moves from "warm start" to "training" to "finished" ("interrupted" after Ctrl-C).
    ``behaviour_cloning`` and ``replay_seeding`` hold the warm start's results,
    ``costs`` the mean deterministic episode J after the warm start ("warm_start") and at the
    end ("final"), ``wall_time_s`` the seconds spent in training calls (summed over resumes),
    ``env_kwargs`` the ``gym.make(env_id, **env_kwargs)`` keywords the policy acts with,
    ``init`` the policy directory the run started from (``--init``), ``built_by`` what built it
    (:func:`built_by`).
    """

    algo: str
    env_id: str
    seed: int
    total_timesteps: int
    warm_start: str
    demos: str | None
    config_file: str | None
    hyperparameters: dict[str, Any]
    checkpoint_freq: int
    eval_freq: int
    eval_episodes: int
    versions: dict[str, str]
    status: Status = "warm start"
    num_timesteps: int = 0
    costs: dict[str, float] = field(default_factory=dict)
    behaviour_cloning: dict[str, Any] | None = None
    replay_seeding: dict[str, Any] | None = None
    wall_time_s: float = 0.0
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    init: str | None = None
    built_by: dict[str, Any] = field(default_factory=dict)

    def write(self, out: Path) -> None:
        """Write ``OUT/run.json`` atomically."""
        write_json(Path(out) / RUN_FILE, asdict(self))

    @classmethod
    def read(cls, out: Path) -> RunRecord:
        """The record of the run in ``out``.

        Raises
        ------
        ValueError
            If ``out`` holds no run.json, or one that is not a run record.
        """
        path = Path(out) / RUN_FILE
        if not path.is_file():
            raise ValueError(
                f"{out} holds no training run or policy ({RUN_FILE} is missing; {POLICY_LAYOUT})"
            )
        try:
            content = json.loads(path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as error:
            raise ValueError(f"{path} is not valid JSON ({POLICY_LAYOUT}): {error}") from error
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(content) - names) if isinstance(content, dict) else []
        if not isinstance(content, dict) or unknown:
            raise ValueError(
                f"{path} is not a run record of this version (unexpected keys {unknown}; "
                f"{POLICY_LAYOUT})"
            )
        try:
            return cls(**content)
        except TypeError as error:
            raise ValueError(
                f"{path} is not a complete run record ({POLICY_LAYOUT}): {error}"
            ) from error


def save_checkpoint(model: BaseAlgorithm, directory: Path) -> None:
    """Write model, VecNormalize statistics and replay buffer to ``directory``, atomically.

    The files go to ``directory.tmp`` first, which then replaces ``directory`` (the previous
    checkpoint stays readable as ``directory.old`` until the swap is done).
    """
    directory = Path(directory)
    staging = directory.with_name(directory.name + ".tmp")
    previous = directory.with_name(directory.name + ".old")
    shutil.rmtree(staging, ignore_errors=True)
    staging.mkdir(parents=True)
    model.save(staging / MODEL_FILE)
    if getattr(model, "replay_buffer", None) is not None:
        model.save_replay_buffer(staging / REPLAY_BUFFER_FILE)
    vec_normalize = model.get_vec_normalize_env()
    if vec_normalize is not None:
        vec_normalize.save(str(staging / VECNORMALIZE_FILE))
    write_json(staging / CHECKPOINT_FILE, {"num_timesteps": model.num_timesteps})
    shutil.rmtree(previous, ignore_errors=True)
    if directory.exists():
        os.replace(directory, previous)
    os.replace(staging, directory)
    shutil.rmtree(previous, ignore_errors=True)


def latest_checkpoint(out: Path) -> Path:
    """The latest complete checkpoint (``checkpoint``, or ``checkpoint.old`` mid-swap)."""
    for name in (CHECKPOINT_DIR, CHECKPOINT_DIR + ".old"):
        if (Path(out) / name / CHECKPOINT_FILE).is_file():
            return Path(out) / name
    raise ValueError(
        f"{out} has no checkpoint to resume from ({CHECKPOINT_DIR}/{CHECKPOINT_FILE} is "
        "missing; the run stopped before its warm start ended): delete it, or choose another "
        "--out, and start the run again"
    )


def write_json(path: Path, content: dict[str, Any]) -> None:
    """Write ``content`` to ``path`` through a temporary file, so a reader never sees half."""
    staging = path.with_name(path.name + ".tmp")
    staging.write_text(json.dumps(content, indent=2, default=str) + "\n")
    os.replace(staging, path)


def built_by(
    command: str | None = None, seeds: list[int] | None = None, **details: Any
) -> dict[str, Any]:
    """A run record's ``built_by``: ``command`` (this process's command line when None),
    ``commit`` (the project's git commit, None outside a checkout), ``seeds``, ``versions``
    (installed packages) and any ``details`` (how the policy was built), every absolute path
    in them made portable (:func:`portable`)."""
    from mybot.agents.collection import package_versions

    return portable(
        {
            "command": command if command is not None else shlex.join(_command_line()),
            "commit": details.pop("commit", None) or git_commit(),
            "seeds": list(seeds or []),
            "versions": details.pop("versions", None) or package_versions(),
            **details,
        }
    )


def git_commit() -> str | None:
    """The commit of the git checkout this package runs from, or None (an installed copy)."""
    try:
        result = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=Path(__file__).resolve().parent,
            capture_output=True,
            text=True,
            check=True,
        )
    except (OSError, subprocess.CalledProcessError):
        return None
    return result.stdout.strip() or None


_ABSOLUTE = re.compile(r"(?<![\w.~:/])/[^\s:'\"]+")


def portable(value: Any, root: Path | None = None) -> Any:
    """``value`` (JSON-like) with every absolute path in its strings replaced: by the path
    relative to ``root`` (the working directory) when inside it, else by its last component
    (the run's name), so a record names no path of one machine."""
    root = (root or Path.cwd()).resolve()
    if isinstance(value, dict):
        return {key: portable(item, root) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [portable(item, root) for item in value]
    if not isinstance(value, str):
        return value

    def relative(match: re.Match[str]) -> str:
        path = Path(match.group(0))
        return path.relative_to(root).as_posix() if path.is_relative_to(root) else path.name

    return _ABSOLUTE.sub(relative, value)


def _command_line() -> list[str]:
    """``sys.argv`` with the program named by its file name (``mybot``, ``pytest``)."""
    return [Path(sys.argv[0]).name, *sys.argv[1:]] if sys.argv and sys.argv[0] else []
