"""Expert demonstrations: roll the DDP expert out and write each episode as it finishes.

:func:`collect_demonstrations` writes with the lead's :class:`agents.demonstrations.
DemonstrationWriter` (one atomic npz per episode, with the DDP status of the expert's nominal
plan). Episode k of a set (k = 0, 1, ...) is always the one reset with seed ``seed + k`` and
lives in ``episode_k.npz``, whichever worker rolled it out: the episodes are independent work
units (:mod:`mybot.agents.parallel`, shards of a few episodes each) that come back to this
process, which writes them. A second call on the same directory skips the episodes already
there, so an interrupted collection resumes, and a larger ``episodes`` extends the set.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from datetime import UTC, datetime
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import mybot_env  # noqa: F401  (registers the ids)
from mybot.agents.demonstrations import (
    METADATA_FILE,
    DemonstrationWriter,
    Episode,
    episode_files,
    episode_index,
    read_metadata,
)
from mybot.agents.expert import DDPExpert, ExpertMode
from mybot.agents.learning.rollout import rollout
from mybot.agents.parallel import IN_FLIGHT_PER_SLOT, Backend, as_backend, run_units
from mybot.planning.analytic_derivatives import AnalyticRK4Provider

MAX_EPISODES_PER_UNIT = 8
"""The most episodes one work unit rolls out (it builds the env and the expert once)."""

VERSIONED_PACKAGES: tuple[str, ...] = (
    "mybot-arm",
    "mujoco",
    "gymnasium",
    "numpy",
    "stable-baselines3",
)
"""Distributions whose versions the metadata records (those installed)."""


def package_versions() -> dict[str, str]:
    """Installed versions of :data:`VERSIONED_PACKAGES` (missing ones are left out)."""
    versions = {}
    for name in VERSIONED_PACKAGES:
        try:
            versions[name] = version(name)
        except PackageNotFoundError:
            continue
    return versions


def collect_demonstrations(
    env_id: str,
    episodes: int,
    directory: Path | str,
    seed: int = 0,
    env_kwargs: dict[str, Any] | None = None,
    expert_mode: ExpertMode = "closed_loop",
    progress: bool = True,
    expert_kwargs: dict[str, Any] | None = None,
    backend: Backend | int | None = 1,
) -> Path:
    """Roll out the DDP expert until ``directory`` holds episodes 0 .. ``episodes`` - 1.

    Parameters
    ----------
    env_id : str
        A MyBot env id, e.g. ``"mybot_env:MyBotArm-v0"`` or ``"mybot_env:MyBotArmReach-v0"``.
    episodes : int
        Episodes of the set (>= 1); those already in ``directory`` are skipped.
    directory : path
        The demonstration set (:mod:`agents.demonstrations` format). If it already holds one,
        its env id, env kwargs, first seed and expert settings must match.
    seed : int
        Seed of the set's first episode; episode k is reset with ``seed + k``.
    env_kwargs : dict, optional
        Keywords of ``gym.make`` (JSON-serializable: they go into the metadata).
    expert_mode : {"closed_loop", "open_loop", "mpc"}
        :class:`DDPExpert` mode.
    progress : bool
        Show a tqdm progress bar.
    expert_kwargs : dict, optional
        Further :class:`DDPExpert` keywords (``replan_every``, ``mpc_iterations``,
        ``options``; not ``provider``).
    backend : Backend or int
        Where the episodes are rolled out (:mod:`mybot.agents.parallel`): a backend, or a
        number of local processes (default 1: this process, one episode per unit).

    Returns
    -------
    Path
        ``directory``.

    Raises
    ------
    ValueError
        For ``episodes < 1``, a ``provider`` in ``expert_kwargs``, or a directory whose set does
        not match these settings.
    KeyboardInterrupt
        Re-raised after stopping the workers; the finished episodes stay on disk, those in
        progress are dropped, and the same call later rolls out only the missing ones.

    Notes
    -----
    The metadata (written when the set is created, checked on later calls) holds ``env_id``,
    ``env_kwargs``, ``seed`` (the first), ``expert`` (:meth:`DDPExpert.settings`),
    ``versions`` (:func:`package_versions`) and ``created`` (UTC, ISO 8601). The episodes do
    not depend on the backend, the number of workers or how the episodes are sharded.
    """
    if not (isinstance(episodes, int | np.integer) and episodes >= 1):
        raise ValueError(f"episodes must be a positive integer, got {episodes!r}")
    directory = Path(directory)
    env_kwargs = dict(env_kwargs or {})
    expert_kwargs = dict(expert_kwargs or {})
    if "provider" in expert_kwargs:
        raise ValueError("expert_kwargs may not hold a provider: each work unit makes its own")
    expert = DDPExpert(env_id, mode=expert_mode, env_kwargs=env_kwargs, **expert_kwargs)
    settings = json.loads(json.dumps(expert.settings()))  # as read back
    expert.close()
    metadata = {
        "env_id": env_id,
        "env_kwargs": env_kwargs,
        "seed": int(seed),
        "seed_rule": "episode k of the set is reset with seed + k",
        "expert": settings,
        "versions": package_versions(),
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
    }
    finished = _check_existing(directory, metadata)
    writer = DemonstrationWriter(directory, metadata)
    todo = [k for k in range(episodes) if k not in finished]
    backend = as_backend(backend)
    with backend:
        size = _episodes_per_unit(len(todo), backend.slots)
        threads = None if backend.slots == 1 else 1  # one core per unit where units share
        shards = [
            Shard(
                env_id,
                env_kwargs,
                expert_mode,
                expert_kwargs,
                int(seed),
                todo[i : i + size],
                threads,
            )
            for i in range(0, len(todo), size)
        ]

        def write(_: int, rolled_out: list[Episode]) -> None:
            for episode in rolled_out:
                writer.write(episode, index=episode.seed - int(seed))

        run_units(
            roll_out_shard,
            shards,
            write,
            backend,
            progress=progress,
            description=f"demos {directory.name} ({size} per unit)",
        )
    return directory


@dataclass(frozen=True)
class Shard:
    """Episodes ``indices`` of a set (reset with ``seed + k``): one work unit. ``threads``:
    those of the expert's derivative provider (None: one per core of the worker)."""

    env_id: str
    env_kwargs: dict[str, Any]
    expert_mode: ExpertMode
    expert_kwargs: dict[str, Any]
    seed: int
    indices: list[int]
    threads: int | None = None


def roll_out_shard(shard: Shard) -> list[Episode]:
    """The expert's episodes of ``shard``, each from its own reset seed (run in a worker).
    The threads split the derivatives by time step, so the episodes do not depend on them."""
    env = gym.make(shard.env_id, **shard.env_kwargs)
    provider = AnalyticRK4Provider(env.unwrapped.model, threads=shard.threads)
    expert = None
    try:
        expert = DDPExpert(env, mode=shard.expert_mode, provider=provider, **shard.expert_kwargs)
        return [_episode(env, expert, shard.seed + k) for k in shard.indices]
    finally:
        provider.close()
        env.close()


def _episodes_per_unit(episodes: int, slots: int) -> int:
    """One episode per unit in this process (an interruption loses at most the current one);
    otherwise about :data:`IN_FLIGHT_PER_SLOT` units per slot, at most
    :data:`MAX_EPISODES_PER_UNIT` episodes each."""
    if slots == 1:
        return 1
    per_unit = math.ceil(episodes / (2 * IN_FLIGHT_PER_SLOT * slots))
    return max(1, min(MAX_EPISODES_PER_UNIT, per_unit))


def _check_existing(directory: Path, metadata: dict[str, Any]) -> set[int]:
    """The numbers of the episodes already there; raises ValueError if the set does not
    match."""
    if not (directory / METADATA_FILE).exists():
        return set()
    existing = read_metadata(directory)
    for key in ("seed", "expert"):
        if existing.get(key) != metadata[key]:
            raise ValueError(
                f"{directory} holds demonstrations with {key}={existing.get(key)!r}, not "
                f"{metadata[key]!r}: pass the same settings to resume or extend it, or use "
                "another directory"
            )
    return {episode_index(path) for path in episode_files(directory)}


def _episode(env: gym.Env, expert: DDPExpert, seed: int) -> Episode:
    """The expert's episode from reset ``seed`` (a :func:`~mybot.agents.learning.rollout.
    rollout`) as transitions, with the DDP status of its nominal plan."""
    played = rollout(env, seed, expert)
    terminated, truncated = np.zeros((2, played.steps), dtype=bool)
    terminated[-1], truncated[-1] = played.terminated, played.truncated
    status = expert.nominal_plan(played.observations[0]).status  # cached: no second solve
    return Episode(
        observations=played.visited,
        actions=played.actions,
        rewards=played.rewards,
        next_observations=played.observations[1:],
        terminated=terminated,
        truncated=truncated,
        seed=seed,
        cost=-float(played.rewards.sum()),
        solver_status=str(status),
    )
