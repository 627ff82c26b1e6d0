"""What ``mybot tune`` writes: the tuned Pareto front against the W3-only sweep, and the
weights tuned for each error budget.

Every figure of ``tune.md`` is computed from the files beside it (``front.csv``,
``sweep.csv``, ``budgets.json``) by :func:`render_markdown`, so the report can be checked
against the committed outputs without rerunning the tuning.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import optuna  # noqa: E402
from optuna.trial import TrialState  # noqa: E402

from mybot.experiments.weight_sweep import PAPER_POINT  # noqa: E402
from mybot.experiments.weight_tuning import (  # noqa: E402
    WEIGHT_GROUPS,
    factors_to_weights,
    weight_columns,
)
from mybot_env.task import CostWeights  # noqa: E402

REDUCTION = "torque_change_reduction_pct"
ERROR = "final_position_error_m"
METRIC_COLUMNS = (
    REDUCTION,
    ERROR,
    "path_length_m",
    "torque_change_total_Nm",
    "iterations",
    "status",
    "max_final_position_error_m",
)
"""The columns of ``sweep.csv`` (the W3 sweep study's) and the largest error over the tasks."""
WEIGHT_COLUMNS = tuple(group.name for group in WEIGHT_GROUPS)
FRONT_COLUMNS = (*METRIC_COLUMNS, *WEIGHT_COLUMNS, "study", "trial")
SWEEP_COLUMNS = ("w3_scale", *METRIC_COLUMNS, *WEIGHT_COLUMNS)

ERROR_LEVELS = (0.005, 0.01, 0.02, 0.05, 0.1)
"""Final errors (m) at which the tuned front is compared with the sweep."""

Row = dict[str, Any]


def non_dominated(rows: Sequence[Row]) -> list[Row]:
    """The rows no other row dominates (at least the reduction and at most the error, one of
    them strictly), ordered by error; equal points are all kept."""
    points = np.array([[row[REDUCTION], row[ERROR]] for row in rows], dtype=float).reshape(-1, 2)
    keep = []
    for i, (reduction, error) in enumerate(points):
        no_worse = (points[:, 0] >= reduction) & (points[:, 1] <= error)
        better = (points[:, 0] > reduction) | (points[:, 1] < error)
        if not np.any(no_worse & better):
            keep.append(i)
    return sorted((rows[i] for i in keep), key=lambda row: (row[ERROR], -row[REDUCTION]))


def trial_rows(studies: Sequence[optuna.Study], base: CostWeights) -> list[Row]:
    """Every completed trial of ``studies``: its scores (user attr ``score``), weights and
    origin."""
    rows = []
    for study in studies:
        for trial in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)):
            weights = weight_columns(factors_to_weights(trial.params, base))
            scores = {name: trial.user_attrs["score"][name] for name in METRIC_COLUMNS}
            rows.append(scores | weights | {"study": study.study_name, "trial": trial.number})
    return rows


def best_within(rows: Sequence[Row], budget: float) -> Row | None:
    """The row of largest reduction whose (mean) final error is at most ``budget``."""
    feasible = [row for row in rows if row[ERROR] <= budget]
    return max(feasible, key=lambda row: row[REDUCTION]) if feasible else None


def sweep_reduction_at(sweep: Sequence[Row], error: float) -> float | None:
    """The W3 sweep's reduction at ``error``, linear between its non-dominated points (None
    outside their range)."""
    front = non_dominated(sweep)
    errors = [row[ERROR] for row in front]
    if not errors[0] <= error <= errors[-1]:
        return None
    return float(np.interp(error, errors, [row[REDUCTION] for row in front]))


def margins(
    front: Sequence[Row], sweep: Sequence[Row], levels: Sequence[float] = ERROR_LEVELS
) -> list[tuple[float, float, float, float]]:
    """(error level, sweep's reduction, tuned reduction, margin) at each level the sweep
    spans; the tuned figure is a point actually evaluated (best with error <= level)."""
    out = []
    for level in levels:
        swept, tuned = sweep_reduction_at(sweep, level), best_within(front, level)
        if swept is not None and tuned is not None:
            out.append((level, swept, tuned[REDUCTION], tuned[REDUCTION] - swept))
    return out


def _write_csv(rows: Sequence[Row], columns: Sequence[str], path: Path) -> None:
    with path.open("w", newline="") as file:
        writer = csv.DictWriter(file, columns, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)


def read_csv(path: Path) -> list[Row]:
    """Rows of a ``front.csv`` or ``sweep.csv``, numbers as floats."""

    def value(text: str) -> Any:
        try:
            return float(text)
        except ValueError:
            return text

    with path.open() as file:
        return [{k: value(v) for k, v in row.items()} for row in csv.DictReader(file)]


def budget_entries(rows: Sequence[Row], budgets: Sequence[float]) -> list[dict[str, Any]]:
    """For each budget, the best trial within it (any study): its scores and weights."""
    entries = []
    for budget in budgets:
        best = best_within(rows, budget)
        entry: dict[str, Any] = {"budget_m": budget, "found": best is not None}
        if best is not None:
            entry |= {"score": {k: best[k] for k in METRIC_COLUMNS}}
            entry |= {"weights": {k: best[k] for k in WEIGHT_COLUMNS}}
            entry |= {"study": best["study"], "trial": int(best["trial"])}
        entries.append(entry)
    return entries


def write_report(
    out: Path, rows: Sequence[Row], sweep: Sequence[Row], budgets: list[dict[str, Any]],
    scope: str, max_iterations: int,
) -> None:  # fmt: skip
    """``front.csv`` (non-dominated trials), ``sweep.csv``, ``budgets.json`` (with the scope
    and the plans' ``max_iterations``), ``tune.md`` (:func:`render_markdown`) and ``tune.png``
    (:func:`plot_front`) in ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    _write_csv(non_dominated(rows), FRONT_COLUMNS, out / "front.csv")
    _write_csv(sweep, SWEEP_COLUMNS, out / "sweep.csv")
    summary = {"scope": scope, "trials": len(rows), "max_iterations": max_iterations}
    (out / "budgets.json").write_text(json.dumps(summary | {"budgets": budgets}, indent=2) + "\n")
    (out / "tune.md").write_text(render_markdown(out))
    plot_front(out, out / "tune.png")


def render_markdown(out: Path) -> str:
    """The report of the outputs in ``out``: dominance margins and the budgets' weights."""
    front, sweep = read_csv(out / "front.csv"), read_csv(out / "sweep.csv")
    summary = json.loads((out / "budgets.json").read_text())
    lines = [
        "| final error [m] | W3-only sweep: reduction [%] | tuned front [%] | margin [points] "
        "| tuned plan's solver status |",
        "|---|---|---|---|---|",
    ]
    found = margins(front, sweep)
    for level, swept, tuned, margin in found:
        status = best_within(front, level)["status"]
        lines.append(f"| {level:g} | {swept:.1f} | {tuned:.1f} | {margin:+.1f} | {status} |")
    ahead = [m for *_, m in found if m > 0]
    lines += [
        "",
        f"{summary['trials']} trials ({summary['scope']}); the tuned front has {len(front)} "
        f"non-dominated points and is ahead of the W3-only sweep at {len(ahead)} of "
        f"{len(found)} error levels"
        + (f" (by {min(ahead):.1f} to {max(ahead):.1f} points)." if ahead else "."),
        "",
    ]
    entries = [entry for entry in summary["budgets"] if entry["found"]]
    header = ["weight", "eq. (17)"] + [f"within {e['budget_m']:g} m" for e in entries]
    lines += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    base = weight_columns(CostWeights())
    for name in WEIGHT_COLUMNS:
        values = [f"{base[name]:.3g}"] + [f"{e['weights'][name]:.3g}" for e in entries]
        lines.append(f"| {name} | " + " | ".join(values) + " |")
    family = summary["scope"] != "paper"
    labels = {
        "score": "tuning tasks (mean)" if family else "",
        "validation": "validation (mean)",
        "sweep_validation": "validation (mean), W3-only sweep's pick",
    }
    paper_weights = next((row for row in sweep if row["w3_scale"] == 1.0), None)
    for split, label in labels.items():
        if not entries or not all(split in e for e in entries):
            continue
        for key, name, digits in ((REDUCTION, "reduction [%]", 1), (ERROR, "error [m]", 4)):
            values = [f"{e[split][key]:.{digits}f}" for e in entries]
            first = (
                f"{paper_weights[key]:.{digits}f}" if split == "score" and paper_weights else "-"
            )
            row = f"{name}, {label}" if label else name
            lines.append(f"| {row} | {first} | " + " | ".join(values) + " |")
    found_by = [f"{e['study']} #{e['trial']}" for e in entries]
    lines.append("| found by (study, trial) | - | " + " | ".join(found_by) + " |")
    missing = [f"{e['budget_m']:g} m" for e in summary["budgets"] if not e["found"]]
    if missing:
        lines += ["", f"No trial met the budget(s) {', '.join(missing)}."]
    return "\n".join(lines) + "\n"


def plot_front(out: Path, path: Path) -> None:
    """The tuned front beside the W3-only sweep and the paper's point (Sec. V-B)."""
    front, sweep = read_csv(out / "front.csv"), read_csv(out / "sweep.csv")
    summary = json.loads((out / "budgets.json").read_text())
    family = summary["scope"] != "paper"
    figure, axes = plt.subplots(figsize=(6.5, 4.5))
    axes.plot(
        [r[ERROR] for r in sweep], [r[REDUCTION] for r in sweep], "o-", color="tab:blue",
        label="W3 only (W3 = scale x eq. 17)",
    )  # fmt: skip
    axes.plot(
        [r[ERROR] for r in front], [r[REDUCTION] for r in front], ".-", color="tab:green",
        label="tuned W1, W2, W3 (Pareto front)",
    )  # fmt: skip
    for entry in summary["budgets"]:
        if entry["found"]:
            point = entry["score"]
            axes.plot(point[ERROR], point[REDUCTION], "s", color="tab:orange", markersize=7)
            axes.annotate(
                f"within {entry['budget_m']:g} m", (point[ERROR], point[REDUCTION]),
                textcoords="offset points", xytext=(6, -12),
            )  # fmt: skip
    if not family:
        axes.plot(PAPER_POINT[1], PAPER_POINT[0], "r*", markersize=14, label="paper (Sec. V-B)")
    axes.set(
        xlabel="final end-effector position error [m]" + (" (mean over tasks)" * family),
        ylabel="torque change reduction [%]",
        title=f"Tuned cost weights against W3 alone ({summary['scope']})",
        xscale="log",
    )
    axes.grid(alpha=0.3, which="both")
    axes.legend(loc="upper left")
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)
