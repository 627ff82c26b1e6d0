"""Expert demonstrations: roll the DDP expert out and write each episode as it finishes.

:func:`collect_demonstrations` writes with the lead's :class:`agents.demonstrations.
DemonstrationWriter` (one atomic npz per episode, with the DDP status of the expert's nominal
plan), so an interrupted collection keeps every finished episode. Episode k of a set
(k = 0, 1, ...) is always the one reset with seed ``seed + k``: a second call on the same
directory appends, continuing the seeds after the episodes already there.
"""

from __future__ import annotations

import json
from datetime import UTC, datetime
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from tqdm.auto import tqdm

import mybot_env  # noqa: F401  (registers the ids)
from mybot.agents.demonstrations import (
    EPISODE_ARRAYS,
    DemonstrationWriter,
    Episode,
    iter_episodes,
    read_metadata,
)
from mybot.agents.expert import DDPExpert, ExpertMode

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
) -> Path:
    """Roll out the DDP expert for ``episodes`` episodes and write them to ``directory``.

    Parameters
    ----------
    env_id : str
        A MyBot env id, e.g. ``"mybot_env:MyBotArm-v0"`` or ``"mybot_env:MyBotArmReach-v0"``.
    episodes : int
        Episodes to add (>= 1).
    directory : path
        The demonstration set (:mod:`agents.demonstrations` format). If it already holds one,
        its env id, env kwargs, first seed and expert settings must match, and the new
        episodes continue its seeds.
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
        ``options``).

    Returns
    -------
    Path
        ``directory``.

    Raises
    ------
    ValueError
        For ``episodes < 1``, or a directory whose set does not match these settings.
    KeyboardInterrupt
        Re-raised after closing the bar and the env; the finished episodes stay on disk, the
        one in progress is dropped.

    Notes
    -----
    The metadata (written when the set is created, checked on appends) holds ``env_id``,
    ``env_kwargs``, ``seed`` (the first), ``expert`` (:meth:`DDPExpert.settings`),
    ``versions`` (:func:`package_versions`) and ``created`` (UTC, ISO 8601).
    """
    if not (isinstance(episodes, int | np.integer) and episodes >= 1):
        raise ValueError(f"episodes must be a positive integer, got {episodes!r}")
    directory = Path(directory)
    env_kwargs = dict(env_kwargs or {})
    env = gym.make(env_id, **env_kwargs)
    expert = None
    try:
        expert = DDPExpert(env, mode=expert_mode, **(expert_kwargs or {}))
        metadata = {
            "env_id": env_id,
            "env_kwargs": env_kwargs,
            "seed": int(seed),
            "seed_rule": "episode k of the set is reset with seed + k",
            "expert": json.loads(json.dumps(expert.settings())),  # as read back
            "versions": package_versions(),
            "created": datetime.now(UTC).isoformat(timespec="seconds"),
        }
        first = _check_existing(directory, metadata)
        writer = DemonstrationWriter(directory, metadata)
        _roll_out(env, expert, writer, range(first, first + episodes), progress)
    finally:
        if expert is not None:
            expert.close()
        env.close()
    return directory


def _check_existing(directory: Path, metadata: dict[str, Any]) -> int:
    """The seed of the next episode; raises ValueError if the set there does not match."""
    if not (directory / "metadata.json").exists():
        return metadata["seed"]
    existing = read_metadata(directory)
    for key in ("seed", "expert"):
        if existing.get(key) != metadata[key]:
            raise ValueError(
                f"{directory} holds demonstrations with {key}={existing.get(key)!r}, not "
                f"{metadata[key]!r}: pass the same settings to append, or use another directory"
            )
    seeds = [episode.seed for episode in iter_episodes(directory)]
    expected = list(range(metadata["seed"], metadata["seed"] + len(seeds)))
    if seeds != expected:
        raise ValueError(
            f"{directory} holds episodes with seeds {seeds}, not seed + k = {expected}: "
            "it was not written by collect_demonstrations; use another directory"
        )
    return metadata["seed"] + len(seeds)


def _roll_out(
    env: gym.Env, expert: DDPExpert, writer: DemonstrationWriter, seeds: range, progress: bool
) -> None:
    with tqdm(total=len(seeds), desc=f"demos {writer.directory.name}", disable=not progress) as bar:
        for seed in seeds:
            episode = _episode(env, expert, seed)
            writer.write(episode)
            bar.set_postfix(cost=f"{episode.cost:.4g}")
            bar.update()


def _episode(env: gym.Env, expert: DDPExpert, seed: int) -> Episode:
    observation, _ = env.reset(seed=seed)
    first_observation = observation
    columns: dict[str, list] = {name: [] for name in EPISODE_ARRAYS}
    done, episode_start = False, True
    while not done:
        action, _ = expert.predict(observation, episode_start=np.array([episode_start]))
        next_observation, reward, terminated, truncated, _ = env.step(action)
        transition = {
            "observations": observation,
            "actions": action,
            "rewards": reward,
            "next_observations": next_observation,
            "terminated": terminated,
            "truncated": truncated,
        }
        for name, values in columns.items():
            values.append(transition[name])
        observation, episode_start, done = next_observation, False, terminated or truncated
    arrays = {name: np.array(values) for name, values in columns.items()}
    status = expert.nominal_plan(first_observation).status  # cached: no second solve
    return Episode(
        **arrays, seed=seed, cost=-float(arrays["rewards"].sum()), solver_status=str(status)
    )
