"""Subcommands of ``mybot``; each module has ``add_parser(subparsers)`` setting ``run``.

A module imports only the standard library and light project modules at its top, so that
``mybot --help`` and the core verbs work without the optional extras; what needs an extra
(:data:`mybot.experiments.command_line.EXTRAS`) is imported inside its ``run``.
"""

from mybot.experiments.commands import (
    benchmark,
    ddp,
    evaluate,
    learn,
    optimum,
    reference,
    reproduce,
    train,
    tune,
    viapoint,
)

COMMANDS = [
    reference, ddp, reproduce, optimum, viapoint, benchmark, evaluate, train, tune, learn,
]  # fmt: skip
