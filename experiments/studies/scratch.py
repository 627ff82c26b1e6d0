"""``python -m mybot.experiments.studies.scratch --out OUT``: the from-scratch RL baseline on
the reach family, scored on validation reaches as it learns.

Trains ``--algo`` without warm start on MyBotArmReach-v1 (``--config``: by default RL Zoo's PPO
hyperparameters for Reacher-v2 on the reference-residual env) to ``--timesteps`` env steps in
chunks of ``--every``, and after each chunk scores the policy on the first
``--validation-tasks`` validation reaches against their DDP optimum
(:mod:`mybot.experiments.studies.scratch_baseline`; needs the rl extra). Writes the run
(OUT/run, a ``mybot train`` run that ``mybot benchmark --policy`` scores), OUT/curve.json and
OUT/scratch_curve.png. The validation optimum is read from ``--validation-optimum`` or
OUT/optimum-validation.json, else planned once into it; the same command again after an
interruption resumes from the last finished chunk.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from mybot.agents.algorithms import ALGORITHM_NAMES
from mybot.agents.parallel import default_workers
from mybot.experiments.command_line import study_main

PROG = "scratch"
CURVE_FILE = "scratch_curve.png"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--algo", choices=ALGORITHM_NAMES, default="ppo")
    parser.add_argument("--config", type=Path, default=None, help="RL Zoo hyperparameter yaml")
    parser.add_argument("--timesteps", type=int, default=300_000, help="total env steps")
    parser.add_argument("--every", type=int, default=50_000, help="env steps between scores")
    parser.add_argument("--validation-tasks", type=int, default=20)
    parser.add_argument("--validation-optimum", type=Path, default=None, metavar="JSON")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=default_workers(), help="processes")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from mybot.agents.optimum import kept_optimum
    from mybot.experiments.cli import main as mybot
    from mybot.experiments.fine_tuning_curve import plot_fine_tuning_curve
    from mybot.experiments.studies.scratch_baseline import SCRATCH_CONFIG, scratch_learning_curve

    if args.validation_tasks < 1 or args.workers < 1:
        raise ValueError(
            f"--validation-tasks and --workers must be at least 1, got "
            f"{args.validation_tasks} and {args.workers}"
        )
    table = kept_optimum(
        args.out, "validation", args.validation_tasks, args.workers, args.validation_optimum
    )
    history = scratch_learning_curve(
        args.out, mybot, table, args.timesteps, args.every, args.algo,
        args.config or SCRATCH_CONFIG, args.seed, args.workers, not args.no_progress,
    )  # fmt: skip
    curve = plot_fine_tuning_curve(history, args.out / CURVE_FILE)
    best = min(history, key=lambda entry: entry["mean_ratio"])
    print(
        f"best validation mean ratio {best['mean_ratio']:.4f} at {best['env_steps']} env steps; "
        f"wrote {args.out} and {curve}"
    )
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``python -m mybot.experiments.studies.scratch``."""
    return study_main(PROG, __doc__, add_arguments, run, argv)


if __name__ == "__main__":
    sys.exit(main())
