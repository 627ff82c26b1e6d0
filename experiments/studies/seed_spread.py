"""``python -m mybot.experiments.studies.seed_spread --recipe RECIPE.yml --seeds 0,1,2 --out
OUT``: how far a learning recipe's scores move with its training seed.

Runs the recipe once per seed with its ``seed`` replaced (``OUT/recipes/NAME-seed-K.yml``, run
into ``OUT/seed-K/`` by :func:`~mybot.agents.learning.recipe.run_recipe`, which scores
validation and, at its end, the test split; the plans, which no seed changes, are shared in
``OUT/plans``). Each run resumes as ``mybot learn`` does, so a rerun of the study skips what is
finished. It then reports over the seeds, for validation and test, the mean and the
interquartile mean (IQM) of the per-reach normalized score and ratio, each with a 95 %
stratified bootstrap confidence interval, as rliable does (Agarwal et al., NeurIPS 2021): a
split's scores form a (seeds x reaches) matrix; the mean is over all its entries, the IQM the
mean of their middle half (the 25 % trimmed mean); each bootstrap sample draws, for every reach
on its own (the reaches are the strata), as many seeds with replacement as were run, so the
interval tells how the statistic would move with other training seeds on the same reaches.
The intervals are the percentiles of :data:`BOOTSTRAP_REPS` samples from a generator of fixed
seed, so a rerun reports the same ones.

The bootstrap is written here with numpy rather than taken from the rliable package: its
release pins ``arch < 8`` and brings pandas, seaborn and statsmodels with it, for what here is
one index draw per matrix entry and a trimmed mean.

Writes ``OUT/spread.json`` (every run's per-reach scores and the statistics, :func:`summarize`)
and ``OUT/spread.md`` (:func:`table`).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from scipy import stats

from mybot.agents.atomic_files import write_text
from mybot.experiments.command_line import study_main
from mybot.experiments.commands.backend_arguments import (
    add_backend_arguments,
    backend_from_arguments,
)

PROG = "seed_spread"
SPLITS = ("validation", "test")
METRICS = {"normalized_score": "normalized score", "ratio": "ratio"}
"""The per-reach scores summarized, and their names in the table."""
BOOTSTRAP_REPS = 10_000
CONFIDENCE = 0.95
BOOTSTRAP_SEED = 0
"""The seed of the generator each (split, metric) bootstrap starts from."""
CHUNK = 1000
"""Bootstrap samples drawn at once (bounds the memory a split of many reaches takes)."""
SPREAD_FILE = "spread.json"
TABLE_FILE = "spread.md"


def iqm(scores: np.ndarray) -> np.ndarray:
    """The interquartile mean of each sample: the mean of the middle half of the entries of
    ``scores[k]`` (a 25 % trimmed mean, rliable's ``aggregate_iqm``), for a stack of samples
    ``(samples, seeds, reaches)``."""
    flat = scores.reshape(len(scores), -1)
    return stats.trim_mean(flat, proportiontocut=0.25, axis=1)


def mean(scores: np.ndarray) -> np.ndarray:
    """The mean of all the entries of each sample of a stack ``(samples, seeds, reaches)``."""
    return scores.reshape(len(scores), -1).mean(axis=1)


STATISTICS: dict[str, Callable[[np.ndarray], np.ndarray]] = {"mean": mean, "iqm": iqm}
"""Each statistic, of a stack of (seeds x reaches) matrices, one value per matrix."""


def stratified_resamples(scores: np.ndarray, count: int, rng: np.random.Generator) -> np.ndarray:
    """``count`` bootstrap samples of the (seeds x reaches) matrix ``scores``: in each, every
    reach's column holds as many of that column's own entries, drawn with replacement, as it
    has seeds (rliable's ``StratifiedBootstrap`` over runs)."""
    seeds, reaches = scores.shape
    drawn = rng.integers(0, seeds, size=(count, seeds, reaches))
    return scores[drawn, np.arange(reaches)]


def interval_estimates(
    scores: np.ndarray,
    reps: int = BOOTSTRAP_REPS,
    confidence: float = CONFIDENCE,
    seed: int = BOOTSTRAP_SEED,
) -> dict[str, dict[str, float]]:
    """Each statistic of :data:`STATISTICS` of the (seeds x reaches) matrix ``scores`` and the
    percentile interval of ``confidence`` of its ``reps`` stratified bootstrap samples
    (:func:`stratified_resamples` from a generator of ``seed``):
    ``{name: {"estimate", "low", "high"}}``."""
    scores = np.asarray(scores, dtype=float)
    rng = np.random.default_rng(seed)
    samples: dict[str, list[np.ndarray]] = {name: [] for name in STATISTICS}
    for start in range(0, reps, CHUNK):
        resampled = stratified_resamples(scores, min(CHUNK, reps - start), rng)
        for name, statistic in STATISTICS.items():
            samples[name].append(statistic(resampled))
    tail = (1.0 - confidence) / 2.0
    estimates = {}
    for name, statistic in STATISTICS.items():
        low, high = np.quantile(np.concatenate(samples[name]), [tail, 1.0 - tail])
        estimates[name] = {
            "estimate": float(statistic(scores[None])[0]),
            "low": float(low),
            "high": float(high),
        }
    return estimates


def summarize(record: dict[str, Any]) -> dict[str, Any]:
    """The statistics of a study's ``record`` (``spread.json`` less its ``summary``): for each
    split and metric, :func:`interval_estimates` of its (seeds x reaches) scores and each seed's
    mean."""
    bootstrap = record["bootstrap"]
    summary: dict[str, Any] = {}
    for split, scored in record["splits"].items():
        entry: dict[str, Any] = {"reaches": len(scored["reach_seeds"])}
        for metric in METRICS:
            scores = np.asarray(scored[metric], dtype=float)
            entry[metric] = interval_estimates(
                scores, bootstrap["reps"], bootstrap["confidence"], bootstrap["seed"]
            )
            entry[metric]["per_seed_mean"] = [float(row.mean()) for row in scores]
        summary[split] = entry
    return summary


def table(record: dict[str, Any]) -> str:
    """Markdown tables of a study's record: the statistics over the seeds of each split, then
    each seed's means."""
    summary, seeds = record["summary"], record["seeds"]
    percent = f"{100 * record['bootstrap']['confidence']:.0f} %"
    header = ["split", "reaches", "seeds"]
    for metric in METRICS.values():
        header += [f"{metric}: mean [{percent} CI]", f"{metric}: IQM [{percent} CI]"]
    lines = ["| " + " | ".join(header) + " |", "|---" * len(header) + "|"]
    for split, entry in summary.items():
        cells = [split, str(entry["reaches"]), str(len(seeds))]
        for metric in METRICS:
            cells += [_interval(entry[metric][name], metric) for name in STATISTICS]
        lines.append("| " + " | ".join(cells) + " |")
    header = ["training seed"]
    for split in summary:
        header += [f"{split}: {name} (mean)" for name in METRICS.values()]
    lines += ["", "| " + " | ".join(header) + " |", "|---" * len(header) + "|"]
    for k, seed in enumerate(seeds):
        cells = [str(seed)]
        for entry in summary.values():
            cells += [_format(entry[metric]["per_seed_mean"][k], metric) for metric in METRICS]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _format(value: float, metric: str) -> str:
    return f"{value:.1f}" if metric == "normalized_score" else f"{value:.4f}"


def _interval(entry: dict[str, float], metric: str) -> str:
    low, high = _format(entry["low"], metric), _format(entry["high"], metric)
    return f"{_format(entry['estimate'], metric)} [{low}, {high}]"


def parse_seeds(text: str) -> list[int]:
    """The training seeds of ``--seeds``: two or more distinct integers >= 0, comma-separated.

    Raises ``ValueError`` naming the option otherwise."""
    try:
        seeds = [int(part) for part in text.split(",")]
    except ValueError:
        seeds = []
    if len(seeds) < 2 or len(set(seeds)) < len(seeds) or min(seeds) < 0:
        raise ValueError(
            f"--seeds must be two or more distinct integers >= 0 separated by commas (e.g. "
            f"0,1,2), got {text!r}"
        )
    return seeds


def seed_recipe(text: str, name: str, seed: int) -> str:
    """The YAML of the recipe ``text`` (the file ``name``) with its ``seed`` set to ``seed``."""
    data = yaml.safe_load(text)
    data["seed"] = seed
    return f"# {name} with seed {seed} (seed_spread)\n" + yaml.safe_dump(data, sort_keys=False)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--recipe", type=Path, required=True, metavar="RECIPE.yml", help="the learning recipe"
    )
    parser.add_argument(
        "--seeds", default="0,1,2", help="comma-separated training seeds (default: 0,1,2)"
    )
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    add_backend_arguments(parser)
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")


def run(args: argparse.Namespace) -> int:
    seeds = parse_seeds(args.seeds)
    from mybot.agents.learning.recipe import load_recipe, run_recipe
    from mybot.agents.parallel import as_backend

    recipe = load_recipe(args.recipe)
    if not (recipe.validation_reaches or recipe.test_reaches):
        raise ValueError(
            f"{args.recipe} scores no split (validation_reaches and test_reaches are 0): "
            "give it one to spread"
        )
    text, out = args.recipe.read_text(), Path(args.out)
    (out / "recipes").mkdir(parents=True, exist_ok=True)
    runs = {}
    backend = as_backend(backend_from_arguments(args))
    with backend:
        for seed in seeds:
            path = out / "recipes" / f"{args.recipe.stem}-seed-{seed}.yml"
            write_text(path, seed_recipe(text, args.recipe.name, seed))
            runs[seed] = run_recipe(
                path, out / f"seed-{seed}", backend, not args.no_progress, out / "plans"
            ).scores
    record: dict[str, Any] = {
        "recipe": {"name": args.recipe.name, "content": text},
        "seeds": seeds,
        "bootstrap": {"reps": BOOTSTRAP_REPS, "confidence": CONFIDENCE, "seed": BOOTSTRAP_SEED},
        "splits": {},
    }
    for split in SPLITS:
        if split not in runs[seeds[0]]:
            continue
        results = [runs[seed][split] for seed in seeds]
        scores = [result.normalized_scores for result in results]
        if any(score is None for score in scores):
            raise ValueError(
                f"the stored optimum of the {split} split has no reference cost on some reach, "
                "so no normalized score: regenerate it with `mybot optimum`"
            )
        record["splits"][split] = {
            "reach_seeds": [task.seed for task in results[0].tasks],
            "normalized_score": [score.tolist() for score in scores],
            "ratio": [result.ratios.tolist() for result in results],
        }
    record["summary"] = summarize(record)
    write_text(out / SPREAD_FILE, json.dumps(record, indent=1) + "\n")
    write_text(out / TABLE_FILE, table(record))
    print(table(record), end="")
    print(f"wrote {out / SPREAD_FILE} and {out / TABLE_FILE}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``python -m mybot.experiments.studies.seed_spread``."""
    return study_main(PROG, __doc__, add_arguments, run, argv)


if __name__ == "__main__":
    sys.exit(main())
