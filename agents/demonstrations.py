"""Demonstration data: expert transitions on disk, written episode by episode.

Format (version 1)
------------------
A demonstration set is a directory::

    DIR/metadata.json        {"format": "mybot-demonstrations", "version": 1, "env_id": ...,
                              "env_kwargs": {...}, "expert": {...}, "versions": {...}, ...}
    DIR/episode_00000.npz    one file per finished episode, written atomically
    DIR/episode_00001.npz    ...

Each episode file holds, for its T transitions (T = N for a complete episode):

==================  ============  ========  ==================================================
array               shape         dtype     meaning
==================  ============  ========  ==================================================
observations        (T, obs_dim)  float64   observation before each action
actions             (T, 7)        float64   env actions in [-1, 1] (torque rate / scale)
rewards             (T,)          float64   env rewards (minus eq. (7) stage costs)
next_observations   (T, obs_dim)  float64   observation after each action
terminated          (T,)          bool      env's ``terminated`` flag
truncated           (T,)          bool      env's ``truncated`` flag
seed                ()            int64     the ``reset(seed=...)`` of the episode
cost                ()            float64   the episode's J of eq. (7) (= minus its return)
solver_status       ()            str       optional: the DDP status of the expert's nominal
                                            plan (e.g. ``"converged_gradient"``)
==================  ============  ========  ==================================================

Because every episode is its own file, replaced atomically (written to a temporary name, then
renamed), a collection that is interrupted keeps every finished episode and never leaves a
half-written one. Files are read with ``allow_pickle=False``: a data file never executes code.

:func:`load_demonstrations` also reads a Minari dataset written by the demonstrations study
with ``--format minari`` (see :mod:`agents.minari_dataset`) into the same :class:`Demonstrations`.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mybot.agents.atomic_files import atomic_file

FORMAT_NAME = "mybot-demonstrations"
FORMAT_VERSION = 1
METADATA_FILE = "metadata.json"
EPISODE_PATTERN = "episode_*.npz"

EPISODE_ARRAYS: dict[str, tuple[int, type]] = {
    "observations": (2, np.floating),
    "actions": (2, np.floating),
    "rewards": (1, np.floating),
    "next_observations": (2, np.floating),
    "terminated": (1, np.bool_),
    "truncated": (1, np.bool_),
}
"""Per-transition arrays of an episode file: their number of dimensions and dtype kind."""


class DemonstrationFormatError(ValueError):
    """A demonstration directory or file does not follow the documented format."""


@dataclass(frozen=True)
class Episode:
    """One episode of transitions (see the module docstring for the arrays)."""

    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    next_observations: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    seed: int
    cost: float
    solver_status: str | None = None
    """The DDP status of the expert's nominal plan for this episode; None where unrecorded."""

    def __len__(self) -> int:
        return len(self.actions)


@dataclass(frozen=True)
class Demonstrations:
    """All episodes of a demonstration set, concatenated, with its metadata.

    ``episode_starts`` (M,) marks the first transition of each episode; ``episode_costs`` (E,)
    and ``episode_seeds`` (E,) are per episode.
    """

    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    next_observations: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    episode_starts: np.ndarray
    episode_costs: np.ndarray
    episode_seeds: np.ndarray
    metadata: dict[str, Any]

    def __len__(self) -> int:
        return len(self.actions)

    @property
    def episodes(self) -> int:
        return len(self.episode_costs)


class DemonstrationWriter:
    """Writes a demonstration set to ``directory``, one atomic file per episode.

    Parameters
    ----------
    directory:
        Created if missing. If it already holds a set, its metadata must match ``metadata``'s
        ``env_id`` and ``env_kwargs`` and new episodes are appended after the existing ones.
    metadata:
        JSON-serializable description: at least ``env_id`` and ``env_kwargs``.
    """

    def __init__(self, directory: Path, metadata: dict[str, Any]) -> None:
        for key in ("env_id", "env_kwargs"):
            if key not in metadata:
                raise ValueError(
                    f"demonstration metadata needs {key!r}, got keys {sorted(metadata)}"
                )
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        metadata = {"format": FORMAT_NAME, "version": FORMAT_VERSION, **metadata}
        metadata_path = self.directory / METADATA_FILE
        if metadata_path.exists():
            existing = read_metadata(self.directory)
            for key in ("env_id", "env_kwargs"):
                if existing[key] != json.loads(json.dumps(metadata[key])):
                    raise DemonstrationFormatError(
                        f"{self.directory} already holds demonstrations with {key}="
                        f"{existing[key]!r}, not {metadata[key]!r}: use another directory"
                    )
        else:
            with atomic_file(metadata_path) as file:
                file.write(json.dumps(metadata, indent=2).encode())
        files = episode_files(self.directory)
        self.count = episode_index(files[-1]) + 1 if files else 0

    def write(self, episode: Episode, index: int | None = None) -> Path:
        """Validate and write one episode as episode number ``index`` (default: after the
        last one; an existing file of that number is replaced); returns its file."""
        index = self.count if index is None else index
        arrays = {name: np.asarray(getattr(episode, name)) for name in EPISODE_ARRAYS}
        validate_episode_arrays(arrays, f"episode {index}")
        path = self.directory / episode_file_name(index)
        scalars = {"seed": np.int64(episode.seed), "cost": np.float64(episode.cost)}
        if episode.solver_status is not None:
            scalars["solver_status"] = np.str_(episode.solver_status)
        with atomic_file(path) as file:
            np.savez(file, **arrays, **scalars)
        self.count = max(self.count, index + 1)
        return path


def episode_file_name(index: int) -> str:
    """The file of episode number ``index`` of a set."""
    return f"episode_{index:05d}.npz"


def episode_index(path: Path) -> int:
    """The episode number in an episode file's name (``episode_00012.npz`` -> 12)."""
    return int(Path(path).stem.removeprefix("episode_"))


def episode_files(directory: Path) -> list[Path]:
    """The episode files of a set, in the order of their numbers."""
    return sorted(Path(directory).glob(EPISODE_PATTERN), key=episode_index)


def read_metadata(directory: Path) -> dict[str, Any]:
    """Read and check ``metadata.json``; raises :class:`DemonstrationFormatError`."""
    path = Path(directory) / METADATA_FILE
    if not path.is_file():
        raise DemonstrationFormatError(
            f"{directory} is not a demonstration set: {METADATA_FILE} is missing "
            "(create one with `python -m mybot.experiments.studies.demonstrations --out DIR`)"
        )
    try:
        metadata = json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise DemonstrationFormatError(f"{path} is not valid JSON: {error}") from error
    if not isinstance(metadata, dict) or metadata.get("format") != FORMAT_NAME:
        raise DemonstrationFormatError(f"{path} does not describe a {FORMAT_NAME} set")
    if metadata.get("version") != FORMAT_VERSION:
        raise DemonstrationFormatError(
            f"{path} has format version {metadata.get('version')!r}; this package reads "
            f"version {FORMAT_VERSION}"
        )
    return metadata


def iter_episodes(directory: Path) -> Iterator[Episode]:
    """Read the episodes of a set one by one, validating each."""
    for path in episode_files(directory):
        try:
            with np.load(path, allow_pickle=False) as data:
                contents = {name: data[name] for name in data.files}
        except (OSError, ValueError) as error:
            raise DemonstrationFormatError(f"{path} is not a readable npz file: {error}") from error
        missing = {*EPISODE_ARRAYS, "seed", "cost"} - contents.keys()
        if missing:
            raise DemonstrationFormatError(f"{path} lacks the arrays {sorted(missing)}")
        validate_episode_arrays(contents, str(path))
        yield Episode(
            **{name: contents[name] for name in EPISODE_ARRAYS},
            seed=int(contents["seed"]),
            cost=float(contents["cost"]),
            solver_status=str(contents["solver_status"]) if "solver_status" in contents else None,
        )


def load_demonstrations(directory: Path) -> Demonstrations:
    """Load a whole set: a directory of this format, or a Minari dataset directory.

    A Minari dataset (``ROOT/<dataset id>``, holding ``data/``, as the demonstrations study
    with ``--format minari --out ROOT`` writes it) is read by :func:`agents.minari_dataset.
    load_minari_demonstrations`, which needs the ``minari`` extra. Raises
    :class:`DemonstrationFormatError` on any format problem.
    """
    from mybot.agents import minari_dataset  # imports minari itself only when it reads one

    if minari_dataset.is_minari_dataset(directory):
        return minari_dataset.load_minari_demonstrations(directory)
    metadata = read_metadata(directory)
    episodes = list(iter_episodes(directory))
    if not episodes:
        raise DemonstrationFormatError(f"{directory} holds no episode files ({EPISODE_PATTERN})")
    return concatenate_episodes(episodes, metadata, str(directory))


def concatenate_episodes(
    episodes: list[Episode], metadata: dict[str, Any], where: str
) -> Demonstrations:
    """Join episodes (in order) into one :class:`Demonstrations`; ``where`` names the source."""
    if not episodes:
        raise DemonstrationFormatError(f"{where} holds no episodes")
    dims = {e.observations.shape[1] for e in episodes}
    if len(dims) != 1:
        raise DemonstrationFormatError(f"{where}: episodes disagree on obs_dim: {sorted(dims)}")
    starts = np.concatenate([np.arange(len(e)) == 0 for e in episodes])
    return Demonstrations(
        **{name: np.concatenate([getattr(e, name) for e in episodes]) for name in EPISODE_ARRAYS},
        episode_starts=starts,
        episode_costs=np.array([e.cost for e in episodes]),
        episode_seeds=np.array([e.seed for e in episodes], dtype=np.int64),
        metadata=metadata,
    )


def validate_episode_arrays(arrays: dict[str, np.ndarray], where: str) -> None:
    """Check the per-transition arrays of one episode (:data:`EPISODE_ARRAYS`)."""
    length = len(arrays["actions"])
    if length == 0:
        raise DemonstrationFormatError(f"{where}: an episode needs at least one transition")
    for name, (ndim, kind) in EPISODE_ARRAYS.items():
        array = arrays[name]
        if array.ndim != ndim or len(array) != length:
            raise DemonstrationFormatError(
                f"{where}: {name} has shape {array.shape}, expected {ndim} dimensions with "
                f"{length} rows (one per transition)"
            )
        if not np.issubdtype(array.dtype, kind):
            raise DemonstrationFormatError(f"{where}: {name} has dtype {array.dtype}")
        if kind is np.floating and not np.all(np.isfinite(array)):
            raise DemonstrationFormatError(f"{where}: {name} contains NaN or inf")
    if arrays["observations"].shape != arrays["next_observations"].shape:
        raise DemonstrationFormatError(
            f"{where}: observations and next_observations differ in shape"
        )
