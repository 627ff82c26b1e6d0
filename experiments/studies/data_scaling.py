"""The data-scaling curve of the distilled reach policy: test ratio against expert episodes.

For each number of training reaches N, :func:`run_scaling` distills a policy from the first N
reaches of the train split (a learning recipe of the distill stage alone, ``OUT/tasks-N.yml``,
run by :func:`mybot.agents.learning.recipe.run_recipe`, all runs sharing one plan cache) and
scores it on the test split against the stored optimum
(:func:`mybot.agents.benchmark.benchmark_policy`). A run resumes where it stopped and a scored
one (its ``OUT/tasks-N/test/benchmark.json``) is not scored again, so an interrupted curve
resumes where it stopped.
"""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib
import yaml

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from mybot.agents.benchmark import BENCHMARK_FILE, benchmark_policy  # noqa: E402
from mybot.agents.learning.recipe import run_recipe  # noqa: E402
from mybot.agents.policies import RunPolicy  # noqa: E402

SCALING_FILE = "scaling.json"
SCALING_PLOT = "scaling.png"


def run_scaling(
    task_counts: list[int],
    out: Path,
    dagger_rounds: int | None = None,
    workers: int = 1,
) -> list[dict[str, float]]:
    """Distill (with ``dagger_rounds`` DAgger rounds; None: the recipe's default) and
    benchmark one policy per entry of ``task_counts``; write the curve.

    Returns one summary per count (``tasks`` and the benchmark's mean, median and p90 ratio
    and success rate), also written to ``OUT/scaling.json`` and plotted in ``OUT/scaling.png``.
    """
    if not task_counts or min(task_counts) < 1:
        raise ValueError(f"task_counts must be one or more positive integers, got {task_counts}")
    out.mkdir(parents=True, exist_ok=True)
    points = []
    for count in sorted(set(task_counts)):
        run = out / f"tasks-{count}"
        scored = run / "test" / BENCHMARK_FILE
        if not scored.is_file():
            distill = {"reaches": count}
            if dagger_rounds is not None:
                distill["dagger_rounds"] = dagger_rounds
            recipe = out / f"tasks-{count}.yml"
            recipe.write_text(yaml.safe_dump({"distill": distill, "validation_reaches": 0}))
            learned = run_recipe(recipe, run, workers, plan_cache=out / "plans")
            factory = RunPolicy(learned.policy)
            result = benchmark_policy(
                factory, "test", env_kwargs=factory.env_kwargs(), backend=workers,
                label=f"distilled, {count} reaches",
            )  # fmt: skip
            result.write(run / "test")
        summary = json.loads(scored.read_text())
        points.append(
            {"tasks": count}
            | {key: summary[key] for key in ("mean_ratio", "median_ratio", "p90_ratio")}
            | {"success_rate": summary["success_rate"]}
        )
    (out / SCALING_FILE).write_text(json.dumps(points, indent=2) + "\n")
    plot_scaling(points, out / SCALING_PLOT)
    return points


def plot_scaling(points: list[dict[str, float]], path: Path) -> Path:
    """Mean, median and p90 test ratio against training reaches, with the DDP optimum's line."""
    tasks = [p["tasks"] for p in points]
    figure, (ratios, success) = plt.subplots(1, 2, figsize=(10, 4))
    for key, style in (("mean_ratio", "o-"), ("median_ratio", "s--"), ("p90_ratio", "^:")):
        ratios.plot(tasks, [p[key] for p in points], style, label=key.replace("_", " "))
    ratios.axhline(1.0, color="k", lw=1, label="DDP optimum")
    ratios.set(xscale="log", yscale="log", xlabel="expert episodes (training reaches)",
               ylabel="J_policy / J_DDP on the test split")  # fmt: skip
    ratios.legend()
    success.plot(tasks, [100 * p["success_rate"] for p in points], "o-")
    success.set(xscale="log", xlabel="expert episodes (training reaches)",
                ylabel="success (final error <= 1 cm), %", ylim=(0, 105))  # fmt: skip
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)
    return path
