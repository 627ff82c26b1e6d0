"""``mybot scaling``: the distilled policy's test ratio against the number of expert episodes.

Runs ``mybot distill`` on the first N train reaches for each N of ``--tasks`` (one shared plan
cache in ``OUT/plans/``) and ``mybot benchmark`` of each policy on the test split; writes
``OUT/tasks-N/`` (the policy and its ``OUT/tasks-N/test/benchmark.json``),
``OUT/scaling.json`` and ``OUT/scaling.png``. Finished counts are skipped, so a rerun resumes.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

from mybot.agents.parallel import default_workers
from mybot.experiments.commands.distill import DAGGER_ROUNDS


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "scaling",
        help="data-scaling curve of the distilled reach policy (test ratio vs expert episodes)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument(
        "--tasks", default="10,100,1000", help="comma-separated N (default: 10,100,1000)"
    )
    parser.add_argument("--rounds", type=int, default=DAGGER_ROUNDS)
    parser.add_argument("--workers", type=int, default=default_workers())
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from mybot.agents.distillation import DistillationConfig
    from mybot.experiments.data_scaling import run_scaling

    try:
        counts = [int(part) for part in args.tasks.split(",")]
        config = replace(DistillationConfig(), dagger_rounds=args.rounds)
        points = run_scaling(counts, args.out, config, args.workers)
    except ValueError as error:
        raise SystemExit(f"mybot scaling: {error}") from error
    for point in points:
        print(
            f"{point['tasks']:>6} reaches: mean ratio {point['mean_ratio']:.3f}, median "
            f"{point['median_ratio']:.3f}, success {100 * point['success_rate']:.0f} %"
        )
    print(f"wrote {args.out / 'scaling.json'} and {args.out / 'scaling.png'}")
    return 0
