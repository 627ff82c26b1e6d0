"""Subcommands of ``mybot``; each module has ``add_parser(subparsers)`` setting ``run``."""

from mybot.experiments.commands import (
    compare,
    ddp,
    demos,
    evaluate,
    reference,
    reproduce,
    sweep,
    train,
)

COMMANDS = [reference, ddp, reproduce, sweep, demos, evaluate, train, compare]
