"""``--workers N`` and ``--cluster ADDRESS``: where a command runs its independent work units.

Without ``--cluster`` the units run on a local process pool of ``--workers`` processes (default:
the cores; 1 runs them in the command's own process). ``--cluster auto`` (or ``HOST:PORT``)
runs them as Ray tasks on a running Ray cluster instead (:mod:`mybot.agents.ray_backend`).
"""

from __future__ import annotations

import argparse

from mybot.agents.parallel import Backend, default_workers, make_backend


def add_backend_arguments(parser: argparse.ArgumentParser, workers: int | None = None) -> None:
    """Add ``--workers`` (default ``workers``; None: the cores) and ``--cluster`` to
    ``parser``."""
    default = "the cores" if workers is None else str(workers)
    parser.add_argument(
        "--workers",
        type=int,
        default=default_workers() if workers is None else workers,
        help=f"local processes (default: {default}; 1: this process)",
    )
    parser.add_argument(
        "--cluster",
        metavar="ADDRESS",
        help="run the units on a Ray cluster instead: 'auto' (the cluster `ray start` started "
        "on this machine) or the head's HOST:PORT; needs the cluster extra",
    )


def backend_from_arguments(args: argparse.Namespace) -> Backend:
    """The backend of ``args``; a ValueError for ``--workers`` < 1, an ImportError for a
    ``--cluster`` without Ray installed (the cluster extra)."""
    if args.workers < 1:
        raise ValueError(f"--workers must be at least 1, got {args.workers}")
    return make_backend(args.workers, args.cluster)
