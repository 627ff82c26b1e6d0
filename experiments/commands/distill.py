"""``mybot distill``: learn a reach policy from the DDP expert on the reference-residual env.

Plans ``--tasks`` reaches of the train split (cached in ``OUT/plans/``, so a rerun with the
same ``--out`` plans nothing twice), collects the expert's closed-loop labels on and around its
plans (DART noise) and on the learner's own states (DAgger), and fits a linear-feedback-plus-MLP
policy (:mod:`mybot.agents.distillation`). Writes ``OUT/policy.pt`` and ``OUT/policy.json``;
``mybot benchmark --policy OUT`` scores it. With ``--validation-tasks K`` it also scores the
policy on the first K validation reaches against their optimum, kept in
``OUT/optimum-validation.json`` (copied from ``--validation-optimum`` or planned once, before
the fit), and writes ``OUT/validation/benchmark.json``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from mybot.agents.parallel import default_workers

TASKS, NOISE_LEVELS, DAGGER_ROUNDS, HIDDEN, EPOCHS = 1000, (0.0, 1.0, 3.0), 2, (256, 256), 25
"""The defaults of :class:`mybot.agents.distillation.DistillationConfig` (which imports torch,
so the parser does not)."""


def _floats(text: str) -> tuple[float, ...]:
    try:
        return tuple(float(part) for part in text.split(","))
    except ValueError as error:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated numbers, got {text!r}"
        ) from error


def _ints(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(part) for part in text.split(","))
    except ValueError as error:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated integers, got {text!r}"
        ) from error


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "distill",
        help="learn a reach policy from DDP plans (DART + DAgger, residual on the reference)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--out", type=Path, required=True, help="policy directory")
    parser.add_argument("--tasks", type=int, default=TASKS, help="training reaches")
    parser.add_argument("--rounds", type=int, default=DAGGER_ROUNDS, help="DAgger rounds")
    parser.add_argument(
        "--noise",
        type=_floats,
        default=NOISE_LEVELS,
        help="DART noise levels in Nm/s, one expert rollout per task each (default: 0,1,3)",
    )
    parser.add_argument("--hidden", type=_ints, default=HIDDEN, help="MLP widths")
    parser.add_argument("--epochs", type=int, default=EPOCHS, help="first-fit epochs")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--joint-range-observation",
        action="store_true",
        help="act on the env with joint_range_observation=True (the joints' distances to the "
        "task's joint-range thresholds observed too)",
    )
    parser.add_argument(
        "--plans",
        type=Path,
        default=None,
        metavar="DIR",
        help="plan cache of the training tasks, shared between runs (default: OUT/plans)",
    )
    parser.add_argument("--validation-tasks", type=int, default=0, metavar="K")
    parser.add_argument(
        "--validation-optimum",
        type=Path,
        default=None,
        metavar="JSON",
        help="a validation optimum table to copy instead of planning one",
    )
    parser.add_argument("--workers", type=int, default=default_workers(), help="planning processes")
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from mybot.agents.benchmark import benchmark_policy
    from mybot.agents.distillation import DistillationConfig, distill
    from mybot.agents.optimum import kept_optimum

    try:
        config = DistillationConfig(
            tasks=args.tasks, noise_levels=args.noise, dagger_rounds=args.rounds,
            hidden=args.hidden, epochs=args.epochs, seed=args.seed,
            joint_range_observation=args.joint_range_observation,
        )  # fmt: skip
    except ValueError as error:
        raise SystemExit(f"mybot distill: {error}") from error
    if args.workers < 1 or args.validation_tasks < 0:
        raise SystemExit("--workers must be at least 1 and --validation-tasks at least 0")
    if args.validation_optimum is not None and not args.validation_tasks:
        raise SystemExit("--validation-optimum is only read with --validation-tasks K (K >= 1)")
    table = None
    if args.validation_tasks:  # before the long fit: a bad table fails at once
        try:
            table = kept_optimum(
                args.out, "validation", args.validation_tasks, args.workers,
                args.validation_optimum,
            )  # fmt: skip
        except (ValueError, FileNotFoundError) as error:
            raise SystemExit(f"mybot distill: {error}") from error
    policy = distill(config, args.out, args.workers, plan_cache=args.plans)
    for entry in policy.record.training["rounds"]:
        print(f"round {entry['round']}: {entry['samples']} samples, loss {entry['loss']:.4g}")
    print(f"wrote {args.out}")
    if table is not None:
        result = benchmark_policy(
            policy, "validation", args.validation_tasks, policy.record.env_kwargs,
            optimum=table, label=str(args.out),
        )  # fmt: skip
        print(f"validation: {result.line()}")
        result.write(args.out / "validation")
    return 0
