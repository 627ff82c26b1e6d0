"""The ``mybot`` command line: one subcommand per module of ``experiments.commands``."""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence

# Offscreen rendering needs its OpenGL backend chosen before mujoco is first imported.
os.environ.setdefault("MUJOCO_GL", "egl")

from mybot.experiments.commands import COMMANDS  # noqa: E402


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mybot",
        description="MyBot arm: the paper's reference, DDP expert, agents and experiments.",
    )
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for command in COMMANDS:
        command.add_parser(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``mybot`` console script."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.run(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
