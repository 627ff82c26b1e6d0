"""The numbers of docs/results.md are the code's: its generated blocks equal a rerun or a
committed report, and its prose quotes the committed reports.

Also: every repository path that the README, a page of docs/ or a docstring names exists, and
nothing cites the design notes, the shared folder or an issue tracker.
"""

import ast
import importlib.util
import json
import re
from pathlib import Path

import pytest

from mybot.experiments.commands.reproduce import PRESETS, metrics_summary, metrics_table
from mybot.experiments.paper_experiment import PAPER_QUOTES, PAPER_REPORTED, run_preset
from mybot.experiments.tuning_report import margins, read_csv, render_markdown
from mybot.experiments.via_point_experiment import run_via_point, via_point_task
from mybot.experiments.weight_sweep import DEFAULT_SCALES, sweep_torque_rate_weight, write_sweep
from mybot.experiments.weight_tuning import score_weights, weights_from_columns
from mybot_env.task import Task

ROOT = Path(__file__).resolve().parent.parent
README_TEXT = (ROOT / "README.md").read_text()
SPEC = importlib.util.spec_from_file_location("results_blocks", ROOT / "docs" / "results_blocks.py")
blocks = importlib.util.module_from_spec(SPEC)
SPEC.loader.exec_module(blocks)
RESULTS_TEXT = blocks.RESULTS.read_text()
DOC_PAGES = sorted((ROOT / "docs").glob("*.md"))
CHECKED_BLOCKS = {
    "reproduce:metrics", "reproduce:summary", "reproduce:timing", "sweep", "viapoint", "compare",
    "benchmark:expert", "benchmark:excess", "benchmark:validation", "amortization", "tune",
    "tune:family", "scaling",
}  # fmt: skip
"""The blocks of docs/results.md that the tests below check."""
MARKER = re.compile(r"^<!-- ([\w:-]+) -->$", re.MULTILINE)

PYTHON_FILES = sorted(
    path
    for path in ROOT.rglob("*.py")
    if not {".venv", "build", "results", "runs"} & set(path.relative_to(ROOT).parts)
)


@pytest.fixture(scope="module")
def paper_runs(model, paper_reference):
    """Both presets on the full paper task (the paper preset takes a few seconds)."""
    return {p: run_preset(model, paper_reference, p, progress=False) for p in PRESETS}


def test_results_has_exactly_the_checked_blocks_and_the_readme_none():
    assert set(MARKER.findall(RESULTS_TEXT)) == CHECKED_BLOCKS
    assert not MARKER.findall(README_TEXT)  # the README is a guide; results live in docs/


def test_results_paper_table_and_summary_equal_a_rerun(paper_runs):
    assert blocks.read_block(RESULTS_TEXT, "reproduce:metrics") == metrics_table(paper_runs)
    assert blocks.read_block(RESULTS_TEXT, "reproduce:summary") == metrics_summary(paper_runs)
    assert "machine-dependent" in blocks.read_block(RESULTS_TEXT, "reproduce:timing")


def test_the_optimum_agrees_with_the_paper_within_its_own_tolerance(paper_runs):
    """Sec. V-B: about 20 % less torque change (we accept 10-30 %), a final error of order
    0.05 m at most, and a shorter path than the reference."""
    for run in paper_runs.values():
        assert 10.0 <= run.torque_change_reduction_pct <= 30.0
        assert run.optimized_metrics.final_position_error < 2 * 0.05
        assert run.optimized_metrics.path_length < run.reference_metrics.path_length
    paper, default = paper_runs["paper"].result.cost, paper_runs["default"].result.cost
    assert paper == pytest.approx(default, rel=1e-4)  # both presets reach the same optimum


def test_paper_reported_figures_are_the_numbers_of_the_quoted_sentences():
    assert PAPER_QUOTES.keys() == PAPER_REPORTED.keys()
    for key, value in PAPER_REPORTED.items():
        if isinstance(value, str):
            assert value.split()[0] in PAPER_QUOTES[key]  # "shorter"
        else:
            numbers = [float(n) for n in re.findall(r"\d+(?:\.\d+)?", PAPER_QUOTES[key])]
            assert value in numbers, (key, PAPER_QUOTES[key])


def test_results_sweep_equals_a_rerun(model, paper_reference, tmp_path):
    points = sweep_torque_rate_weight(model, paper_reference, DEFAULT_SCALES, progress=False)
    write_sweep(points, tmp_path)
    assert blocks.read_block(RESULTS_TEXT, "sweep") == (tmp_path / "sweep.md").read_text()


def test_results_via_point_table_equals_a_rerun(model):
    """The table is ``mybot viapoint``'s on MyBotArmViaPoint-v1's seed 0, a draw that
    is the same on every CPU (v0's drew three via points on an AMD EPYC without AVX-512 where it
    drew two on an AVX-512 machine)."""
    run = run_via_point(model, via_point_task(seed=0), progress=False)
    assert blocks.read_block(RESULTS_TEXT, "viapoint") == run.table()


def test_results_comparison_table_is_the_committed_report():
    report = blocks.COMPARE_REPORT.read_text()
    assert report.startswith("| policy | J | W3 term |")  # the format the compare study writes
    assert blocks.read_block(RESULTS_TEXT, "compare") == report


def test_results_prose_quotes_the_committed_comparison():
    """The discussion under the table cites the report's gap of PPO fine-tuned after cloning."""
    rows = {
        line.split(" | ")[0].strip("| "): line.split(" | ")
        for line in blocks.COMPARE_REPORT.read_text().splitlines()[2:]
    }
    gap = float(rows["PPO bc + RL"][5])
    assert f"{gap:.1f} % above the optimum" in RESULTS_TEXT


def test_results_prose_quotes_the_committed_benchmarks_and_scratch_curve():
    """The shipped policy's test row, its validation row and the from-scratch curve as the text
    quotes them are the committed ``mybot benchmark`` outputs and study curve."""
    text = " ".join(RESULTS_TEXT.split())
    test = json.loads((blocks.BENCHMARK_RESULTS / "reach-best" / "benchmark.json").read_text())
    assert test["success_rate"] == 1.0 and test["mean_ratio"] <= 1.10
    assert (
        f"mean {test['mean_ratio']:.4f}, median {test['median_ratio']:.4f}, p90 "
        f"{test['p90_ratio']:.4f}" in text
    )
    validation = json.loads(
        (blocks.VALIDATION_RESULTS / "reach-best" / "benchmark.json").read_text()
    )
    beyond = sum(task["final_error"] > 0.01 for task in validation["tasks"])
    assert f"{beyond} of the {len(validation['tasks'])} end beyond 1 cm" in text
    history = json.loads(blocks.SCRATCH_RESULTS.read_text())["history"]
    best = min(history, key=lambda entry: entry["mean_ratio"])
    assert f"Its best validation mean ratio is {best['mean_ratio']:.1f}" in text
    assert f"from {history[0]['mean_ratio']:.1f} at {history[0]['env_steps']:,}" in text
    scratch = json.loads(
        (blocks.BENCHMARK_RESULTS / "reach-ppo-scratch" / "benchmark.json").read_text()
    )
    assert f"it is {scratch['mean_ratio']:.1f} times the optimum" in text


def test_results_figures_come_from_the_commands():
    shown = set(re.findall(r"!\[[^\]]*\]\(figures/([^)]+)\)", RESULTS_TEXT))
    assert shown == set(blocks.FIGURE_SOURCES) | {blocks.RATIO_FIGURE.name}
    for name in shown:
        assert (blocks.FIGURES / name).stat().st_size > 10_000


def test_ratio_figure_draws_every_committed_policy_benchmark_but_the_ddps(tmp_path, monkeypatch):
    import mybot.agents.benchmark as benchmark

    drawn = {}

    def record(results, path):
        drawn.update(results)
        return path

    monkeypatch.setattr(benchmark, "plot_ratio_distribution", record)
    blocks.ratio_figure(path=tmp_path / "ratios.png")
    labels = [
        json.loads(path.read_text())["policy"]["label"]
        for path in sorted(blocks.BENCHMARK_RESULTS.glob("*/benchmark.json"))
    ]
    assert sorted(drawn) == sorted(label for label in labels if not label.startswith("DDP"))
    for label, result in drawn.items():
        assert len(result.tasks) == 100 and result.policy["label"] == label


def test_blocks_round_trip_and_reject_bad_markers():
    text = "a\n<!-- x -->\nold\n<!-- /x -->\nb\n"
    assert blocks.read_block(blocks.replace_block(text, "x", "new\n"), "x") == "new\n"
    with pytest.raises(ValueError, match="found 0"):
        blocks.read_block(text, "y")
    with pytest.raises(ValueError, match="found 2"):
        blocks.read_block(text + text, "x")


PATH = re.compile(r"(?<![\w/.*-])((?:[\w.*-]+/)+[\w.*-]*\.[A-Za-z]\w*)")
"""Something that looks like ``folder/file.ext`` (globs allowed)."""
MODULE_FILE = re.compile(r"`+([\w-]+\.py)`+")
"""A backticked ``name.py`` without its folder."""


def _docstrings(path: Path) -> list[str]:
    tree = ast.parse(path.read_text())
    kinds = (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)
    return [
        text
        for node in ast.walk(tree)
        if isinstance(node, kinds) and (text := ast.get_docstring(node, clean=False))
    ]


def _texts() -> list[tuple[Path, str]]:
    """Each text that names paths, with the folder its relative links start from."""
    texts = [(ROOT / "README.md", README_TEXT)]
    texts += [(path, path.read_text()) for path in DOC_PAGES]
    for path in PYTHON_FILES:
        texts += [(path, text) for text in _docstrings(path)]
    return texts


def _exists(candidate: str, folder: Path) -> bool:
    """Whether ``candidate`` names something from the repository root or, as a markdown link
    does, from ``folder``."""
    if "*" in candidate:
        return any(ROOT.glob(candidate))
    return (ROOT / candidate).exists() or (folder / candidate).exists()


def test_every_path_named_in_the_readme_docs_or_a_docstring_exists():
    names = {path.name for path in ROOT.rglob("*.py") if ".venv" not in path.parts}
    missing = []
    for path, text in _texts():
        source = path.relative_to(ROOT)
        for candidate in PATH.findall(text):
            if candidate.split("/")[0].isupper():  # DIR/metrics.json, OUT/run.json
                continue
            if not _exists(candidate, path.parent):
                missing.append(f"{source}: {candidate}")
        missing += [f"{source}: {n}" for n in MODULE_FILE.findall(text) if n not in names]
    assert not missing, "paths that do not exist:\n" + "\n".join(missing)


FORBIDDEN = {
    "the design notes": re.compile(r"DESIGN\.md"),
    "the shared folder": re.compile(r"(?<![\w.-])shared[/]"),
    "an issue number": re.compile(r"\bissues?\s*#\s*\d+", re.IGNORECASE),
    "an issue by name": re.compile(r"\bthe\s+(?:[\w-]+\s+){1,3}issue\b", re.IGNORECASE),
}


def test_nothing_cites_design_notes_shared_files_or_issues():
    sources = [
        ROOT / "README.md", *DOC_PAGES, ROOT / "Makefile", *ROOT.glob("assets/*.xml"),
        *PYTHON_FILES,
    ]  # fmt: skip
    found = [
        f"{path.relative_to(ROOT)}:{number}: {what}: {line.strip()}"
        for path in sources
        for number, line in enumerate(path.read_text().splitlines(), start=1)
        for what, pattern in FORBIDDEN.items()
        if pattern.search(line)
    ]
    assert not found, "\n".join(found)


def test_results_benchmark_tables_are_the_committed_benchmark_outputs():
    assert list(blocks.BENCHMARK_RESULTS.glob("*/benchmark.json")), "no committed benchmark"
    assert blocks.read_block(RESULTS_TEXT, "benchmark:expert") == blocks.benchmark_table()
    assert blocks.read_block(RESULTS_TEXT, "benchmark:excess") == blocks.excess_table()
    assert list(blocks.VALIDATION_RESULTS.glob("*/benchmark.json")), "no committed validation"
    assert blocks.read_block(RESULTS_TEXT, "benchmark:validation") == blocks.validation_table()


def test_committed_benchmarks_and_timings_are_of_shipped_policies():
    """Every committed policy benchmark and timing row is of a policy that ships."""
    policies = ROOT / "experiments" / "policies"
    for folder in (blocks.BENCHMARK_RESULTS, blocks.VALIDATION_RESULTS):
        for path in folder.glob("*/benchmark.json"):
            label = json.loads(path.read_text())["policy"]["label"]
            if label.startswith("experiments/policies/"):
                assert (ROOT / label / "model.zip").exists(), label
    for row in json.loads(blocks.AMORTIZATION_RESULTS.read_text())["rows"]:
        if name := re.fullmatch(r"learned policy \((.+)\)", row["controller"]):
            assert (policies / name.group(1) / "model.zip").exists(), row["controller"]


def test_results_amortization_table_is_the_committed_timing_run():
    assert blocks.read_block(RESULTS_TEXT, "amortization") == blocks.amortization_table()


def test_results_tuning_blocks_are_the_committed_reports():
    """Each tuning block is its committed ``tune.md``, which is what the committed front,
    sweep and budgets give."""
    for block, directory in blocks.TUNE_RESULTS.items():
        report = (directory / "tune.md").read_text()
        assert report == render_markdown(directory)
        assert blocks.read_block(RESULTS_TEXT, block) == report


def test_committed_tuned_weights_give_their_reported_scores():
    """Replanning the paper task with each budget's weights gives the reported reduction and
    an error within the budget."""
    summary = json.loads((blocks.TUNE_RESULTS["tune"] / "budgets.json").read_text())
    assert summary["scope"] == "paper" and summary["budgets"]
    for entry in summary["budgets"]:
        weights = weights_from_columns(entry["weights"])
        score = score_weights(weights, [Task.paper()], summary["max_iterations"])
        reported = entry["score"]
        assert score.torque_change_reduction_pct == pytest.approx(
            reported["torque_change_reduction_pct"], rel=1e-6
        )
        assert score.final_position_error_m == pytest.approx(
            reported["final_position_error_m"], rel=1e-6
        )
        assert score.final_position_error_m <= entry["budget_m"]


def test_committed_tuned_front_dominates_the_w3_sweep_at_three_error_levels():
    directory = blocks.TUNE_RESULTS["tune"]
    found = margins(read_csv(directory / "front.csv"), read_csv(directory / "sweep.csv"))
    assert sum(margin > 0 for *_, margin in found) >= 3


def test_results_scaling_table_is_the_committed_scaling_curve():
    assert blocks.read_block(RESULTS_TEXT, "scaling") == blocks.scaling_table()
