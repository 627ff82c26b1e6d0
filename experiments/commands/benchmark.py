"""``mybot benchmark``: a policy's cost on the held-out reaches over the stored DDP optimum.

``--policy RUN_DIR`` scores a ``mybot train`` run (its model, normalization statistics and the
env keywords of its run.json); ``--expert MODE`` scores the DDP expert instead, and
``--reference`` the reference replayed without optimization (the computed-torque torque rates
of eq. 9). Every task of ``--split`` (default: test) is one reset seed of MyBotArmReach-v1; its
cost J (eq. 7) is divided by the stored optimum of the same task (:mod:`mybot.agents.optimum`),
so nothing is planned again. Writes ``benchmark.json`` (mean, median and p90 ratio, success
rate, every task), ``benchmark.csv`` and ``ratios.png`` (the distribution of per-task ratios)
into ``--out``.

Every seed of MyBotArmReach-v1 draws the same task on every machine and BLAS (its IK runs
without BLAS, and ends at the posture nearest its seed). The stored table keeps each task's
poses, so a table planned with another version of the sampling is refused with the task named;
``mybot optimum --split SPLIT --out FILE`` plans a table and ``--optimum FILE`` scores against
it instead of the packaged one.

The tasks run on ``--workers`` local processes or, with ``--cluster``, on a Ray cluster; the
scores are the same either way. With ``--out`` each finished task is kept in ``OUT/units``,
so the same command again after an interruption scores only the missing tasks.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from mybot.agents.benchmark import benchmark_policy
from mybot.agents.expert import EXPERT_MODES
from mybot.agents.optimum import load_optimum
from mybot.agents.policies import ExpertPolicy, ReferenceReplay, RunPolicy
from mybot.experiments.commands.backend_arguments import backend_from_arguments
from mybot.experiments.commands.task_arguments import add_task_arguments, check_task_arguments

UNITS_FOLDER = "units"


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "benchmark",
        help="optimality ratio J_policy / J_DDP on held-out reaches",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    policy = parser.add_mutually_exclusive_group(required=True)
    policy.add_argument("--policy", type=Path, metavar="RUN_DIR", help="a mybot train run")
    policy.add_argument("--expert", choices=EXPERT_MODES, help="score the DDP expert")
    policy.add_argument(
        "--reference", action="store_true", help="score the reference replayed, no optimization"
    )
    add_task_arguments(parser, out_help="output directory (default: print only)")
    parser.add_argument(
        "--optimum",
        type=Path,
        metavar="FILE",
        help="a `mybot optimum --out FILE` table of --split instead of the packaged one",
    )
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    check_task_arguments(args)
    optimum = None
    if args.optimum is not None:
        try:
            optimum = load_optimum(args.split, args.optimum)
        except ValueError as error:  # not JSON, or not an optimum table: say which file
            raise ValueError(f"--optimum {args.optimum}: {error}") from error
        if optimum.split != args.split:
            raise ValueError(
                f"{args.optimum} holds the {optimum.split} split, not "
                f"--split {args.split}; pass --split {optimum.split} or another table"
            )
    if args.policy is not None:
        factory = RunPolicy(args.policy)
        env_kwargs, label = factory.env_kwargs(), str(args.policy)
    elif args.reference:
        factory = ReferenceReplay()
        env_kwargs, label = factory.env_kwargs(), factory.label
    else:
        factory = ExpertPolicy(args.expert)
        env_kwargs, label = {}, f"DDP expert ({args.expert})"
    store = None if args.out is None else args.out / UNITS_FOLDER
    result = benchmark_policy(
        factory,
        args.split,
        args.count,
        env_kwargs,
        backend_from_arguments(args),
        optimum=optimum,
        label=label,
        store=store,
    )
    print(f"{label}: {result.line()}")
    if (excess := result.excess_line()) is not None:
        print(f"{label}: {excess}")
    if args.out is not None:
        for path in result.write(args.out):
            print(f"wrote {path}")
    return 0
