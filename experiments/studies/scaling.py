"""``python -m mybot.experiments.studies.scaling --out OUT``: the distilled policy's test ratio
against the number of expert episodes.

Distills a policy on the first N train reaches for each N of ``--tasks`` (one shared plan
cache in ``OUT/plans/``) and benchmarks each policy on the test split
(:mod:`mybot.experiments.studies.data_scaling`; needs the rl extra); writes ``OUT/tasks-N/``
(the policy and its ``OUT/tasks-N/test/benchmark.json``), ``OUT/scaling.json`` and
``OUT/scaling.png``. Finished counts are skipped, so a rerun resumes.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from mybot.agents.parallel import default_workers
from mybot.experiments.command_line import study_main

PROG = "scaling"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument(
        "--tasks", default="10,100,1000", help="comma-separated N (default: 10,100,1000)"
    )
    parser.add_argument(
        "--rounds", type=int, default=None, help="DAgger rounds (default: the distillation's)"
    )
    parser.add_argument("--workers", type=int, default=default_workers())


def run(args: argparse.Namespace) -> int:
    from mybot.experiments.studies.data_scaling import run_scaling

    counts = [int(part) for part in args.tasks.split(",")]
    points = run_scaling(counts, args.out, args.rounds, args.workers)
    for point in points:
        print(
            f"{point['tasks']:>6} reaches: mean ratio {point['mean_ratio']:.3f}, median "
            f"{point['median_ratio']:.3f}, success {100 * point['success_rate']:.0f} %"
        )
    print(f"wrote {args.out / 'scaling.json'} and {args.out / 'scaling.png'}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``python -m mybot.experiments.studies.scaling``."""
    return study_main(PROG, __doc__, add_arguments, run, argv)


if __name__ == "__main__":
    sys.exit(main())
