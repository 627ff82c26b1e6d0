"""``python -m mybot.experiments.studies.w3_sweep --out DIR``: the torque-change / accuracy
trade-off as W3 varies (beyond the paper).

Scales eq. (17)'s W3 by each of ``--scales``, solves each problem to convergence and writes
DIR/sweep.md, DIR/sweep.csv and DIR/sweep.png (:mod:`mybot.experiments.weight_sweep`).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from mybot.experiments.command_line import study_main
from mybot.experiments.weight_sweep import DEFAULT_SCALES, sweep_torque_rate_weight, write_sweep
from mybot_env.model import load_model
from mybot_env.reference import compute_reference
from mybot_env.task import Task

PROG = "w3_sweep"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    parser.add_argument(
        "--scales",
        type=float,
        nargs="+",
        default=list(DEFAULT_SCALES),
        help="factors applied to eq. (17)'s W3 (default: %(default)s)",
    )
    parser.add_argument("--max-iterations", type=int, default=200, help="per solve")


def run(args: argparse.Namespace) -> int:
    if args.max_iterations < 1:
        raise ValueError(f"--max-iterations must be at least 1, got {args.max_iterations}")
    if min(args.scales) <= 0:
        raise ValueError(f"--scales must all be positive, got {args.scales}")
    task = Task.paper()
    model = load_model(timestep=task.timestep)
    points = sweep_torque_rate_weight(
        model, compute_reference(model, task), tuple(args.scales), args.max_iterations
    )
    write_sweep(points, args.out)
    print((args.out / "sweep.md").read_text())
    print(f"wrote {args.out}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``python -m mybot.experiments.studies.w3_sweep``."""
    return study_main(PROG, __doc__, add_arguments, run, argv)


if __name__ == "__main__":
    sys.exit(main())
