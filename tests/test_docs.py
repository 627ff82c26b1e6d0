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

from mybot.agents.benchmark import BenchmarkResult
from mybot.agents.optimum import load_optimum
from mybot.agents.task_splits import SPLITS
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
    "benchmark:expert", "benchmark:excess", "benchmark:validation", "benchmark:fresh",
    "amortization", "tune", "tune:family", "scaling", "robustness", "seed-spread",
}  # fmt: skip
"""The blocks of docs/results.md that the tests below check."""
MARKER = re.compile(r"^<!-- ([\w:-]+) -->$", re.MULTILINE)


def _ours(path: Path) -> bool:
    """Whether ``path`` is the project's own: outside virtual environments (``.venv``,
    ``.venv-peers``, ...) and build or run outputs."""
    parts = path.relative_to(ROOT).parts
    return not ({"build", "results", "runs"} & set(parts)) and not any(
        part.startswith(".venv") for part in parts
    )


PYTHON_FILES = sorted(path for path in ROOT.rglob("*.py") if _ours(path))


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


def _benchmark(folder: Path, name: str) -> dict:
    return json.loads((folder / name / "benchmark.json").read_text())


def test_results_prose_quotes_the_committed_benchmarks_and_scratch_curve():
    """The shipped policy's test row, its validation row and the from-scratch curve as the text
    quotes them are the committed ``mybot benchmark`` outputs and study curve."""
    text = " ".join(RESULTS_TEXT.split())
    test = _benchmark(blocks.BENCHMARK_RESULTS, "reach-best")
    assert (
        f"`reach-best` has mean normalized score {test['mean_normalized_score']:.1f} (median "
        f"{test['median_normalized_score']:.1f}) and mean ratio {test['mean_ratio']:.4f}, median "
        f"{test['median_ratio']:.4f}, p90 {test['p90_ratio']:.4f}, p99 {test['p99_ratio']:.4f}; "
        f"{100 * test['success_rate']:.1f} % of its reaches succeed "
        f"({100 * test['success_rate_1cm']:.1f} % within 1 cm)" in text
    )
    validation = _benchmark(blocks.VALIDATION_RESULTS, "reach-best")
    beyond = sum(task["final_error"] > 0.01 for task in validation["tasks"])
    assert f"{beyond} of the {len(validation['tasks'])} end beyond 1 cm" in text
    history = json.loads(blocks.SCRATCH_RESULTS.read_text())["history"]
    best = min(history, key=lambda entry: entry["mean_ratio"])
    assert f"Its best validation mean ratio is {best['mean_ratio']:.1f}" in text
    assert f"from {history[0]['mean_ratio']:.1f} at {history[0]['env_steps']:,}" in text
    scratch = _benchmark(blocks.BENCHMARK_RESULTS, "reach-ppo-scratch")
    assert f"it is {scratch['mean_ratio']:.1f} times the optimum" in text


def test_results_prose_quotes_the_fresh_split_beside_the_test_split():
    text = " ".join(RESULTS_TEXT.split())
    fresh = _benchmark(blocks.FRESH_RESULTS, "reach-best")
    test = _benchmark(blocks.BENCHMARK_RESULTS, "reach-best")
    assert (
        f"`reach-best` has mean ratio {fresh['mean_ratio']:.4f} and p99 {fresh['p99_ratio']:.4f}, "
        f"against {test['mean_ratio']:.4f} and {test['p99_ratio']:.4f} on test, and "
        f"{100 * fresh['success_rate']:.1f} % of them succeed, against "
        f"{100 * test['success_rate']:.1f} %" in text
    )
    stored = load_optimum("fresh").tasks
    converged = sum(task.status.startswith("converged") for task in stored)
    assert f"({converged} of the {len(stored):,} converged;" in text


def test_results_prose_quotes_the_protocol_and_the_test_splits_tail():
    """The first 100 test reaches against the 900 added ones, where the optimum itself ends
    beyond 1 cm, and the joint-range excesses as the text states them."""
    text = " ".join(RESULTS_TEXT.split())
    best = _benchmark(blocks.BENCHMARK_RESULTS, "reach-best")
    validation = _benchmark(blocks.VALIDATION_RESULTS, "reach-best")
    old, new = best["tasks"][:100], best["tasks"][100:]

    def means(tasks):
        ratio = sum(task["ratio"] for task in tasks) / len(tasks)
        return ratio, sum(task["normalized_score"] for task in tasks) / len(tasks)

    (old_ratio, old_score), (new_ratio, new_score) = means(old), means(new)
    assert (
        f"`reach-best` has mean ratio {new_ratio:.4f} and mean normalized score {new_score:.1f}, "
        f"against {old_ratio:.4f} and {old_score:.1f} on the first 100" in text
    )
    assert f"easier than validation (mean ratio {validation['mean_ratio']:.4f})" in text
    optimum = load_optimum("test").tasks
    short = sum(task.final_position_error > 0.01 for task in optimum)
    assert f"ends beyond 1 cm on {short} of the {len(optimum):,} test reaches" in text
    # reach-best: no joint-range excess on the first 100, the largest term over all 1,000
    joint_range = [
        (task["cost_terms"]["joint_range"] - task["optimum_cost_terms"]["joint_range"])
        / task["optimum_cost"]
        for task in best["tasks"]
    ]
    assert abs(sum(joint_range[:100])) / 100 < 1e-4 < sum(joint_range[100:]) / 900
    assert max(best["excess_by_term"], key=best["excess_by_term"].get) == "joint_range"
    worst = max(best["tasks"], key=lambda task: task["ratio"])
    assert f"its worst reach, {worst['seed']}, costs {worst['ratio']:.1f} times" in text
    reference = _benchmark(blocks.BENCHMARK_RESULTS, "reference")
    passing = sum(task["cost_terms"]["joint_range"] > 0 for task in reference["tasks"])
    assert f"on {passing} of the 1,000 reaches its path passes a joint range" in text
    distilled = _benchmark(blocks.BENCHMARK_RESULTS, "reach-distilled-2000")
    share = distilled["excess_by_term"]["joint_range"] / (distilled["mean_ratio"] - 1)
    assert 0.6 < share < 0.7  # "two thirds of its excess"
    assert (
        f"its mean ratio, {distilled['mean_ratio']:.4f}, is nearly the reference replay's, "
        f"{reference['mean_ratio']:.4f}, while its median, {distilled['median_ratio']:.4f}" in text
    )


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
        assert len(result.tasks) == len(SPLITS["test"]) and result.policy["label"] == label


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
    names = {path.name for path in ROOT.rglob("*.py") if _ours(path)}
    missing = []
    for path, text in _texts():
        source = path.relative_to(ROOT)
        made = {folder.split("/")[0] for folder in re.findall(r"mkdir -p (\S+)", text)}
        for candidate in PATH.findall(text):
            if candidate.split("/")[0].isupper():  # DIR/metrics.json, OUT/run.json
                continue
            if candidate.split("/")[0] in made:  # a folder the text's own commands create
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
    assert list(blocks.FRESH_RESULTS.glob("*/benchmark.json")), "no committed fresh benchmark"
    fresh = blocks.benchmark_table(blocks.FRESH_RESULTS, "fresh")
    assert blocks.read_block(RESULTS_TEXT, "benchmark:fresh") == fresh


def test_committed_benchmarks_are_whole_splits_scored_by_the_current_code():
    """Each committed ``benchmark.json`` holds its split's tasks in order (the DDP-MPC expert's
    its first 100), its summary is what the code computes from them, and the reference replay's
    costs are the stored J_reference of every test task, so it scores 0 (to round-off)."""
    for folder, split in (
        (blocks.BENCHMARK_RESULTS, "test"),
        (blocks.VALIDATION_RESULTS, "validation"),
        (blocks.FRESH_RESULTS, "fresh"),
    ):
        for path in folder.glob("*/benchmark.json"):
            written = json.loads(path.read_text())
            seeds = [task["seed"] for task in written["tasks"]]
            count = 100 if path.parent.name == "ddp-mpc" else len(SPLITS[split])
            assert written["split"] == split and seeds == list(SPLITS[split][:count]), path
            result = BenchmarkResult.read(path)
            assert result.to_json() == written, path
    reference = BenchmarkResult.read(blocks.BENCHMARK_RESULTS / "reference" / "benchmark.json")
    stored = load_optimum("test").tasks
    # the table's replays ran on the machine that planned it: another CPU moves the last bits
    assert [t.cost for t in reference.tasks] == pytest.approx(
        [t.reference_cost for t in stored], rel=1e-9
    )
    assert max(abs(t.normalized_score) for t in reference.tasks) < 1e-6


def test_committed_benchmarks_and_timings_are_of_shipped_policies():
    """Every committed policy benchmark and timing row is of a policy that ships."""
    policies = ROOT / "experiments" / "policies"
    for folder in (blocks.BENCHMARK_RESULTS, blocks.VALIDATION_RESULTS, blocks.FRESH_RESULTS):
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


def test_results_robustness_table_is_the_committed_study_record():
    """The block is the committed record's table, and the record's summary is its units'."""
    from mybot.experiments.studies.robustness import summarize

    record = json.loads(blocks.ROBUSTNESS_RESULTS.read_text())
    assert record["summary"] == summarize(record["units"], record["controllers"])
    assert len(record["units"]) == len(record["seeds"]) * len(record["levels"])
    assert blocks.read_block(RESULTS_TEXT, "robustness") == blocks.robustness_table()


def test_results_seed_spread_table_is_the_committed_study_record():
    """The block is the committed record's table, and the record's statistics are those of its
    per-reach scores (the bootstrap redrawn from its fixed seed)."""
    from mybot.experiments.studies.seed_spread import summarize

    record = json.loads(blocks.SEED_SPREAD_RESULTS.read_text())
    assert record["summary"] == summarize(record)
    assert set(record["splits"]) == {"validation", "test"}
    for scored in record["splits"].values():
        assert len(scored["ratio"]) == len(scored["normalized_score"]) == len(record["seeds"])
    assert blocks.read_block(RESULTS_TEXT, "seed-spread") == blocks.seed_spread_table()


def test_results_prose_quotes_the_robustness_study():
    from mybot.experiments.studies.robustness import CONVERGED

    record = json.loads(blocks.ROBUSTNESS_RESULTS.read_text())
    rows = {(row["controller"], row["level"]): row for row in record["summary"]}
    text = " ".join(RESULTS_TEXT.split())

    def success(controller, level):
        return f"{100 * rows[controller, level]['success_rate']:.0f} %"

    assert f"({success('open_loop', 0.05)} at 5 %, {success('open_loop', 0.2)} at 20 %)" in text
    assert f"holds {success('closed_loop', 0.05)} and {success('closed_loop', 0.1)}" in text
    learned = ", ".join(success("learned", level) for level in (0.05, 0.1)) + " and "
    assert f"({learned}{success('learned', 0.2)})" in text
    assert round(100 * (rows["learned", 0.0]["mean_ratio"] - 1)) == 10
    compute = []
    for level in (0.05, 0.1, 0.2):  # MPC: the law's success but where the text says, ratios
        mpc, law = rows["mpc", level], rows["closed_loop", level]  # within 1 %
        if mpc["success_rate"] != law["success_rate"]:
            assert (
                f"{success('mpc', level)} against {success('closed_loop', level)} at "
                f"{100 * level:.0f} %" in text
            )
        assert abs(mpc["mean_ratio"] / law["mean_ratio"] - 1) < 0.01
        compute.append(mpc["step_seconds"] / law["step_seconds"])
    assert f"at {min(compute):.1f} to {max(compute):.1f} times its compute" in text
    short = [
        sum(u["oracle"]["status"] not in CONVERGED for u in record["units"]
            if u["level"] == level)
        for level in record["levels"][1:]
    ]  # fmt: skip
    assert f"on {min(short)} to {max(short)} of the 20 plants per level" in text
