"""``mybot viapoint --out DIR``: the paper's optimization on a path through via points."""

from __future__ import annotations

import argparse
from pathlib import Path

from mybot.experiments.via_point_experiment import (
    run_via_point,
    via_point_task,
    write_via_point_run,
)
from mybot_env.envs.mybot_via_point import DEFAULT_VIA_POINT_WEIGHT
from mybot_env.model import load_model


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "viapoint",
        help="optimize a motion through 1-3 via points (the paper's further work)",
        description=__doc__,
    )
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    parser.add_argument(
        "--seed", type=int, default=0, help="MyBotArmViaPoint-v1 reset seed of the task (0)"
    )
    parser.add_argument(
        "--draw-endpoints",
        action="store_true",
        help="draw p0 and pN too (default: the paper's p0 and pN, drawn via points)",
    )
    parser.add_argument(
        "--via-point-weight",
        type=float,
        default=DEFAULT_VIA_POINT_WEIGHT,
        help="w_v of the via-point term (default: %(default)s)",
    )
    parser.add_argument("--max-iterations", type=int, default=200, help="per solve")
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    if args.max_iterations < 1:
        raise ValueError(f"--max-iterations must be at least 1, got {args.max_iterations}")
    if not args.via_point_weight >= 0:
        raise ValueError(f"--via-point-weight must be >= 0, got {args.via_point_weight}")
    task = via_point_task(args.seed, args.draw_endpoints, args.via_point_weight)
    model = load_model(timestep=task.timestep)
    run_ = run_via_point(model, task, args.max_iterations)
    write_via_point_run(run_, args.out)
    print((args.out / "viapoint.md").read_text())
    print(f"wrote {args.out}")
    return 0
