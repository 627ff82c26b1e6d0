"""``python -m mybot.experiments.studies.compare --out DIR``: learned versus optimal
torque-change cost on the paper task.

Trains each algorithm from scratch and warm-started from DDP demonstrations over several
seeds, evaluates them beside the reference and the DDP expert, and writes comparison.md,
comparison.csv, comparison.json and learning_curves.png
(:mod:`mybot.experiments.studies.comparison`; needs the rl extra). Re-running with the same DIR
reuses finished trainings and resumes interrupted ones. Each (algorithm, warm start, seed)
training is one work unit: ``--workers N`` trains N at once on this machine (default 1),
``--cluster auto`` (or ``HOST:PORT``) trains them as Ray tasks on a running Ray cluster, whose
nodes send each finished run back to be written under DIR/runs.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from mybot.agents.algorithms import ALGORITHM_NAMES
from mybot.experiments.command_line import study_main
from mybot.experiments.commands.backend_arguments import (
    add_backend_arguments,
    backend_from_arguments,
)

PROG = "compare"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    parser.add_argument(
        "--algos", nargs="+", choices=ALGORITHM_NAMES, default=list(ALGORITHM_NAMES)
    )
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument(
        "--timesteps",
        type=int,
        nargs="+",
        default=None,
        metavar="T",
        help="agent steps per training: one value for all algorithms, or one per --algos entry "
        "(default: ppo 50000, sac 20000, td3 20000)",
    )
    add_backend_arguments(parser, workers=1)  # a training uses several cores by itself
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bars")


def run(args: argparse.Namespace) -> int:
    from mybot.experiments.studies.comparison import ComparisonPlan, run_comparison

    defaults = ComparisonPlan()
    if args.timesteps is None:
        budgets = {algo: defaults.timesteps[algo] for algo in args.algos}
    elif len(args.timesteps) in (1, len(args.algos)):
        values = args.timesteps * len(args.algos) if len(args.timesteps) == 1 else args.timesteps
        budgets = dict(zip(args.algos, values, strict=True))
    else:
        raise ValueError(
            f"--timesteps takes one value or one per algorithm ({len(args.algos)}), "
            f"got {len(args.timesteps)}"
        )
    if min(budgets.values()) < 1 or not args.seeds:
        raise ValueError("--timesteps must be positive and --seeds non-empty")
    plan = ComparisonPlan(timesteps=budgets, seeds=tuple(args.seeds))
    run_comparison(args.out, plan, not args.no_progress, backend_from_arguments(args))
    print((args.out / "comparison.md").read_text())
    print(f"wrote {args.out}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``python -m mybot.experiments.studies.compare``."""
    return study_main(PROG, __doc__, add_arguments, run, argv)


if __name__ == "__main__":
    sys.exit(main())
