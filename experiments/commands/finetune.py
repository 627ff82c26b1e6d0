"""``mybot finetune``: improve a ``mybot distill`` policy by RL on the reference-residual env.

Keeps the prior frozen and trains a zero-initialized correction on top of it with Augmented
Random Search, the loss being each training reach's J / J* (J* from its DDP plan) plus a pull to
the prior's actions (:mod:`mybot.agents.fine_tuning`). ``--timesteps`` counts training env
steps. Writes OUT/policy.pt and OUT/policy.json (the best policy on the first
``--validation-tasks`` validation reaches so far; ``mybot benchmark --policy OUT`` scores it),
OUT/last/ (the final one), OUT/checkpoint.json after every iteration and, at the end,
OUT/finetune_curve.png (validation ratio against env steps, with the DDP line): the same command
again resumes (a larger ``--timesteps`` continues), other settings are refused with the reason.

The training tasks' plans come from ``--plans`` (a ``mybot distill`` plan cache, e.g.
PRIOR/plans); tasks missing there are planned and stored (slow). The validation optimum is
read from ``--validation-optimum`` or OUT/optimum-validation.json, else planned once into it.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from mybot.agents.parallel import default_workers

_SETTINGS = {
    "timesteps": (int, "training env steps"),
    "validation_tasks": (int, "first validation reaches that select the kept policy"),
    "validation_every": (int, "iterations between validation scores"),
    "directions": (int, "ARS directions per iteration"),
    "top_directions": (int, "best directions the step uses"),
    "tasks_per_iteration": (int, "train reaches per direction and sign"),
    "noise": (float, "ARS sigma (theta units)"),
    "step_size": (float, "ARS step size"),
    "prior_pull": (float, "lambda of the pull to the prior's actions"),
    "seed": (int, "random seed"),
}
"""FineTuningConfig's settings as options; unset ones keep the config's defaults (the
config is imported only when the command runs: no torch on ``mybot --help``)."""


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "finetune",
        help="improve a distilled reach policy by residual random search (keeps the prior)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--prior", type=Path, required=True, help="a `mybot distill` policy dir")
    parser.add_argument("--out", type=Path, required=True, help="fine-tuned policy directory")
    parser.add_argument("--plans", type=Path, default=None, help="plan cache (default PRIOR/plans)")
    parser.add_argument("--train-tasks", type=int, default=300, help="first train reaches used")
    parser.add_argument("--validation-optimum", type=Path, default=None, metavar="JSON")
    for name, (kind, text) in _SETTINGS.items():
        option = "--" + name.replace("_", "-")
        parser.add_argument(option, type=kind, default=None, help=f"{text} (default: the config's)")
    parser.add_argument("--workers", type=int, default=default_workers(), help="planning processes")
    parser.add_argument("--no-progress", action="store_true")
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from mybot.agents.distillation import load_or_plan
    from mybot.agents.fine_tuning import FineTuningConfig, fine_tune
    from mybot.agents.optimum import kept_optimum
    from mybot.agents.residual_policy import is_residual_policy_dir
    from mybot.agents.task_splits import split_seeds

    settings = {name: getattr(args, name) for name in _SETTINGS}
    try:
        config = FineTuningConfig(**{k: v for k, v in settings.items() if v is not None})
        if not is_residual_policy_dir(args.prior):
            raise ValueError(f"--prior {args.prior} holds no policy.pt and policy.json")
        if args.workers < 1:
            raise ValueError(f"--workers must be at least 1, got {args.workers}")
        train_seeds = split_seeds("train", args.train_tasks)
        plans = load_or_plan(train_seeds, args.plans or args.prior / "plans", args.workers)
        table = kept_optimum(
            args.out, "validation", config.validation_tasks, args.workers,
            args.validation_optimum,
        )  # fmt: skip
        state = fine_tune(
            args.prior, args.out, config,
            [p.seed for p in plans], [p.cost for p in plans],
            [t.seed for t in table.tasks], [t.cost for t in table.tasks],
            progress=not args.no_progress,
        )  # fmt: skip
    except (ValueError, FileNotFoundError) as error:
        raise SystemExit(f"mybot finetune: {error}") from error
    except KeyboardInterrupt:
        print(
            f"interrupted; {args.out / 'checkpoint.json'} holds the last finished iteration: "
            "rerun the same command to resume",
            file=sys.stderr,
        )
        return 130
    for entry in state["history"]:
        print(
            f"env steps {entry['env_steps']:>8}: validation mean ratio {entry['mean_ratio']:.4f}"
            f", median {entry['median_ratio']:.4f}, max {entry['max_ratio']:.3f}"
        )
    from mybot.experiments.fine_tuning_curve import CURVE_FILE, plot_fine_tuning_curve

    curve = plot_fine_tuning_curve(state["history"], args.out / CURVE_FILE)
    print(f"best validation mean ratio {state['best_ratio']:.4f}; wrote {args.out} and {curve}")
    return 0
