"""Command-line arguments shared by the commands that work through a split of reach tasks."""

from __future__ import annotations

import argparse
from pathlib import Path

from mybot.agents.task_splits import SPLIT_NAMES
from mybot.experiments.commands.backend_arguments import add_backend_arguments


def add_task_arguments(parser: argparse.ArgumentParser, out_help: str) -> None:
    """``--split``, ``--count``, ``--out`` (described by ``out_help``), ``--workers`` and
    ``--cluster``."""
    parser.add_argument("--split", choices=SPLIT_NAMES, default="test", help="(default: test)")
    parser.add_argument("--count", type=int, help="only the split's first COUNT tasks")
    parser.add_argument("--out", type=Path, help=out_help)
    add_backend_arguments(parser)


def check_task_arguments(args: argparse.Namespace) -> None:
    """A ValueError for a ``--count`` below 1."""
    if args.count is not None and args.count < 1:
        raise ValueError(f"--count must be at least 1, got {args.count}")
