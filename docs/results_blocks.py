"""The generated parts of docs/results.md: blocks between marker comments, filled from outputs.

A block is the text between ``<!-- NAME -->`` and ``<!-- /NAME -->`` on lines of their own.
``make docs`` runs ``mybot reproduce``, the W3 sweep study and ``mybot viapoint`` into
``results/docs`` and then this script, which copies the figures into ``docs/figures``, the
comparison report of a finished comparison study (if ``--compare`` names one) into
``docs/results/compare``, the outputs of a finished ``mybot tune`` (``--tune``,
``--tune-family``) into ``docs/results/tune`` and ``docs/results/tune-family``, the curve of a
finished scaling study (``--scaling``) into ``docs/results/scaling``, the curve of a finished
from-scratch study (``--scratch``) into ``docs/results/scratch`` and ``docs/figures``, the
record of a finished robustness study (``--robustness``) into ``docs/results/robustness`` and
``docs/figures``, the record of a finished seed-spread study (``--seed-spread``) into
``docs/results/seed-spread``, draws the
ratio distributions of the committed benchmarks (``docs/figures/reach_ratios.png``), and
rewrites every block of ``docs/results.md`` from them, the benchmark tables from the committed
``mybot benchmark`` outputs under ``docs/results/benchmark``, ``docs/results/validation`` and
``docs/results/fresh``.
``tests/test_docs.py`` checks that the blocks equal a rerun (the paper task and the sweep are
fast) or the committed reports (training and tuning take minutes, so the tests do not retrain
or retune).

Usage: ``python docs/results_blocks.py [--results results/docs] [--compare results/compare]
[--tune results/tune] [--tune-family results/tune-family] [--scaling results/scaling]
[--scratch results/scratch] [--robustness results/robustness]
[--seed-spread results/seed-spread]``.
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "docs" / "results.md"
FIGURES = ROOT / "docs" / "figures"
COMPARE_REPORT = ROOT / "docs" / "results" / "compare" / "comparison.md"
TUNE_RESULTS = {
    "tune": ROOT / "docs" / "results" / "tune",
    "tune:family": ROOT / "docs" / "results" / "tune-family",
}
"""Each tuning block and the ``--out`` of its ``mybot tune`` run (the paper task, ``--family``),
less the study database."""
TUNE_FILES = ("front.csv", "sweep.csv", "budgets.json", "tune.md")
BENCHMARK_RESULTS = ROOT / "docs" / "results" / "benchmark"
"""One folder per policy, each the ``--out`` of a ``mybot benchmark`` run on the test split."""
VALIDATION_RESULTS = ROOT / "docs" / "results" / "validation"
"""Likewise on the validation split (``--split validation``)."""
FRESH_RESULTS = ROOT / "docs" / "results" / "fresh"
"""Likewise on the fresh split (``--split fresh``), reaches outside every other split."""
SCALING_RESULTS = ROOT / "docs" / "results" / "scaling" / "scaling.json"
"""The ``scaling.json`` of a finished scaling study (``mybot.experiments.studies.scaling``)."""
SCRATCH_RESULTS = ROOT / "docs" / "results" / "scratch" / "curve.json"
"""The ``curve.json`` of a finished from-scratch study (``mybot.experiments.studies.scratch``)."""
ROBUSTNESS_RESULTS = ROOT / "docs" / "results" / "robustness" / "robustness.json"
"""The record of a finished robustness study (``mybot.experiments.studies.robustness``)."""
SEED_SPREAD_RESULTS = ROOT / "docs" / "results" / "seed-spread" / "spread.json"
"""The record of a finished seed-spread study (``mybot.experiments.studies.seed_spread``)."""
AMORTIZATION_RESULTS = ROOT / "docs" / "results" / "amortization" / "amortization.json"
"""The ``--out`` of ``benchmarks/bench_amortization.py``: time to the first action, per step."""
RATIO_FIGURE = FIGURES / "reach_ratios.png"
"""The per-task ratio distributions of the committed benchmarks of policies (not the DDP's)."""

FIGURE_SOURCES = {
    "fig3_paths.png": "reproduce",
    "fig4_position_error.png": "reproduce",
    "fig5_torques.png": "reproduce",
    "fig6_snapshots.png": "reproduce",
    "sweep.png": "sweep",
    "viapoint_fig3_paths.png": "viapoint",
    "viapoint_fig4_position_error.png": "viapoint",
    "learning_curves.png": "compare",
    "tune.png": "tune",
    "scaling.png": "scaling",
    "scratch_curve.png": "scratch",
    "robustness.png": "robustness",
}
"""Each figure docs/results.md shows, and the run (RUNS) whose output folder holds it."""

RUNS = {
    "compare": "python -m mybot.experiments.studies.compare",
    "scaling": "python -m mybot.experiments.studies.scaling",
    "scratch": "python -m mybot.experiments.studies.scratch",
    "robustness": "python -m mybot.experiments.studies.robustness",
    "seed-spread": "python -m mybot.experiments.studies.seed_spread",
    "tune": "mybot tune",
    "tune:family": "mybot tune --family",
}
"""The command that writes each optional input's folder (``--out DIR``)."""

METRICS_PARAGRAPHS = ("reproduce:metrics", "reproduce:summary", "reproduce:timing")
"""The blank-line separated paragraphs of ``metrics.md``, in order, and their blocks."""


def _pattern(name: str) -> re.Pattern[str]:
    marker = re.escape(name)
    return re.compile(rf"^<!-- {marker} -->\n(.*?)^<!-- /{marker} -->$", re.DOTALL | re.MULTILINE)


def read_block(text: str, name: str) -> str:
    """The content of block ``name`` in ``text``; a clear error if it is missing or repeated."""
    matches = _pattern(name).findall(text)
    if len(matches) != 1:
        raise ValueError(
            f"expected one block <!-- {name} --> ... <!-- /{name} --> on lines of their own, "
            f"found {len(matches)}"
        )
    return matches[0]


def replace_block(text: str, name: str, content: str) -> str:
    """``text`` with block ``name`` holding ``content`` (which must end with a newline)."""
    read_block(text, name)  # exactly one, or a clear error
    if not content.endswith("\n"):
        raise ValueError(f"the content of block {name!r} must end with a newline")
    return _pattern(name).sub(
        lambda _: f"<!-- {name} -->\n{content}<!-- /{name} -->", text, count=1
    )


def metrics_paragraphs(metrics_md: str) -> dict[str, str]:
    """``metrics.md`` of ``mybot reproduce`` split into its blocks (see METRICS_PARAGRAPHS)."""
    paragraphs = [p.strip("\n") + "\n" for p in metrics_md.strip("\n").split("\n\n")]
    if len(paragraphs) != len(METRICS_PARAGRAPHS):
        raise ValueError(
            f"metrics.md should have {len(METRICS_PARAGRAPHS)} paragraphs (table, summary, "
            f"timing), found {len(paragraphs)}: rerun mybot reproduce"
        )
    return dict(zip(METRICS_PARAGRAPHS, paragraphs, strict=True))


def robustness_table(path: Path = ROBUSTNESS_RESULTS) -> str:
    """The robustness study's tables, from its record (the study's own ``robustness.md``)."""
    from mybot.experiments.studies import robustness

    record = json.loads(path.read_text())
    return robustness.table(record["summary"], record["units"])


def seed_spread_table(path: Path = SEED_SPREAD_RESULTS) -> str:
    """The seed-spread study's tables, from its record (the study's own ``spread.md``)."""
    from mybot.experiments.studies import seed_spread

    return seed_spread.table(json.loads(path.read_text()))


def scaling_table(path: Path = SCALING_RESULTS) -> str:
    """A markdown table of a scaling study's curve (test ratio against training reaches)."""
    rows = [
        "| expert episodes (training reaches) | mean ratio | median | p90 | success (<= 1 cm) |",
        "|---|---|---|---|---|",
    ]
    for point in json.loads(path.read_text()):
        rows.append(
            f"| {point['tasks']} | {point['mean_ratio']:.3f} | {point['median_ratio']:.3f} | "
            f"{point['p90_ratio']:.3f} | {100 * point['success_rate']:.0f} % |"
        )
    return "\n".join(rows) + "\n"


BENCHMARK_COLUMNS = (
    "tasks | normalized score (mean) | (median) | mean ratio | median | p90 | p99 | max | "
    "success | success (<= 1 cm)"
)
"""The columns of a benchmark row after the policy's (:func:`_summary_row`)."""


def benchmark_table(directory: Path = BENCHMARK_RESULTS, split: str = "test") -> str:
    """A markdown table of the ``benchmark.json`` of every folder in ``directory``."""
    lines = [
        f"| policy ({split} split) | {BENCHMARK_COLUMNS} |",
        "|---" * (BENCHMARK_COLUMNS.count("|") + 2) + "|",
    ]
    for path in sorted(directory.glob("*/benchmark.json")):
        lines.append(_summary_row(json.loads(path.read_text())))
    return "\n".join(lines) + "\n"


def _summary_row(result: dict) -> str:
    """A benchmark's row of :data:`BENCHMARK_COLUMNS`: a run on the split's first tasks alone
    says so in its tasks cell."""
    from mybot.agents.task_splits import SPLITS

    count, size = result["tasks_count"], len(SPLITS[result["split"]])
    tasks = f"{count}" if count == size else f"first {count} of {size:,}"
    return (
        f"| {result['policy']['label']} | {tasks} | "
        f"{result['mean_normalized_score']:.1f} | {result['median_normalized_score']:.1f} | "
        f"{result['mean_ratio']:.4f} | {result['median_ratio']:.4f} | "
        f"{result['p90_ratio']:.4f} | {result['p99_ratio']:.4f} | {result['max_ratio']:.4f} | "
        f"{100 * result['success_rate']:.1f} % | {100 * result['success_rate_1cm']:.1f} % |"
    )


def excess_table(directory: Path = BENCHMARK_RESULTS) -> str:
    """A markdown table of where each committed policy's mean ratio exceeds 1, by term of J
    (``excess_by_term`` of its ``benchmark.json``), but the DDP expert's."""
    from mybot.agents.learning.rollout import COST_TERMS

    terms = [term for term in COST_TERMS if term != "via_point"]  # reaches have no via points
    lines = [
        "| policy (test split) | mean ratio - 1 | " + " | ".join(terms) + " |",
        "|---" * (len(terms) + 2) + "|",
    ]
    for path in sorted(directory.glob("*/benchmark.json")):
        result = json.loads(path.read_text())
        if result["policy"]["label"].startswith("DDP expert"):
            continue
        excess = result["excess_by_term"]
        cells = " | ".join(f"{excess[term]:+.4f}" for term in terms)
        lines.append(f"| {result['policy']['label']} | {result['mean_ratio'] - 1:.4f} | {cells} |")
    return "\n".join(lines) + "\n"


def validation_table(directory: Path = VALIDATION_RESULTS) -> str:
    """A markdown table of the committed ``mybot benchmark --split validation`` outputs: the
    runs a policy was chosen among, with the joint-range part of their excess."""
    lines = [
        f"| policy (validation split) | {BENCHMARK_COLUMNS} | joint-range excess |",
        "|---" * (BENCHMARK_COLUMNS.count("|") + 3) + "|",
    ]
    for path in sorted(directory.glob("*/benchmark.json")):
        result = json.loads(path.read_text())
        lines.append(f"{_summary_row(result)} {result['excess_by_term']['joint_range']:+.4f} |")
    return "\n".join(lines) + "\n"


def amortization_table(path: Path = AMORTIZATION_RESULTS) -> str:
    """The markdown table of a ``bench_amortization.py`` run's ``amortization.json``."""
    rows = [
        "| controller | first action | per step (median) | per step (p99) |",
        "|---|---|---|---|",
    ]
    for row in json.loads(path.read_text())["rows"]:
        rows.append(
            f"| {row['controller']} | {_ms(row['first_action_ms'])} | "
            f"{_ms(row['per_step_median_ms'])} | {_ms(row['per_step_p99_ms'])} |"
        )
    return "\n".join(rows) + "\n"


def _ms(value: float) -> str:
    """Milliseconds to 3 significant digits, in whole milliseconds from 100 ms on."""
    return f"{value:.3g} ms" if value < 100 else f"{value:.0f} ms"


def ratio_figure(directory: Path = BENCHMARK_RESULTS, path: Path = RATIO_FIGURE) -> Path:
    """The ratio distributions of every committed benchmark in ``directory`` but the DDP
    expert's (whose ratios are 1 by construction) in one figure."""
    from mybot.agents.benchmark import BenchmarkResult, plot_ratio_distribution

    results = {}
    for file in sorted(directory.glob("*/benchmark.json")):
        result = BenchmarkResult.read(file)
        if not result.policy["label"].startswith("DDP expert"):
            results[result.policy["label"]] = result
    return plot_ratio_distribution(results, path)


def update(
    results: Path,
    compare: Path | None,
    tune: Path | None = None,
    family: Path | None = None,
    scaling: Path | None = None,
    scratch: Path | None = None,
    robustness: Path | None = None,
    spread: Path | None = None,
) -> None:
    """Copy figures and the comparison and tuning reports into docs/, then rewrite the blocks
    of docs/results.md."""
    sources = {
        "reproduce": results / "reproduce",
        "sweep": results / "sweep",
        "viapoint": results / "viapoint",
    }
    reports = (
        ("compare", compare, COMPARE_REPORT),
        ("scaling", scaling, SCALING_RESULTS),
        ("scratch", scratch, SCRATCH_RESULTS),
        ("robustness", robustness, ROBUSTNESS_RESULTS),
        ("seed-spread", spread, SEED_SPREAD_RESULTS),
    )
    for command, run, report in reports:  # one file of each finished run into docs/results
        if run is None:
            continue
        if not (run / report.name).exists():
            raise SystemExit(f"{run} has no {report.name}: run {RUNS[command]} --out {run}")
        sources[command] = run
        report.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(run / report.name, report)
    for block, run in (("tune", tune), ("tune:family", family)):
        if run is None:
            continue
        if not (run / "tune.md").exists():
            raise SystemExit(f"{run} has no tune.md: run {RUNS[block]} --out {run}")
        sources[block] = run
        TUNE_RESULTS[block].mkdir(parents=True, exist_ok=True)
        for name in TUNE_FILES:
            shutil.copyfile(run / name, TUNE_RESULTS[block] / name)
    for figure, command in FIGURE_SOURCES.items():
        if command in sources:
            shutil.copyfile(sources[command] / figure, FIGURES / figure)
    ratio_figure()
    text = RESULTS.read_text()
    blocks = metrics_paragraphs((sources["reproduce"] / "metrics.md").read_text())
    blocks["sweep"] = (sources["sweep"] / "sweep.md").read_text()
    blocks["viapoint"] = (sources["viapoint"] / "viapoint.md").read_text()
    blocks["compare"] = COMPARE_REPORT.read_text()
    blocks["benchmark:expert"] = benchmark_table()
    blocks["benchmark:excess"] = excess_table()
    blocks["benchmark:validation"] = validation_table()
    blocks["benchmark:fresh"] = benchmark_table(FRESH_RESULTS, "fresh")
    blocks["amortization"] = amortization_table()
    for block, directory in TUNE_RESULTS.items():
        blocks[block] = (directory / "tune.md").read_text()
    blocks["scaling"] = scaling_table()
    blocks["robustness"] = robustness_table()
    blocks["seed-spread"] = seed_spread_table()
    for name, content in blocks.items():
        text = replace_block(text, name, content)
    RESULTS.write_text(text)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--results", type=Path, default=ROOT / "results" / "docs")
    parser.add_argument("--compare", type=Path, default=None)
    parser.add_argument("--tune", type=Path, default=None)
    parser.add_argument("--tune-family", type=Path, default=None)
    parser.add_argument("--scaling", type=Path, default=None)
    parser.add_argument("--scratch", type=Path, default=None)
    parser.add_argument("--robustness", type=Path, default=None)
    parser.add_argument("--seed-spread", type=Path, default=None)
    args = parser.parse_args()
    update(
        args.results,
        args.compare,
        args.tune,
        args.tune_family,
        args.scaling,
        args.scratch,
        args.robustness,
        args.seed_spread,
    )
    print(f"updated {RESULTS} and {FIGURES}")


if __name__ == "__main__":
    main()
