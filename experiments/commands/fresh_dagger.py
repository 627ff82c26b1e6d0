"""``mybot fresh-dagger``: continue a distilled reach policy with DAgger on reaches it has not seen.

Rolls the policy out on the next ``--fresh-tasks`` train reaches after its own, in ``--rounds``
rounds, labels every state it visits with the DDP-MPC expert's action from there, adds these
states to its own training data and fits its MLP again (:mod:`mybot.agents.fresh_dagger`).
Writes ``OUT/policy.pt`` and ``OUT/policy.json`` after every round; ``mybot benchmark --policy
OUT --split validation --count K`` scores it.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from mybot.agents.parallel import default_workers

FRESH_TASKS, ROUNDS, EPOCHS = 500, 2, 8
"""The defaults of :class:`mybot.agents.fresh_dagger.FreshDaggerConfig` (which imports torch, so
the parser does not)."""


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "fresh-dagger",
        help="continue a distilled policy with DAgger on unseen reaches, labelled by DDP-MPC",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--prior",
        type=Path,
        required=True,
        help="a `mybot distill` policy dir, or DIR:K (member K of an ensemble)",
    )
    parser.add_argument("--out", type=Path, required=True, help="policy directory")
    parser.add_argument("--fresh-tasks", type=int, default=FRESH_TASKS, help="unseen reaches")
    parser.add_argument("--rounds", type=int, default=ROUNDS, help="rounds over them")
    parser.add_argument("--epochs", type=int, default=EPOCHS, help="fit epochs per round")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--plans",
        type=Path,
        default=None,
        metavar="DIR",
        help="plan cache of the training and fresh reaches (default: OUT/plans)",
    )
    parser.add_argument("--workers", type=int, default=default_workers(), help="planning processes")
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from mybot.agents.fresh_dagger import FreshDaggerConfig, distilled_prior, fresh_dagger

    if args.workers < 1:
        raise SystemExit("--workers must be at least 1")
    try:
        config = FreshDaggerConfig(
            fresh_tasks=args.fresh_tasks, rounds=args.rounds, epochs=args.epochs, seed=args.seed
        )
        distilled_prior(args.prior)  # before any planning: a wrong prior fails at once
    except (ValueError, FileNotFoundError) as error:
        raise SystemExit(f"mybot fresh-dagger: {error}") from error
    policy = fresh_dagger(args.prior, args.out, config, args.plans, args.workers)
    for entry in policy.record.training["rounds"]:
        first, last = entry["fresh_seeds"]
        print(
            f"round {entry['round']}: fresh reaches {first}-{last}, {entry['samples']} samples, "
            f"loss {entry['loss']:.4g}"
        )
    print(f"wrote {args.out}")
    return 0
