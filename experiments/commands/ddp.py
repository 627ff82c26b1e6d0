"""``mybot ddp --out DIR``: the paper's experiment, DIR/metrics.json and DIR/trajectories.npz."""

from __future__ import annotations

import argparse
from pathlib import Path

from mybot.experiments.paper_experiment import (
    run_preset,
    summary_lines,
    warm_up,
    warm_up_line,
    write_run,
)
from mybot_env.model import load_model
from mybot_env.reference import compute_reference
from mybot_env.task import Task


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "ddp", help="optimize the paper's reference with DDP (Sec. IV)", description=__doc__
    )
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    parser.add_argument(
        "--preset",
        choices=("default", "paper"),
        default="default",
        help="'paper': 10 full-DDP iterations at eps = 0.7 (Table II); "
        "'default': robust iLQR with regularization and line search",
    )
    parser.add_argument(
        "--max-iterations", type=int, default=None, help="override the preset's iteration limit"
    )
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    if args.max_iterations is not None and args.max_iterations < 1:
        raise ValueError(f"--max-iterations must be at least 1, got {args.max_iterations}")
    task = Task.paper()
    model = load_model(timestep=task.timestep)
    compile_seconds = warm_up(model, task, presets=(args.preset,))
    result = run_preset(model, compute_reference(model, task), args.preset, args.max_iterations)
    write_run(result, args.out)
    print("\n".join(summary_lines(result)))
    print(warm_up_line(compile_seconds))
    print(f"wrote {args.out / 'metrics.json'} and {args.out / 'trajectories.npz'}")
    return 0
