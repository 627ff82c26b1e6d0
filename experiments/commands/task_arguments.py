"""Command-line arguments shared by the commands that work through a split of reach tasks."""

from __future__ import annotations

import argparse
from pathlib import Path

from mybot.agents.parallel import default_workers
from mybot.agents.task_splits import SPLIT_NAMES


def add_task_arguments(parser: argparse.ArgumentParser, out_help: str) -> None:
    """``--split``, ``--count``, ``--out`` (described by ``out_help``) and ``--workers``."""
    parser.add_argument("--split", choices=SPLIT_NAMES, default="test", help="(default: test)")
    parser.add_argument("--count", type=int, help="only the split's first COUNT tasks")
    parser.add_argument("--out", type=Path, help=out_help)
    parser.add_argument(
        "--workers", type=int, default=default_workers(), help="processes (default: the cores)"
    )


def check_task_arguments(args: argparse.Namespace) -> None:
    """Exit with a message for a ``--workers`` or ``--count`` below 1."""
    for name in ("workers", "count"):
        value = getattr(args, name)
        if value is not None and value < 1:
            raise SystemExit(f"--{name} must be at least 1, got {value}")
