"""Subcommands of ``mybot``; each module has ``add_parser(subparsers)`` setting ``run``."""

from mybot.experiments.commands import (
    benchmark,
    compare,
    ddp,
    demos,
    evaluate,
    optimum,
    reference,
    reproduce,
    sweep,
    train,
    tune,
    viapoint,
)

COMMANDS = [
    reference, ddp, reproduce, sweep, demos, evaluate, train, compare, optimum, benchmark,
    viapoint, tune,
]  # fmt: skip
