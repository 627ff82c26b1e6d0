"""``mybot optimum``: plan every task of a split once and store its DDP optimum.

The default writes the table that ``mybot benchmark`` reads, inside the package
(``agents/data/optimum-test.json`` for the test split); ``--out FILE`` writes elsewhere. Each
task is planned with the default DDP preset and its plan replayed through ``env.step``: J and
each of its terms, total torque change, final position error, solver status and iterations, the
task's poses, and the versions of the packages that produced it. The tasks run on
``--workers`` local processes or, with ``--cluster``, on a Ray cluster; finished tasks are kept
beside FILE until the table is written, so the same command after an interruption plans only
the missing ones.
"""

from __future__ import annotations

import argparse
import shutil
from collections import Counter

from mybot.agents.optimum import compute_optimum, stored_optimum_path, write_optimum
from mybot.experiments.commands.backend_arguments import backend_from_arguments
from mybot.experiments.commands.task_arguments import add_task_arguments, check_task_arguments


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "optimum",
        help="compute and store the DDP optimum of every task of a split",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_task_arguments(parser, out_help="JSON file (default: the packaged table)")
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    check_task_arguments(args)
    path = args.out or stored_optimum_path(args.split)
    store = path.with_name(f".{path.name}.units")  # finished tasks, until the table is written
    table = compute_optimum(args.split, args.count, backend_from_arguments(args), store=store)
    write_optimum(table, path)
    shutil.rmtree(store)
    statuses = Counter(task.status for task in table.tasks)
    print(f"{len(table.tasks)} {args.split} tasks planned: {dict(statuses)}")
    print(f"wrote {path}")
    return 0
