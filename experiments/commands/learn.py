"""``mybot learn RECIPE.yml --out DIR``: learn a reach policy from the DDP expert by a recipe.

The recipe (a YAML file, e.g. ``experiments/recipes/tiny.yml``; its keys are those of
:class:`mybot.agents.learning.recipe.Recipe`) names the stages: plan and distill train reaches
(DART and DAgger rounds with the plans' closed-loop law as labels), DAgger on fresh reaches
with DDP-MPC labels, members of an ensemble, DAgger on the reaches where the policy meets a
joint range, the validation benchmark (the only split a choice sees) and, last, the test
benchmark on the recipe's ``test_reaches`` (default: the whole test split), scored once on the
finished policy (:mod:`mybot.agents.learning.recipe`).

Writes the policy into OUT (``model.zip`` and ``run.json``: ``mybot benchmark --policy OUT``
scores it), ``OUT/validation/benchmark.json``, ``OUT/test/benchmark.json`` and
``OUT/scores.md``, the two splits side by side, which it prints at the end; every finished unit
(plans, a round's data, a round's fitted weights, a scored reach) is kept in OUT, so the same
command again after an interruption goes on where it stopped. A directory that holds a run of
another recipe is refused. The rollouts and plans run on ``--workers`` local processes or, with
``--cluster``, on a Ray cluster.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from mybot.experiments.commands.backend_arguments import (
    add_backend_arguments,
    backend_from_arguments,
)


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "learn",
        help="learn a reach policy from the DDP expert (DART, DAgger, ensembles) by a recipe",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("recipe", type=Path, metavar="RECIPE.yml", help="the learning recipe")
    parser.add_argument("--out", type=Path, required=True, help="run directory")
    add_backend_arguments(parser)
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from mybot.agents.learning.recipe import run_recipe
    from mybot.agents.learning.scores import scores_table

    result = run_recipe(
        args.recipe, args.out, backend_from_arguments(args), progress=not args.no_progress
    )
    print(f"wrote {result.policy}")
    if result.scores:
        print(scores_table(result.scores), end="")
    return 0
