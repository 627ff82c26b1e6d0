"""Subcommands of ``mybot``; each module has ``add_parser(subparsers)`` setting ``run``."""

from experiments.commands import ddp, reference, reproduce, sweep

COMMANDS = [reference, ddp, reproduce, sweep]
