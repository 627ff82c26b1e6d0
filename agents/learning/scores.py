"""What a learning run reports at its end: the test split scored once, on the finished policy
alone (:func:`score_test`), and the validation and test rows side by side
(:func:`write_scores`, :func:`scores_table`).

:func:`score_test` takes the saved policy directory and nothing learned, so nothing a recipe
chose can depend on the test split (the protocol of :mod:`mybot.agents.task_splits`).
"""

from __future__ import annotations

import json
from pathlib import Path

from mybot.agents.atomic_files import write_text
from mybot.agents.benchmark import BenchmarkResult, benchmark_policy
from mybot.agents.parallel import Backend
from mybot.agents.policies import RunPolicy
from mybot.agents.training.artifacts import RunRecord

TEST_DIR = "test"
SCORES_FILE = "scores.json"
SCORES_TABLE = "scores.md"


def score_test(
    policy: Path | str,
    count: int | None = None,
    backend: Backend | int = 1,
    progress: bool = True,
) -> BenchmarkResult:
    """Score the finished policy directory ``policy`` (``model.zip`` and ``run.json``, read
    through :class:`~mybot.agents.policies.RunPolicy`) on the first ``count`` test reaches (all
    by default) into ``POLICY/test/``: the final step of
    :func:`~mybot.agents.learning.recipe.run_recipe`, the one that reads the test split. Each
    scored reach is kept in ``POLICY/test/units``, so a rerun scores only the missing ones.

    The label of the scores is the recipe's name that ``run.json`` records (else the
    directory's name), as on the validation benchmark.

    Raises ``ValueError`` for a directory without a policy or a ``count`` out of range."""
    policy = Path(policy)
    factory = RunPolicy(policy)
    recipe = RunRecord.read(policy).built_by.get("recipe", {}).get("name")
    label = policy.name if recipe is None else f"{Path(recipe).stem} ({recipe})"
    result = benchmark_policy(
        factory, "test", count, factory.env_kwargs(), backend, progress=progress, label=label,
        store=policy / TEST_DIR / "units",
    )  # fmt: skip
    result.write(policy / TEST_DIR)
    return result


SCORES_COLUMNS = (
    "split", "tasks", "normalized score mean", "mean ratio", "median", "p90", "p99", "success",
    "success within 1 cm",
)  # fmt: skip
"""The columns of :func:`scores_table`."""


def scores_table(results: dict[str, BenchmarkResult]) -> str:
    """A markdown table of one row per split of ``results`` (:data:`SCORES_COLUMNS`)."""
    lines = ["| " + " | ".join(SCORES_COLUMNS) + " |", "|---" * len(SCORES_COLUMNS) + "|"]
    for split, result in results.items():
        s = result.summary()
        score = s.get("mean_normalized_score")
        cells = [
            split, str(len(result.tasks)), "n/a" if score is None else f"{score:.1f}",
            f"{s['mean_ratio']:.4f}", f"{s['median_ratio']:.4f}", f"{s['p90_ratio']:.4f}",
            f"{s['p99_ratio']:.4f}", f"{100 * s['success_rate']:.1f} %",
            f"{100 * s['success_rate_1cm']:.1f} %",
        ]  # fmt: skip
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_scores(out: Path, results: dict[str, BenchmarkResult]) -> list[Path]:
    """``OUT/scores.json`` (each split's task count and summary) and ``OUT/scores.md``
    (:func:`scores_table`), beside the policy rather than in its ``run.json``, whose bytes
    name the policy (:meth:`~mybot.agents.policies.RunPolicy.digest`)."""
    record = {
        split: {"tasks_count": len(result.tasks), **result.summary()}
        for split, result in results.items()
    }
    written = []
    for name, text in (
        (SCORES_FILE, json.dumps(record, indent=1) + "\n"),
        (SCORES_TABLE, scores_table(results)),
    ):
        write_text(out / name, text)
        written.append(out / name)
    return written
