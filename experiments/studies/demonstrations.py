"""``python -m mybot.experiments.studies.demonstrations --out DIR``: DDP-expert demonstrations
on the paper task and random targets.

By default (no ``--env``) two demonstration sets, in the :mod:`agents.demonstrations` format:

- ``DIR/paper``: one episode of ``mybot_env:MyBotArm-v0`` (the paper task; deterministic
  without reset noise, so one episode is the whole expert),
- ``DIR/reach``: ``--paper-and-random K`` episodes of ``mybot_env:MyBotArmReach-v1``, a new
  random start and target each, seeds S, S+1, ...

With ``--env ID`` a single set of ``--episodes N`` episodes of that env goes to ``DIR`` itself.
Episode k of a set is reset with seed S + k and written to ``episode_k.npz`` as soon as its
work unit returns; running the same command again skips the episodes already there (an
interrupted run resumes, a larger count extends the set). ``--workers N`` rolls the episodes
out on N local processes (default: the cores), ``--cluster auto`` (or ``HOST:PORT``) as Ray
tasks on a running Ray cluster; the episodes are identical either way, and this process writes
them all, so the cluster's nodes need no shared filesystem.

With ``--format minari``, ``DIR`` is a Minari datasets root (``MINARI_DATASETS_PATH``): each set
becomes the local Minari dataset ``DIR/<id>`` (``mybot/paper/ddp-v0``, ``mybot/reach/ddp-v0``;
``--dataset-id`` for ``--env``), built from the npz set ``DIR/npz/<id>``, which stays the
durable store: an interrupted run keeps its finished episodes there, and a rerun completes it
and rebuilds the dataset from all of them. Load it with ``MINARI_DATASETS_PATH=DIR`` and
``minari.load_dataset("mybot/reach/ddp-v0")`` (the minari extra). Nothing is uploaded.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from mybot.agents.collection import collect_demonstrations
from mybot.agents.demonstrations import iter_episodes, load_demonstrations
from mybot.agents.expert import EXPERT_MODES
from mybot.agents.minari_dataset import check_dataset_id, dataset_id_for, write_minari_dataset
from mybot.agents.parallel import Backend
from mybot.agents.task_splits import TASK_FAMILY_ENV_ID
from mybot.experiments.command_line import study_main
from mybot.experiments.commands.backend_arguments import (
    add_backend_arguments,
    backend_from_arguments,
)

PROG = "demonstrations"

PAPER_ENV = "mybot_env:MyBotArm-v0"
REACH_ENV = f"mybot_env:{TASK_FAMILY_ENV_ID}"
DEFAULT_RANDOM_EPISODES = 100


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    source = parser.add_mutually_exclusive_group()
    source.add_argument(
        "--paper-and-random",
        type=int,
        metavar="K",
        default=None,
        help="DIR/paper: 1 paper-task episode, DIR/reach: K random-target episodes (the "
        f"default layout, K = {DEFAULT_RANDOM_EPISODES})",
    )
    source.add_argument("--env", help="a single set of this env id into DIR instead")
    parser.add_argument("--episodes", type=int, default=None, help="episodes of --env (default 10)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the first episode")
    parser.add_argument(
        "--mode", choices=EXPERT_MODES, default="closed_loop", help="DDP expert mode"
    )
    parser.add_argument(
        "--env-kwargs",
        type=json.loads,
        default={},
        metavar="JSON",
        help="gym.make keywords for every set, e.g. '{\"reset_noise_scale\": 0.01}'",
    )
    parser.add_argument(
        "--format",
        choices=("npz", "minari"),
        default="npz",
        help="npz demonstration sets (default), or local Minari datasets under DIR",
    )
    parser.add_argument(
        "--dataset-id",
        metavar="NAMESPACE/NAME-vN",
        help="Minari dataset id of --env (default: from the env id and the expert mode)",
    )
    add_backend_arguments(parser)
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")


def run(args: argparse.Namespace) -> int:
    if not isinstance(args.env_kwargs, dict):
        raise ValueError(f"--env-kwargs must be a JSON object, got {args.env_kwargs!r}")
    if args.env is None:
        if args.episodes is not None:
            raise ValueError("--episodes goes with --env; use --paper-and-random K for the layout")
        random_episodes = (
            DEFAULT_RANDOM_EPISODES if args.paper_and_random is None else args.paper_and_random
        )
        if random_episodes < 1:
            raise ValueError(f"--paper-and-random must be at least 1, got {random_episodes}")
        sets = [
            (PAPER_ENV, 1, args.out / "paper"),
            (REACH_ENV, random_episodes, args.out / "reach"),
        ]
    else:
        episodes = 10 if args.episodes is None else args.episodes
        if episodes < 1:
            raise ValueError(f"--episodes must be at least 1, got {episodes}")
        sets = [(args.env, episodes, args.out)]
    if args.dataset_id is not None and (args.format != "minari" or args.env is None):
        raise ValueError("--dataset-id goes with --format minari and --env")
    ids = [None] * len(sets)
    if args.format == "minari":
        ids = [_dataset_id(args.dataset_id, env_id, args.mode) for env_id, _, _ in sets]
    with backend_from_arguments(args) as backend:
        for (env_id, episodes, directory), dataset_id in zip(sets, ids, strict=True):
            _collect(args, env_id, episodes, directory, dataset_id, backend)
    if args.format == "minari":
        print(f"open with MINARI_DATASETS_PATH={args.out} and minari.load_dataset(ID)")
    return 0


def _collect(
    args: argparse.Namespace,
    env_id: str,
    episodes: int,
    directory: Path,
    dataset_id: str | None,
    backend: Backend,
) -> None:
    """Collect one set (and build its Minari dataset), then print its size and costs."""
    target = directory
    if args.format == "minari":
        directory, target = args.out / "npz" / dataset_id, args.out / dataset_id
    collect_demonstrations(
        env_id,
        episodes,
        directory,
        seed=args.seed,
        env_kwargs=args.env_kwargs,
        expert_mode=args.mode,
        progress=not args.no_progress,
        backend=backend,
    )
    if args.format == "minari":
        write_minari_dataset(directory, args.out, dataset_id)
    if args.format == "minari":
        demonstrations = load_demonstrations(target)
        costs, transitions = demonstrations.episode_costs, len(demonstrations)
    else:  # one episode in memory at a time, however large the set
        lengths_and_costs = [(len(e), e.cost) for e in iter_episodes(target)]
        transitions = sum(length for length, _ in lengths_and_costs)
        costs = np.array([cost for _, cost in lengths_and_costs])
    print(
        f"{target}: {len(costs)} episodes of {env_id} ({transitions} transitions), expert J "
        f"mean {costs.mean():.6g}, min {costs.min():.6g}, max {costs.max():.6g}"
    )


def _dataset_id(given: str | None, env_id: str, mode: str) -> str:
    """The Minari id of a set, checked before any collection starts."""
    try:
        return check_dataset_id(given or dataset_id_for(env_id, mode))
    except ValueError as error:
        raise ValueError(f"--dataset-id: {error}") from error


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``python -m mybot.experiments.studies.demonstrations``."""
    return study_main(PROG, __doc__, add_arguments, run, argv)


if __name__ == "__main__":
    sys.exit(main())
