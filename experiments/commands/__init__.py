"""Subcommands of ``mybot``; each module has ``add_parser(subparsers)`` setting ``run``."""

from mybot.experiments.commands import (
    benchmark,
    compare,
    ddp,
    demos,
    distill,
    ensemble,
    evaluate,
    finetune,
    fresh_dagger,
    hard_dagger,
    optimum,
    reference,
    reproduce,
    scaling,
    scratch,
    sweep,
    train,
    tune,
    viapoint,
)

COMMANDS = [
    reference, ddp, reproduce, sweep, demos, evaluate, train, compare, optimum, benchmark,
    distill, fresh_dagger, hard_dagger, ensemble, finetune, scratch, scaling, viapoint, tune,
]  # fmt: skip
