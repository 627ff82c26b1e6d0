"""``mybot tune --out DIR --trials N``: W1, W2, W3 tuned by NSGA-II and CMA-ES (beyond the paper).

Runs, or continues, three Optuna studies in one storage: the NSGA-II front of torque-change
reduction against final position error, and one CMA-ES study per error budget (``--budgets``),
each to N completed trials. The storage is ``DIR/study.sqlite3`` unless ``--storage`` names
another database: rerunning the same command resumes the studies with nothing lost, and
several processes or machines running it on one database (a shared SQLite file on one machine,
PostgreSQL or MySQL across machines: ``--storage postgresql://user:pass@host/db``) share the
trials. Writes DIR/front.csv, sweep.csv (the W3-only baseline), budgets.json, tune.md, tune.png.

``--family`` tunes on the first ``--tasks`` K training reaches of ``MyBotArmReach-v1`` (mean
reduction and mean final error over them) and re-scores on the first ``--validation``
validation reaches each budget's tuned weights and the W3-only sweep's best point within it.

The trials run as units on ``--workers`` local processes or a Ray cluster (``--cluster``), in
batches of ``--batch`` trials asked at once: the trials depend on the batch, not on where they
run, so any number of workers or a cluster gives the same studies.
"""

from __future__ import annotations

import argparse
import signal
from functools import partial
from pathlib import Path

from mybot.agents.parallel import Backend, map_trials
from mybot.agents.task_splits import SPLITS, split_seeds
from mybot.experiments.commands.backend_arguments import (
    add_backend_arguments,
    backend_from_arguments,
)
from mybot.experiments.weight_tuning import (
    SWEEP_SCALES,
    TRIAL_BATCH,
    reach_tasks,
    score_weights,
    w3_sweep,
    weights_from_columns,
)
from mybot_env.task import CostWeights, Task


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "tune",
        help="tune W1, W2, W3 by evolutionary search: Pareto front and error budgets",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    parser.add_argument(
        "--trials", type=int, required=True, help="completed trials per study (in total)"
    )
    parser.add_argument(
        "--budgets", type=float, nargs="+", default=[0.01, 0.05],
        help="final-error budgets in m, one CMA-ES study each (default: %(default)s)",
    )  # fmt: skip
    parser.add_argument(
        "--storage", help="Optuna database URL (default: sqlite:///DIR/study.sqlite3)"
    )
    parser.add_argument(
        "--family", action="store_true", help="tune on training reaches, not the paper task"
    )
    parser.add_argument("--tasks", type=int, help="training reaches per trial (default: 4)")
    parser.add_argument(
        "--validation", type=int, help="validation reaches re-scoring the budgets (default: 20)"
    )
    parser.add_argument(
        "--max-iterations", type=int, default=50,
        help="per plan (default: %(default)s; the sweep's plans converge within 7)",
    )  # fmt: skip
    parser.add_argument(
        "--sweep-scales", type=float, nargs="+", default=list(SWEEP_SCALES),
        help="W3 factors of the W3-only baseline (default: 0.1 to 100, four per decade)",
    )  # fmt: skip
    parser.add_argument(
        "--seed", type=int, default=0, help="sampler seed (vary per process sharing a study)"
    )
    add_backend_arguments(parser)
    parser.add_argument(
        "--batch", type=int, default=TRIAL_BATCH,
        help="trials asked at once; at most this many run in parallel (default: %(default)s, "
        "one CMA-ES generation)",
    )  # fmt: skip
    parser.set_defaults(run=run)


def _check(args: argparse.Namespace) -> None:
    if args.trials < 1:
        raise ValueError(f"--trials must be at least 1, got {args.trials}")
    if args.max_iterations < 1:
        raise ValueError(f"--max-iterations must be at least 1, got {args.max_iterations}")
    if min(args.budgets) <= 0:
        raise ValueError(f"--budgets must be positive errors in m, got {args.budgets}")
    if args.batch < 1:
        raise ValueError(f"--batch must be at least 1, got {args.batch}")
    if min(args.sweep_scales) <= 0:
        raise ValueError(f"--sweep-scales must all be positive, got {args.sweep_scales}")
    if not args.family and (args.tasks is not None or args.validation is not None):
        raise ValueError("--tasks and --validation choose reaches: they need --family")
    for name, split in (("tasks", "train"), ("validation", "validation")):
        value = getattr(args, name)
        if value is not None and not 1 <= value <= len(SPLITS[split]):
            raise ValueError(
                f"--{name} must be between 1 and {len(SPLITS[split])} (the {split} split), "
                f"got {value}"
            )


def _interrupt(signum: int, _frame: object) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


def run(args: argparse.Namespace) -> int:
    _check(args)
    previous = signal.signal(signal.SIGTERM, _interrupt)  # `kill PID` stops as Ctrl-C does
    try:
        return _tune(args)
    finally:
        signal.signal(signal.SIGTERM, previous)


def _tune(args: argparse.Namespace) -> int:
    from sqlalchemy.exc import ArgumentError, OperationalError  # the tune extra, with Optuna

    from mybot.experiments.tuning_report import budget_entries, trial_rows, write_report
    from mybot.experiments.tuning_studies import open_storage, tune

    args.out.mkdir(parents=True, exist_ok=True)
    url = args.storage or f"sqlite:///{(args.out / 'study.sqlite3').resolve()}"
    try:
        storage = open_storage(url)
    except (ArgumentError, OperationalError, ImportError) as error:
        raise ValueError(f"--storage {url!r} is no usable database URL: {error}") from error
    if args.family:
        count = args.tasks or 4
        tasks, scope = reach_tasks(split_seeds("train", count)), f"family-train{count}"
    else:
        tasks, scope = [Task.paper()], "paper"
    with backend_from_arguments(args) as backend:  # one pool (or connection) for every step
        sweep = w3_sweep(tasks, args.sweep_scales, args.max_iterations, backend=backend)
        studies = tune(tasks, storage, args.trials, args.budgets, scope, args.max_iterations,
                       args.seed, sweep=sweep, backend=backend, batch=args.batch)  # fmt: skip
        rows = trial_rows(studies, CostWeights())
        budgets = budget_entries(rows, args.budgets)
        if args.family:
            _validate(budgets, sweep, args.validation or 20, args.max_iterations, backend)
    write_report(args.out, rows, sweep, budgets, scope, args.max_iterations)
    print((args.out / "tune.md").read_text())
    print(f"wrote {args.out} (studies in {url})")
    return 0


def _validate(
    budgets: list[dict], sweep: list[dict], count: int, max_iterations: int, backend: Backend
) -> None:
    """Add to each budget entry the scores on the first ``count`` validation reaches of its
    tuned weights (``validation``) and of the sweep's best point within it
    (``sweep_validation``), where both exist."""
    from mybot.experiments.tuning_report import best_within

    validation = tuple(reach_tasks(split_seeds("validation", count)))
    pairs = []
    for entry in budgets:
        baseline = best_within(sweep, entry["budget_m"])
        if entry["found"] and baseline is not None:
            pairs.append((entry, baseline))
    weights = [weights_from_columns(c) for entry, base in pairs for c in (entry["weights"], base)]
    trial = partial(score_weights, max_iterations=max_iterations)
    scores = iter(map_trials(trial, weights, validation, backend))
    for entry, baseline in pairs:
        entry["validation"] = next(scores).summary()
        entry["sweep_validation"] = next(scores).summary() | {"w3_scale": baseline["w3_scale"]}
