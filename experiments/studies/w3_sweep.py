"""``mybot sweep --out DIR``: the torque-change / accuracy trade-off as W3 varies."""

from __future__ import annotations

import argparse
from pathlib import Path

from mybot.experiments.weight_sweep import DEFAULT_SCALES, sweep_torque_rate_weight, write_sweep
from mybot_env.model import load_model
from mybot_env.reference import compute_reference
from mybot_env.task import Task


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "sweep",
        help="scale W3 and map the torque-change vs final-error trade-off (beyond the paper)",
        description=__doc__,
    )
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    parser.add_argument(
        "--scales",
        type=float,
        nargs="+",
        default=list(DEFAULT_SCALES),
        help="factors applied to eq. (17)'s W3 (default: %(default)s)",
    )
    parser.add_argument("--max-iterations", type=int, default=200, help="per solve")
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    if args.max_iterations < 1:
        raise SystemExit(f"--max-iterations must be at least 1, got {args.max_iterations}")
    if min(args.scales) <= 0:
        raise SystemExit(f"--scales must all be positive, got {args.scales}")
    task = Task.paper()
    model = load_model(timestep=task.timestep)
    points = sweep_torque_rate_weight(
        model, compute_reference(model, task), tuple(args.scales), args.max_iterations
    )
    write_sweep(points, args.out)
    print((args.out / "sweep.md").read_text())
    print(f"wrote {args.out}")
    return 0
