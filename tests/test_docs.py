"""The README's numbers are the code's: its generated blocks equal a rerun or a committed report.

Also: every repository path that the README or a docstring names exists, and nothing cites
the design notes, the shared folder or an issue tracker.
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
SPEC = importlib.util.spec_from_file_location("readme_blocks", ROOT / "docs" / "readme_blocks.py")
blocks = importlib.util.module_from_spec(SPEC)
SPEC.loader.exec_module(blocks)

PYTHON_FILES = sorted(
    path
    for path in ROOT.rglob("*.py")
    if not {".venv", "build", "results", "runs"} & set(path.relative_to(ROOT).parts)
)


@pytest.fixture(scope="module")
def paper_runs(model, paper_reference):
    """Both presets on the full paper task (the paper preset takes a few seconds)."""
    return {p: run_preset(model, paper_reference, p, progress=False) for p in PRESETS}


def test_readme_paper_table_and_summary_equal_a_rerun(paper_runs):
    assert blocks.read_block(README_TEXT, "reproduce:metrics") == metrics_table(paper_runs)
    assert blocks.read_block(README_TEXT, "reproduce:summary") == metrics_summary(paper_runs)
    assert "machine-dependent" in blocks.read_block(README_TEXT, "reproduce:timing")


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


def test_readme_sweep_equals_a_rerun(model, paper_reference, tmp_path):
    points = sweep_torque_rate_weight(model, paper_reference, DEFAULT_SCALES, progress=False)
    write_sweep(points, tmp_path)
    assert blocks.read_block(README_TEXT, "sweep") == (tmp_path / "sweep.md").read_text()


def test_readme_via_point_table_equals_a_rerun(model):
    """The README's table is ``mybot viapoint``'s on MyBotArmViaPoint-v1's seed 0, a draw that
    is the same on every CPU (v0's drew three via points on an AMD EPYC without AVX-512 where it
    drew two on an AVX-512 machine)."""
    run = run_via_point(model, via_point_task(seed=0), progress=False)
    assert blocks.read_block(README_TEXT, "viapoint") == run.table()


def test_readme_comparison_table_is_the_committed_report():
    report = blocks.COMPARE_REPORT.read_text()
    assert report.startswith("| policy | J | W3 term |")  # the format `mybot compare` writes
    assert blocks.read_block(README_TEXT, "compare") == report


def test_readme_prose_quotes_the_committed_comparison():
    """The discussion under the table cites the report's gap of PPO fine-tuned after cloning."""
    rows = {
        line.split(" | ")[0].strip("| "): line.split(" | ")
        for line in blocks.COMPARE_REPORT.read_text().splitlines()[2:]
    }
    gap = float(rows["PPO bc + RL"][5])
    assert f"{gap:.1f} % above the optimum" in README_TEXT


def test_readme_figures_come_from_the_commands():
    shown = set(re.findall(r"!\[[^\]]*\]\(docs/figures/([^)]+)\)", README_TEXT))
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


def _texts() -> list[tuple[str, str]]:
    texts = [("README.md", README_TEXT)]
    for path in PYTHON_FILES:
        texts += [(str(path.relative_to(ROOT)), text) for text in _docstrings(path)]
    return texts


def test_every_path_named_in_the_readme_or_a_docstring_exists():
    names = {path.name for path in ROOT.rglob("*.py") if ".venv" not in path.parts}
    missing = []
    for source, text in _texts():
        for candidate in PATH.findall(text):
            if candidate.split("/")[0].isupper():  # DIR/metrics.json, OUT/run.json
                continue
            if not any(ROOT.glob(candidate)):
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
    sources = [ROOT / "README.md", ROOT / "Makefile", *ROOT.glob("assets/*.xml"), *PYTHON_FILES]
    found = [
        f"{path.relative_to(ROOT)}:{number}: {what}: {line.strip()}"
        for path in sources
        for number, line in enumerate(path.read_text().splitlines(), start=1)
        for what, pattern in FORBIDDEN.items()
        if pattern.search(line)
    ]
    assert not found, "\n".join(found)


def test_readme_benchmark_table_is_the_committed_benchmark_outputs():
    assert list(blocks.BENCHMARK_RESULTS.glob("*/benchmark.json")), "no committed benchmark"
    assert blocks.read_block(README_TEXT, "benchmark:expert") == blocks.benchmark_table()
    assert blocks.read_block(README_TEXT, "benchmark:excess") == blocks.excess_table()
    assert list(blocks.VALIDATION_RESULTS.glob("*/benchmark.json")), "no committed validation"
    assert blocks.read_block(README_TEXT, "benchmark:validation") == blocks.validation_table()


def test_readme_amortization_table_is_the_committed_timing_run():
    assert blocks.read_block(README_TEXT, "amortization") == blocks.amortization_table()


def test_readme_tuning_blocks_are_the_committed_reports():
    """Each tuning block is its committed ``tune.md``, which is what the committed front,
    sweep and budgets give."""
    for block, directory in blocks.TUNE_RESULTS.items():
        report = (directory / "tune.md").read_text()
        assert report == render_markdown(directory)
        assert blocks.read_block(README_TEXT, block) == report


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


def test_readme_scaling_table_is_the_committed_scaling_curve():
    assert blocks.read_block(README_TEXT, "scaling") == blocks.scaling_table()
