"""The ``mybot`` command line: one subcommand per module of ``experiments.commands``.

A user error inside a subcommand ends it with the one line ``mybot VERB: error: MESSAGE`` and
exit status 2 (:mod:`mybot.experiments.command_line`), a verb whose optional dependencies are
missing with the extra that installs them.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence

# Offscreen rendering needs its OpenGL backend chosen before mujoco is first imported.
os.environ.setdefault("MUJOCO_GL", "egl")

from mybot.experiments.command_line import run_command  # noqa: E402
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
    """Entry point of the ``mybot`` console script (raises SystemExit(2) for a user error)."""
    args = build_parser().parse_args(argv)
    return run_command(f"mybot {args.command}", args.run, args)


if __name__ == "__main__":
    sys.exit(main())
