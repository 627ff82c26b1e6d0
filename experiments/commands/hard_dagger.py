"""``mybot hard-dagger``: continue a reach policy with DAgger on the reaches where it meets a
joint range.

Rolls the policy (one, or an ensemble) out on ``--screen-tasks`` train reaches from train index
``--first-task`` on, takes those where it paid a joint-range cost (at most ``--hard-tasks``,
largest first), and in ``--rounds`` rounds labels every state it visits there with the DDP-MPC
expert's action and fits each member's MLP on these states and on ``--anchor-tasks`` other
screened reaches, whose labels are the member's own actions
(:mod:`mybot.agents.hard_reach_dagger`). Writes ``OUT/policy.pt`` and ``OUT/policy.json`` after
every round; ``mybot benchmark --policy OUT --split validation`` scores it.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from mybot.agents.parallel import default_workers

FIRST_TASK, SCREEN_TASKS, HARD_TASKS, ANCHOR_TASKS, ROUNDS, EPOCHS = 2500, 1600, 120, 300, 3, 10
"""The defaults of :class:`mybot.agents.hard_reach_dagger.HardReachDaggerConfig` (which imports
torch, so the parser does not)."""


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "hard-dagger",
        help="continue a reach policy with DAgger on the reaches where it meets a joint range",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--prior", type=Path, required=True, help="a residual reach policy dir (or ensemble)"
    )
    parser.add_argument("--out", type=Path, required=True, help="policy directory")
    parser.add_argument(
        "--first-task", type=int, default=FIRST_TASK, help="train index of the first screened reach"
    )
    parser.add_argument("--screen-tasks", type=int, default=SCREEN_TASKS, help="reaches screened")
    parser.add_argument("--hard-tasks", type=int, default=HARD_TASKS, help="hard reaches kept")
    parser.add_argument("--anchor-tasks", type=int, default=ANCHOR_TASKS, help="anchor reaches")
    parser.add_argument("--rounds", type=int, default=ROUNDS, help="DAgger rounds")
    parser.add_argument("--epochs", type=int, default=EPOCHS, help="fit epochs per round")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=default_workers(), help="rollout processes")
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from mybot.agents.hard_reach_dagger import HardReachDaggerConfig, hard_reach_dagger
    from mybot.agents.residual_policy import load_residual_policy

    if args.workers < 1:
        raise SystemExit("--workers must be at least 1")
    try:
        config = HardReachDaggerConfig(
            first_task=args.first_task,
            screen_tasks=args.screen_tasks,
            hard_tasks=args.hard_tasks,
            anchor_tasks=args.anchor_tasks,
            rounds=args.rounds,
            epochs=args.epochs,
            seed=args.seed,
        )
        load_residual_policy(args.prior)  # before any rollout: a wrong prior fails at once
    except ValueError as error:
        raise SystemExit(f"mybot hard-dagger: {error}") from error
    policy = hard_reach_dagger(args.prior, args.out, config, args.workers)
    training = policy.record.training
    screening = training["screening"]
    print(
        f"screened {screening['reaches']} reaches: {screening['with_joint_range_cost']} met a "
        f"joint range, mean joint-range cost {screening['mean_joint_range_cost']:.3g}"
    )
    for entry in training["rounds"]:
        print(
            f"round {entry['round']}: hard reaches' joint-range cost before the fit "
            f"{entry['hard_joint_range_cost_before']:.3g} (J {entry['hard_cost_before']:.3g}), "
            f"{entry['samples']} samples"
        )
    print(f"wrote {args.out}")
    return 0
