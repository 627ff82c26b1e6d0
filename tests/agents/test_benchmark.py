"""The held-out reach benchmark: splits, the stored DDP optimum, and per-task ratios."""

import json
from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest

import mybot_env  # noqa: F401  (registers the ids)
from mybot.agents.benchmark import BenchmarkResult, benchmark_policy
from mybot.agents.expert import DDPExpert
from mybot.agents.optimum import load_optimum, optimum_of_task
from mybot.agents.task_splits import SPLITS, TASK_FAMILY_ENV_ID, split_of, split_seeds
from mybot.experiments.cli import main
from mybot_env.cost import trajectory_cost
from mybot_env.dynamics import rollout
from mybot_env.registration import REACH_ENV_ID


class ZeroPolicy:
    """Holds the torques: u = 0 (a policy whose cost a rollout recomputes independently)."""

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        return np.zeros(7, dtype=np.float32), state


@pytest.fixture(scope="module")
def stored():
    return load_optimum("test")


PORTABLE = (0, 32)
"""Positions of test tasks to re-plan: two whose start posture, on ``MyBotArmReach-v0``, moved
with the CPU's round-off while eq. (3) ran through BLAS (its IK stopped at another point of the
self-motion: 0.2 rad and more between OpenBLAS's default and Nehalem kernels). On v1, the task
family, every reach is the same on every CPU (``tests/env/test_self_motion.py``,
``tests/env/test_task_sampling.py``), so these reproduce like any other."""


@pytest.fixture(scope="module")
def portable(stored):
    """The stored optimum of the :data:`PORTABLE` tasks alone."""
    return replace(stored, tasks=[stored.tasks[k] for k in PORTABLE])


@pytest.fixture(scope="module", params=["test", "validation"])
def stored_split(request):
    """Each split whose optimum ships with the package, with its name."""
    return request.param, load_optimum(request.param)


def test_splits_are_disjoint_fixed_ranges():
    names = list(SPLITS)
    for k, first in enumerate(names):
        for second in names[k + 1 :]:
            assert not set(SPLITS[first]) & set(SPLITS[second])
    assert SPLITS["test"] == range(200_000, 201_000)  # the first 100 are the 100-reach split's
    assert len(SPLITS["validation"]) == 200
    assert split_seeds("test", 3) == list(SPLITS["test"][:3])
    assert split_of(SPLITS["validation"][5]) == "validation"
    with pytest.raises(ValueError, match="split must be one of"):
        split_seeds("holdout")
    with pytest.raises(ValueError, match="lies in no split"):
        split_of(-1)


def test_stored_optimum_covers_its_split_converged(stored_split):
    split, stored = stored_split
    assert stored.split == split
    assert [task.seed for task in stored.tasks] == split_seeds(split)
    assert all(task.status.startswith("converged") for task in stored.tasks)
    assert all(task.reference_cost > task.cost for task in stored.tasks)  # the DDP improves
    assert {"mujoco", "numpy", "gymnasium"} <= set(stored.versions)


def test_stored_reference_costs_are_the_references_own_cost(stored_split):
    """J_reference of a stored entry is the first entry of the DDP's cost history from eq. (9)'s
    controls (the reference's cost, computed by the planner rather than the env)."""
    from mybot.planning.plan import plan

    _, stored = stored_split
    env = gym.make(TASK_FAMILY_ENV_ID).unwrapped
    for entry in stored.tasks[:2]:
        env.reset(seed=entry.seed)
        first = plan(task=env.task, max_iterations=1, coarse_factor=None).cost_history[0]
        assert entry.reference_cost == pytest.approx(first, rel=1e-9)


@pytest.mark.parametrize("position", PORTABLE)
def test_stored_entries_reproduce(stored, position):
    entry = stored.tasks[position]
    again = optimum_of_task(entry.seed)
    assert again.start_pose == pytest.approx(entry.start_pose, abs=1e-12)
    assert again.cost == pytest.approx(entry.cost, rel=1e-6)
    assert again.torque_change == pytest.approx(entry.torque_change, rel=1e-6)
    assert again.final_position_error == pytest.approx(entry.final_position_error, abs=1e-6)
    assert again.status == entry.status
    for term, value in entry.cost_terms.items():
        assert again.cost_terms[term] == pytest.approx(value, rel=1e-6, abs=1e-12)
    assert sum(entry.cost_terms.values()) == pytest.approx(entry.cost, rel=1e-12)


def test_the_optimum_is_the_cheaper_of_both_starts():
    """On v0's seed 3098 the coarse-grid warm start settles in another local optimum, 4.1 % above
    the one the solve from eq. (9) finds: the table keeps the cheaper. (v0's reach, whose start
    IK takes 9 iterations, is the same on both CPU kinds we ran on.)"""
    from mybot.planning.plan import plan

    env = gym.make(REACH_ENV_ID)
    env.reset(seed=3098)
    task = env.unwrapped.task
    env.close()
    warm, cold = plan(task=task), plan(task=task, coarse_factor=None)
    assert warm.cost > 1.03 * cold.cost
    assert optimum_of_task(3098, env_id=REACH_ENV_ID).cost == pytest.approx(cold.cost, rel=1e-9)


def test_ratios_are_costs_over_the_stored_optimum(stored):
    """A zero policy's cost, recomputed by an independent rollout, over the stored J."""
    result = benchmark_policy(ZeroPolicy(), count=2, progress=False)
    env = gym.make(TASK_FAMILY_ENV_ID).unwrapped
    for score, entry in zip(result.tasks, stored.tasks[:2], strict=True):
        env.reset(seed=entry.seed)
        states = rollout(env.model, env.reference.initial_state, np.zeros((200, 7)))
        terms = trajectory_cost(env.cost, env.kinematics, states, np.zeros((200, 7)))
        independent = terms.total
        assert score.cost == pytest.approx(independent, rel=1e-9)
        assert score.ratio == pytest.approx(independent / entry.cost, rel=1e-12)
        assert score.optimum_cost == entry.cost
        assert score.success_1cm == (score.final_error <= 0.01)
        assert score.reference_cost == entry.reference_cost
        normalized = (
            100 * (entry.reference_cost - independent) / (entry.reference_cost - entry.cost)
        )
        assert score.normalized_score == pytest.approx(normalized, rel=1e-9)
        for term, value in score.cost_terms.items():  # each term, from the same rollout
            assert value == pytest.approx(getattr(terms, term), rel=1e-9, abs=1e-15)
        assert score.optimum_cost_terms == entry.cost_terms
    # a doubled optimum halves every ratio
    doubled = replace(stored, tasks=[replace(t, cost=2 * t.cost) for t in stored.tasks])
    halved = benchmark_policy(ZeroPolicy(), count=2, optimum=doubled, progress=False)
    np.testing.assert_allclose(halved.ratios, result.ratios / 2, rtol=1e-12)
    with pytest.raises(ValueError, match="holds the test split, not split='validation'"):
        benchmark_policy(ZeroPolicy(), "validation", count=2, optimum=doubled, progress=False)


def test_the_ddp_expert_scores_the_optimum(portable):
    expert = DDPExpert(TASK_FAMILY_ENV_ID, mode="open_loop")
    result = benchmark_policy(expert, optimum=portable, progress=False)
    np.testing.assert_allclose(result.ratios, 1.0, rtol=1e-9)
    summary = result.summary()
    assert summary["success_rate"] == summary["success_rate_1cm"] == 1.0
    scores = [task.normalized_score for task in result.tasks]
    np.testing.assert_allclose(scores, 100.0, rtol=1e-6)
    assert summary["mean_normalized_score"] == pytest.approx(100.0, rel=1e-6)


def test_a_reach_succeeds_within_1_cm_or_1_mm_of_the_optimums_own_final_error(stored):
    """The zero policy ends tens of centimetres short. Against an optimum that ends 0.5 mm closer
    than it, the reach succeeds; 2 mm closer, it fails; within 1 cm it never is."""
    zero = benchmark_policy(ZeroPolicy(), count=1, progress=False).tasks[0]
    assert zero.final_error > 0.1 and not zero.success and not zero.success_1cm
    for gap, success in ((0.0005, True), (0.002, False)):
        moved = replace(stored.tasks[0], final_position_error=zero.final_error - gap)
        table = replace(stored, tasks=[moved])
        result = benchmark_policy(ZeroPolicy(), count=1, optimum=table, progress=False)
        assert result.tasks[0].success is success and not result.tasks[0].success_1cm
        assert result.summary()["success_rate"] == float(success)
        assert result.summary()["success_rate_1cm"] == 0.0


def test_a_table_without_reference_costs_gives_no_normalized_score(stored):
    table = replace(stored, tasks=[replace(t, reference_cost=None) for t in stored.tasks[:1]])
    result = benchmark_policy(ZeroPolicy(), count=1, optimum=table, progress=False)
    assert result.tasks[0].normalized_score is None
    assert "mean_normalized_score" not in result.summary()
    assert "normalized score" not in result.line()


def test_the_excess_by_term_sums_to_the_mean_ratio_over_one(stored, portable, tmp_path):
    """mean_ratio - 1 splits exactly into the terms of J: for a zero policy (which leaves the
    hand behind, so its excess lies in the pose and velocity terms, and saves torque rate), and
    for the DDP expert (no excess in any term). A table without terms gives no split."""
    zero = benchmark_policy(ZeroPolicy(), optimum=portable, progress=False).summary()
    excess = zero["excess_by_term"]
    assert sum(excess.values()) == pytest.approx(zero["mean_ratio"] - 1, rel=1e-12)
    assert excess["pose"] > 1 and excess["torque_rate"] < 0
    expert = DDPExpert(TASK_FAMILY_ENV_ID, mode="open_loop")
    expert = benchmark_policy(expert, optimum=portable, progress=False)
    assert all(abs(v) < 1e-9 for v in expert.summary()["excess_by_term"].values())
    expert.write(tmp_path)
    header = (tmp_path / "benchmark.csv").read_text().splitlines()[0].split(",")
    assert {"joint_range_cost", "optimum_joint_range_cost"} <= set(header)
    untermed = replace(stored, tasks=[replace(t, cost_terms={}) for t in stored.tasks])
    old = benchmark_policy(ZeroPolicy(), count=1, optimum=untermed, progress=False)
    assert "excess_by_term" not in old.summary() and old.excess_line() is None
    # a store may hold scores from before the terms: the CSV leaves their term cells empty
    mixed = replace(expert, tasks=[old.tasks[0], expert.tasks[1]])
    mixed.write(tmp_path / "mixed")
    rows = (tmp_path / "mixed" / "benchmark.csv").read_text().splitlines()
    assert rows[0] == ",".join(header) and rows[1].endswith(",,,,,")  # no optimum terms
    assert rows[1].count(",") == rows[2].count(",") == len(header) - 1
    assert "excess_by_term" not in mixed.summary()


def test_a_changed_task_is_refused(stored):
    moved = replace(stored.tasks[0], target_pose=[0.0] * 6)
    table = replace(stored, tasks=[moved, *stored.tasks[1:]])
    with pytest.raises(ValueError, match="regenerate"):
        benchmark_policy(ZeroPolicy(), count=1, optimum=table, progress=False)


def test_benchmark_command_writes_json_csv_and_plot_alike_on_one_and_two_workers(tmp_path):
    outputs = []
    for workers in (1, 2):
        out = tmp_path / f"w{workers}"
        args = ["benchmark", "--expert", "open_loop", "--count", "3", "--out", str(out)]
        assert main([*args, "--workers", str(workers)]) == 0
        outputs.append(json.loads((out / "benchmark.json").read_text()))
        assert (out / "benchmark.csv").read_text().count("\n") == 4
        assert (out / "ratios.png").stat().st_size > 1000
    assert outputs[0] == outputs[1]
    assert BenchmarkResult.read(out / "benchmark.json").to_json() == outputs[1]
    summary = outputs[0]
    keys = ("mean_ratio", "median_ratio", "p90_ratio", "p99_ratio", "success_rate", "tasks")
    for key in (*keys, "success_rate_1cm", "mean_normalized_score", "median_normalized_score"):
        assert key in summary
    fields = {"seed", "ratio", "normalized_score", "final_error", "torque_change", "success_1cm"}
    assert fields <= set(summary["tasks"][0])


def test_the_reference_replay_scores_the_references_own_cost(stored, tmp_path):
    """`mybot benchmark --reference`: J of each task is its reference's cost, the first entry of
    the DDP's cost history (eq. 9's controls reproduce the reference), over the stored J."""
    from mybot.planning.plan import plan

    out = tmp_path / "reference"
    assert main(["benchmark", "--reference", "--count", "2", "--out", str(out)]) == 0
    written = json.loads((out / "benchmark.json").read_text())
    assert written["policy"]["label"] == "reference replay (no optimization)"
    env = gym.make(TASK_FAMILY_ENV_ID).unwrapped
    for score, entry in zip(written["tasks"], stored.tasks[:2], strict=True):
        env.reset(seed=entry.seed)
        reference_cost = plan(task=env.task, max_iterations=1, coarse_factor=None).cost_history[0]
        assert score["cost"] == pytest.approx(reference_cost, rel=1e-9)
        assert score["ratio"] == pytest.approx(reference_cost / entry.cost, rel=1e-12)
        assert score["ratio"] > 1  # the DDP improves on the reference
        # the stored reference cost was replayed on the machine that planned the table
        assert score["cost"] == pytest.approx(entry.reference_cost, rel=1e-9)
        assert score["normalized_score"] == pytest.approx(0.0, abs=1e-6)


def test_a_kept_optimum_is_copied_once_and_refuses_too_few_tasks(stored, tmp_path):
    from mybot.agents.optimum import kept_optimum, stored_optimum_path

    table = kept_optimum(tmp_path, "test", 2, workers=1, source=stored_optimum_path("test"))
    assert [task.seed for task in table.tasks] == [task.seed for task in stored.tasks[:2]]
    assert (tmp_path / "optimum-test.json").is_file()
    again = kept_optimum(tmp_path, "test", 3, workers=1)  # kept: nothing planned or copied
    assert again.tasks == stored.tasks[:3]
    with pytest.raises(ValueError, match="fewer than --test-tasks 1001"):
        kept_optimum(tmp_path, "test", 1001, workers=1)
    with pytest.raises(ValueError, match="holds the optimum of the test split, not of validation"):
        kept_optimum(tmp_path / "other", "validation", 1, 1, source=stored_optimum_path("test"))


def test_benchmark_against_a_table_planned_on_this_machine(tmp_path):
    """`--optimum FILE` scores against a table `mybot optimum --out FILE` planned here: the open-
    loop expert then scores 1 on test task 0 too, whose packaged optimum is another machine's
    (``PORTABLE``)."""
    table = tmp_path / "optimum-test.json"
    assert main(["optimum", "--split", "test", "--count", "1", "--out", str(table)]) == 0
    out = tmp_path / "bench"
    args = ["benchmark", "--expert", "open_loop", "--optimum", str(table), "--out", str(out)]
    assert main(args) == 0
    written = json.loads((out / "benchmark.json").read_text())
    assert [task["seed"] for task in written["tasks"]] == split_seeds("test", 1)
    assert written["tasks"][0]["ratio"] == pytest.approx(1.0, rel=1e-9)
    with pytest.raises(SystemExit, match="holds the test split, not --split validation"):
        main([*args[:-2], "--split", "validation"])
    with pytest.raises(SystemExit, match="no stored optimum at"):
        main(["benchmark", "--expert", "open_loop", "--optimum", str(tmp_path / "none.json")])
