"""Subcommands of ``mybot``; each module has ``add_parser(subparsers)`` setting ``run``."""

from experiments.commands import reference

COMMANDS = [reference]
