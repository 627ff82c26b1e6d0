"""``mybot ensemble``: one reach policy that acts with the mean residual of several.

Each MEMBER is a ``mybot distill`` policy directory, or DIR:K for member K (from 0) of the
ensemble in DIR, all with the same env keywords and architecture (e.g. distilled with different
``--seed`` values); OUT gets ``policy.pt`` and ``policy.json`` of the ensemble
(:func:`mybot.agents.residual_policy.ensemble_policy`), which ``mybot benchmark --policy OUT``
scores like any distilled policy.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "ensemble",
        help="average the residuals of several distilled reach policies into one policy",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "members", type=Path, nargs="+", metavar="MEMBER", help="policy dirs, or DIR:K"
    )
    parser.add_argument("--out", type=Path, required=True, help="ensemble policy directory")
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from mybot.agents.residual_policy import ensemble_policy

    try:
        policy = ensemble_policy(args.members)
    except ValueError as error:
        raise SystemExit(f"mybot ensemble: {error}") from error
    policy.save(args.out)
    print(f"wrote {args.out}: the mean of {len(args.members)} policies")
    return 0
