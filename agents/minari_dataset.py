"""Expert demonstrations as a local Minari dataset (Farama's format for offline RL data).

A Minari dataset lives at ``ROOT/<dataset id>/data`` (``main_data.hdf5`` and ``metadata.json``),
where ROOT is what Minari calls ``MINARI_DATASETS_PATH``. The demonstrations study with
``--format minari --out ROOT`` makes ``--out`` that root, so afterwards::

    MINARI_DATASETS_PATH=ROOT python -c "import minari; minari.load_dataset('mybot/reach/ddp-v0')"

opens it, and ``dataset.recover_environment()`` makes the env the episodes were collected on
(its Gymnasium spec, our kwargs included, is stored in the dataset).

Dataset ids
-----------
``mybot/paper/ddp-v0`` (``MyBotArm-v0``) and ``mybot/reach/ddp-v1`` (``MyBotArmReach-v1``;
``MyBotArmReach-v0``'s were ``-v0``) for the closed-loop expert; the open-loop and MPC experts
get ``ddp-open-loop-vN`` and ``ddp-mpc-vN`` instead (:func:`dataset_id_for`).

Contents
--------
Per episode, Minari's arrays: ``observations`` (T + 1, obs_dim), the observation before each
action and the last one after, ``actions`` (T, 7), ``rewards``, ``terminations``,
``truncations`` (T,), all as the npz episode holds them, and the episode metadata ``seed``,
``cost`` (J of eq. 7) and ``solver_status`` (the DDP status of the expert's nominal plan, where
recorded). The dataset metadata holds Minari's own keys (``env_spec``, ``algorithm_name``,
``requirements`` pinned to the collection's package versions, ...) and ``mybot``: the npz set's
metadata (``env_id``, ``env_kwargs``, ``seed``, ``expert`` with its ``mode``, ``versions``,
``created``).

Normalized scores
-----------------
Where the episodes' tasks have a known optimum, the dataset metadata holds Minari's
``ref_min_score``, the mean return of the reference replayed without optimization (eq. 9's
torque rates), and ``ref_max_score``, the mean return of the DDP optimum, over the dataset's
tasks (:func:`reference_scores`), so ``minari.get_normalized_score(dataset, returns)`` is 0 at
the reference and 1 at the optimum (the ratio of the means over these tasks, not the mean of
:mod:`mybot.agents.benchmark`'s per-task normalized scores, which are in percent). They are
known for the reach task family and the paper task with no keywords but the interface ones
(:data:`INTERFACE_KEYWORDS`): a task of a split with a stored optimum is read from that table
(:mod:`mybot.agents.optimum`), any other is replayed and planned as the tables were
(:func:`~mybot.agents.optimum.optimum_of_task`). Other env keywords (a horizon, reset noise, a
perturbed plant) change the task the optimum was planned for, so those datasets carry neither.

The npz set stays the durable store: the dataset is built from it (:func:`write_minari_dataset`)
into a hidden folder of ROOT and moved into place only when complete, so an interrupted build
leaves the previous dataset intact. Nothing here calls Minari's remote (download/upload) API.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np

import mybot_env  # noqa: F401  (registers the ids)
from mybot.agents.demonstrations import (
    EPISODE_ARRAYS,
    DemonstrationFormatError,
    Demonstrations,
    Episode,
    concatenate_episodes,
    iter_episodes,
    read_metadata,
    validate_episode_arrays,
)
from mybot.agents.optimum import TaskOptimum, load_optimum, optimum_of_task
from mybot.agents.parallel import Backend, run_units
from mybot.agents.task_splits import TASK_FAMILY_ENV_ID, split_of

if TYPE_CHECKING:
    from minari import MinariDataset

DATASETS_PATH_VARIABLE = "MINARI_DATASETS_PATH"
DATA_FOLDER = "data"
METADATA_KEY = "mybot"
"""Key of the dataset metadata that holds the npz set's metadata."""

DATASET_IDS: dict[str, tuple[str, int]] = {
    "MyBotArm-v0": ("mybot/paper/ddp", 0),
    "MyBotArmReach-v0": ("mybot/reach/ddp", 0),
    "MyBotArmReach-v1": ("mybot/reach/ddp", 1),
}
"""Env id (without the ``mybot_env:`` module prefix) to dataset id before mode and version, and
the dataset version its demonstrations start at (v1's reaches are new data: version 1)."""

SCORED_ENVS = ("MyBotArm-v0", TASK_FAMILY_ENV_ID)
"""Env ids (bare) whose tasks :func:`reference_scores` knows the optimum of."""
INTERFACE_KEYWORDS = frozenset({"reference_residual", "residual_scale"})
"""Env keywords that change how actions are expressed, not a task or its J."""


def dataset_id_for(
    env_id: str, expert_mode: str = "closed_loop", version: int | None = None
) -> str:
    """The documented dataset id of an env's expert demonstrations.

    ``"mybot_env:MyBotArmReach-v1"`` -> ``"mybot/reach/ddp-v1"`` (closed loop), or
    ``"mybot/reach/ddp-mpc-v1"`` for ``expert_mode="mpc"`` (``MyBotArmReach-v0``'s are
    ``-v0``); ``version`` overrides the env's. Raises ValueError for other envs.
    """
    name = env_id.split(":")[-1]
    if name not in DATASET_IDS:
        raise ValueError(
            f"no dataset id is defined for {env_id!r} (known: {sorted(DATASET_IDS)}): pass "
            "--dataset-id NAMESPACE/NAME-vN"
        )
    mode = "" if expert_mode == "closed_loop" else "-" + expert_mode.replace("_", "-")
    dataset, env_version = DATASET_IDS[name]
    return f"{dataset}{mode}-v{env_version if version is None else version}"


def check_dataset_id(dataset_id: str) -> str:
    """Return ``dataset_id`` if Minari accepts it (``NAMESPACE/NAME-vN``); else ValueError."""
    _import_minari()
    from minari.dataset.minari_dataset import parse_dataset_id

    try:
        parse_dataset_id(dataset_id)
    except ValueError as error:
        raise ValueError(f"{error} e.g. mybot/reach/ddp-v0") from error
    return dataset_id


def is_minari_dataset(path: Path | str) -> bool:
    """Whether ``path`` is a Minari dataset folder (holding ``DATASET/data/metadata.json``) or its
    ``data`` folder itself; only looks at files, imports nothing."""
    path = Path(path)
    return (path / DATA_FOLDER / "metadata.json").is_file() or (
        path.name == DATA_FOLDER and (path / "metadata.json").is_file()
    )


def write_minari_dataset(
    demonstrations: Path | str,
    root: Path | str,
    dataset_id: str,
    replace: bool = True,
    backend: Backend | int = 1,
) -> Path:
    """Build the Minari dataset ``dataset_id`` under ``root`` from an npz demonstration set.

    Parameters
    ----------
    demonstrations : path
        A set in the :mod:`agents.demonstrations` format, e.g. from :func:`agents.collection.
        collect_demonstrations`.
    root : path
        The Minari datasets root (``MINARI_DATASETS_PATH``); the dataset goes to
        ``root/dataset_id``.
    dataset_id : str
        ``NAMESPACE/NAME-vN``, e.g. from :func:`dataset_id_for`.
    replace : bool
        Replace an existing ``root/dataset_id`` (default: it is derived from the npz set);
        with False an existing one raises FileExistsError.
    backend : Backend or int
        Where the tasks without a stored optimum are planned for the reference scores
        (:func:`reference_scores`; :mod:`mybot.agents.parallel`).

    Returns
    -------
    Path
        ``root/dataset_id`` (absolute), the folder that :func:`load_minari_demonstrations` and
        ``minari`` read.

    Raises
    ------
    DemonstrationFormatError
        If the set is malformed, or an episode's next observations do not chain (Minari stores
        one observation sequence per episode).
    """
    minari = _import_minari()
    from minari.data_collector.episode_buffer import EpisodeBuffer

    check_dataset_id(dataset_id)
    root = Path(root).absolute()  # Minari resolves a relative data path twice
    target = root / dataset_id
    if target.exists() and not replace:
        raise FileExistsError(f"{target} exists: remove it or pass replace=True")
    metadata = read_metadata(demonstrations)
    episodes = list(iter_episodes(demonstrations))
    if not episodes:
        raise DemonstrationFormatError(f"{demonstrations} holds no episodes to convert")
    buffers = [
        EpisodeBuffer(
            id=k,
            seed=episode.seed,
            observations=_observation_sequence(episode, f"{demonstrations} episode {k}"),
            actions=episode.actions,
            rewards=episode.rewards,
            terminations=episode.terminated,
            truncations=episode.truncated,
            infos={},
        )
        for k, episode in enumerate(episodes)
    ]
    mode = metadata.get("expert", {}).get("mode", "unrecorded")
    seeds = [episode.seed for episode in episodes]
    scores = reference_scores(metadata["env_id"], metadata["env_kwargs"], seeds, backend)
    ref_min_score, ref_max_score = (None, None) if scores is None else scores
    env = gym.make(metadata["env_id"], **metadata["env_kwargs"])
    root.mkdir(parents=True, exist_ok=True)
    build = Path(tempfile.mkdtemp(prefix=".build-", dir=root))  # hidden: Minari skips it
    try:
        with datasets_path(build), warnings.catch_warnings():
            warnings.filterwarnings("ignore", "`(code_permalink|author_email|eval_env)`")
            dataset = minari.create_dataset_from_buffers(
                dataset_id,
                buffers,
                env=env,
                algorithm_name=f"DDPExpert ({mode})",
                author="mybot-arm",
                description=_description(metadata, mode),
                requirements=[f"{n}=={v}" for n, v in metadata.get("versions", {}).items()],
                ref_min_score=ref_min_score,
                ref_max_score=ref_max_score,
                jpeg_encoding=False,  # lossless for any space
            )
            dataset.storage.update_metadata({METADATA_KEY: metadata})
            dataset.storage.update_episode_metadata(
                [_episode_metadata(episode) for episode in episodes]
            )
        _move_into_place(build, root, dataset_id, replace)
    finally:
        env.close()
        shutil.rmtree(build, ignore_errors=True)
    return target


def reference_scores(
    env_id: str, env_kwargs: dict[str, Any], seeds: list[int], backend: Backend | int = 1
) -> tuple[float, float] | None:
    """Minari's ``(ref_min_score, ref_max_score)`` over the tasks ``env.reset(seed=s)`` draws
    for ``s`` in ``seeds``: the mean return (minus J) of the reference replayed and of the DDP
    optimum; None where the optimum of these tasks is not known (module docstring).

    A task of a split with a stored optimum is taken from that table once the env is checked to
    draw the stored task (:meth:`~mybot.agents.optimum.OptimumTable.check_task`); the others
    are planned on ``backend`` with :func:`~mybot.agents.optimum.optimum_of_task`.
    """
    bare = env_id.split(":")[-1]
    task_kwargs = {k: v for k, v in env_kwargs.items() if k not in INTERFACE_KEYWORDS}
    if bare not in SCORED_ENVS or task_kwargs or not seeds:
        return None
    known = _stored_entries(env_id, seeds) if bare == TASK_FAMILY_ENV_ID else {}
    todo = [seed for seed in dict.fromkeys(seeds) if seed not in known]

    def keep(index: int, entry: TaskOptimum) -> None:
        known[todo[index]] = entry

    plan_task = partial(optimum_of_task, env_id=env_id, env_kwargs={})
    run_units(plan_task, todo, keep, backend, progress=False, description="reference scores")
    entries = [known[seed] for seed in seeds]
    return (
        -float(np.mean([entry.reference_cost for entry in entries])),
        -float(np.mean([entry.cost for entry in entries])),
    )


def _stored_entries(env_id: str, seeds: list[int]) -> dict[int, TaskOptimum]:
    """The stored optimum of each seed of ``seeds`` that lies in a split with a table holding
    its reference cost, checked against the task the env draws now."""
    splits = {}
    for seed in seeds:
        try:
            splits.setdefault(split_of(seed), []).append(seed)
        except ValueError:  # in no split: planned
            continue
    known: dict[int, TaskOptimum] = {}
    env = gym.make(env_id)
    try:
        for split, members in splits.items():
            try:
                table = load_optimum(split)
            except FileNotFoundError:  # the train split has none
                continue
            stored = table.by_seed()
            for seed in members:
                if seed in stored and stored[seed].reference_cost is not None:
                    env.reset(seed=seed)
                    known[seed] = table.check_task(seed, env)
    finally:
        env.close()
    return known


def load_minari_demonstrations(path: Path | str) -> Demonstrations:
    """Read a Minari dataset written by :func:`write_minari_dataset` as :class:`Demonstrations`.

    ``path`` is the dataset folder ``ROOT/<dataset id>`` (or its ``data`` folder). The arrays
    equal those of the npz set it was built from; ``metadata`` is that set's metadata with
    ``minari_dataset_id`` added. Reads the local files only.
    """
    path = Path(path)
    data = (path if path.name == DATA_FOLDER else path / DATA_FOLDER).absolute()
    minari = _import_minari()
    dataset: MinariDataset = minari.MinariDataset(data)
    raw = dataset.storage.metadata
    if METADATA_KEY not in raw:
        raise DemonstrationFormatError(
            f"the Minari dataset {dataset.id} at {path} was not written by the demonstrations "
            f"study's --format minari (its metadata has no {METADATA_KEY!r} key)"
        )
    metadata = {**raw[METADATA_KEY], "minari_dataset_id": dataset.id}
    infos = dataset.storage.get_episode_metadata(dataset.episode_indices)
    episodes = [
        _episode(episode, info, f"{path} episode {episode.id}")
        for episode, info in zip(dataset.iterate_episodes(), infos, strict=True)
    ]
    return concatenate_episodes(episodes, metadata, str(path))


@contextmanager
def datasets_path(root: Path | str) -> Iterator[Path]:
    """Point ``MINARI_DATASETS_PATH`` at ``root`` for the block, then restore it."""
    previous = os.environ.get(DATASETS_PATH_VARIABLE)
    os.environ[DATASETS_PATH_VARIABLE] = str(root)
    try:
        yield Path(root)
    finally:
        if previous is None:
            del os.environ[DATASETS_PATH_VARIABLE]
        else:
            os.environ[DATASETS_PATH_VARIABLE] = previous


def _import_minari() -> Any:
    try:
        import minari
    except ImportError as error:
        raise ImportError(
            "reading or writing Minari datasets needs the minari extra: "
            "pip install -c constraints.txt -e '.[minari]'"
        ) from error
    return minari


def _observation_sequence(episode: Episode, where: str) -> np.ndarray:
    if not np.array_equal(episode.next_observations[:-1], episode.observations[1:]):
        raise DemonstrationFormatError(
            f"{where}: next_observations[t] differs from observations[t + 1]; a Minari "
            "episode stores one observation sequence, so only chained episodes convert"
        )
    return np.concatenate([episode.observations, episode.next_observations[-1:]])


def _episode_metadata(episode: Episode) -> dict[str, Any]:
    metadata: dict[str, Any] = {"cost": episode.cost}
    if episode.solver_status is not None:
        metadata["solver_status"] = episode.solver_status
    return metadata


def _episode(data: Any, info: dict[str, Any], where: str) -> Episode:
    observations = np.asarray(data.observations)
    arrays = {
        "observations": observations[:-1],
        "actions": np.asarray(data.actions),
        "rewards": np.asarray(data.rewards),
        "next_observations": observations[1:],
        "terminated": np.asarray(data.terminations),
        "truncated": np.asarray(data.truncations),
    }
    validate_episode_arrays(arrays, where)
    for key in ("seed", "cost"):
        if info.get(key) is None:
            raise DemonstrationFormatError(f"{where}: its episode metadata lacks {key!r}")
    status = info.get("solver_status")
    return Episode(
        **{name: arrays[name] for name in EPISODE_ARRAYS},
        seed=int(info["seed"]),
        cost=float(info["cost"]),
        solver_status=None if status is None else str(status),
    )


def _description(metadata: dict[str, Any], mode: str) -> str:
    kwargs = json.dumps(metadata["env_kwargs"], sort_keys=True)
    return (
        f"DDP expert ({mode}) demonstrations on {metadata['env_id']} with env kwargs {kwargs}; "
        f"episode k is reset with seed {metadata.get('seed', 0)} + k. Rewards are minus the "
        "stage costs of the MyBot arm's quadratic cost (eq. 7)."
    )


def _move_into_place(build: Path, root: Path, dataset_id: str, replace: bool) -> None:
    """Move ``build/dataset_id`` to ``root/dataset_id``, with the namespace files Minari wrote."""
    target = root / dataset_id
    target.parent.mkdir(parents=True, exist_ok=True)
    namespace = Path(dataset_id).parent
    for level in [namespace, *namespace.parents][:-1]:  # mybot/reach, mybot
        source = build / level / "namespace_metadata.json"
        if source.is_file() and not (root / level / source.name).exists():
            shutil.copyfile(source, root / level / source.name)
    if target.exists():
        if not replace:
            raise FileExistsError(f"{target} appeared during the build")
        old = Path(tempfile.mkdtemp(prefix=".old-", dir=root))
        os.replace(target, old / "dataset")
        os.replace(build / dataset_id, target)
        shutil.rmtree(old)
    else:
        os.replace(build / dataset_id, target)
