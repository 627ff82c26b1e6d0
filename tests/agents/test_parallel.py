"""Work units on the local pool: order, resumption, errors, trials, and Ray staying optional."""

import json
import os
import pickle
import subprocess
import sys

import numpy as np
import pytest
from parallel_units import fails_on_three, square_after_a_pause, weighted_sum

from mybot.agents import benchmark
from mybot.agents.collection import collect_demonstrations
from mybot.agents.demonstrations import episode_files, iter_episodes, load_demonstrations
from mybot.agents.parallel import LocalPool, make_backend, map_trials, map_units, run_units
from mybot.agents.shipped_files import read_files, write_files
from mybot.agents.task_splits import split_seeds
from mybot.agents.unit_store import ResultStore
from mybot.experiments.cli import main

REACH = "mybot_env:MyBotArmReach-v0"


def test_results_come_back_in_unit_order_on_any_number_of_workers():
    units = list(range(9))
    expected = [x * x for x in units]
    assert map_units(square_after_a_pause, units, 1, progress=False) == expected
    assert map_units(square_after_a_pause, units, LocalPool(2), progress=False) == expected


def test_finished_units_are_skipped_and_results_arrive_as_they_finish():
    seen: dict[int, int] = {}
    run_units(square_after_a_pause, list(range(8)), seen.__setitem__, 2, {0, 5}, progress=False)
    assert seen == {x: x * x for x in range(8) if x not in (0, 5)}


@pytest.mark.parametrize("workers", [1, 2])
def test_a_failing_unit_raises_its_own_error(workers):
    with pytest.raises(ArithmeticError, match="unit 3 failed"):
        map_units(fails_on_three, list(range(6)), workers, progress=False)


def test_bad_worker_counts_are_refused():
    with pytest.raises(ValueError, match="workers must be a positive integer"):
        LocalPool(0)
    with pytest.raises(SystemExit, match="mybot benchmark: error: --workers must be at least 1"):
        main(["benchmark", "--expert", "open_loop", "--workers", "0"])


def test_trials_are_functions_of_weights_and_tasks():
    weights = [{"w": 1.0}, {"w": -2.0}, {"w": 0.5}]
    tasks = [1.0, 2.0, 3.0]
    expected = [weighted_sum(w, tasks) for w in weights]
    assert map_trials(weighted_sum, weights, tasks, 2, progress=False) == expected


def test_demonstrations_are_identical_on_one_and_two_workers(tmp_path):
    for workers in (1, 2):
        collect_demonstrations(REACH, 4, tmp_path / f"w{workers}", progress=False, backend=workers)
    one, two = load_demonstrations(tmp_path / "w1"), load_demonstrations(tmp_path / "w2")
    np.testing.assert_array_equal(one.episode_seeds, [0, 1, 2, 3])
    for name in ("observations", "actions", "rewards", "episode_costs", "episode_seeds"):
        np.testing.assert_array_equal(getattr(one, name), getattr(two, name))


def test_a_rerun_fills_the_gaps_a_parallel_run_left(tmp_path):
    """Units finish out of order: an interruption can leave episode 2 without episode 1."""
    collect_demonstrations(REACH, 4, tmp_path / "whole", progress=False)
    gappy = tmp_path / "gappy"
    collect_demonstrations(REACH, 4, gappy, progress=False)
    for index in (1, 3):
        (gappy / f"episode_{index:05d}.npz").unlink()
    kept = {path.name: path.stat().st_mtime_ns for path in episode_files(gappy)}
    collect_demonstrations(REACH, 4, gappy, progress=False)
    assert {p.name: p.stat().st_mtime_ns for p in episode_files(gappy) if p.name in kept} == kept
    for ours, theirs in zip(iter_episodes(gappy), iter_episodes(tmp_path / "whole"), strict=True):
        assert ours.seed == theirs.seed
        np.testing.assert_array_equal(ours.actions, theirs.actions)


def test_an_interrupted_benchmark_resumes_with_the_same_json(tmp_path, monkeypatch):
    argv = ["benchmark", "--expert", "open_loop", "--count", "4", "--workers", "1"]
    assert main([*argv, "--out", str(tmp_path / "whole")]) == 0
    score, calls = benchmark._score, []

    def interrupted(unit):
        calls.append(unit.seeds)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return score(unit)

    monkeypatch.setattr(benchmark, "_score", interrupted)
    assert main([*argv, "--out", str(tmp_path / "resumed")]) == 130  # interrupted
    assert len(list((tmp_path / "resumed" / "units").glob("seed_*.json"))) == 2
    calls.clear()
    monkeypatch.setattr(benchmark, "_score", lambda unit: calls.append(unit.seeds) or score(unit))
    assert main([*argv, "--out", str(tmp_path / "resumed")]) == 0
    assert sum(len(seeds) for seeds in calls) == 2  # only the two missing tasks
    whole, resumed = (json.loads((tmp_path / d / "benchmark.json").read_text()) for d in
                      ("whole", "resumed"))  # fmt: skip
    assert resumed == whole and len(whole["tasks"]) == 4


def test_a_store_of_another_computation_is_refused(tmp_path):
    ResultStore(tmp_path, {"policy": "a"}).write("seed_00001", {"x": 1.5})
    assert ResultStore(tmp_path, {"policy": "a"}).read("seed_00001") == {"x": 1.5}
    with pytest.raises(ValueError, match="use another output directory"):
        ResultStore(tmp_path, {"policy": "b"})


def test_shipped_files_round_trip_and_stay_inside(tmp_path):
    (tmp_path / "run" / "eval").mkdir(parents=True)
    (tmp_path / "run" / "model.zip").write_bytes(b"\x00\x01")
    (tmp_path / "run" / "eval" / "log.npz").write_bytes(b"abc")
    files = read_files(tmp_path / "run")
    assert files == {"eval/log.npz": b"abc", "model.zip": b"\x00\x01"}
    assert read_files(tmp_path / "run", ["model.zip", "missing"]) == {"model.zip": b"\x00\x01"}
    assert read_files(write_files(files, tmp_path / "copy")) == files
    with pytest.raises(ValueError, match="must stay inside"):
        write_files({"../escape": b""}, tmp_path / "copy")


def test_cluster_without_ray_says_how_to_install_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray raises ImportError
    with pytest.raises(ImportError, match=r"pip install mybot-arm\[cluster\]"):
        make_backend(cluster="auto")
    with pytest.raises(SystemExit, match=r"needs the \[cluster\] extra: pip install 'mybot"):
        main(["benchmark", "--expert", "open_loop", "--cluster", "auto"])


def test_the_package_imports_without_ray():
    probe = (
        "import sys; sys.modules['ray'] = None; "
        "import mybot.experiments.cli, mybot.agents.parallel, mybot.agents.benchmark, "
        "mybot.agents.collection, mybot.agents.local_cluster; print('imported')"
    )
    environment = {**os.environ, "PYTHONWARNINGS": "ignore"}
    completed = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, env=environment
    )
    assert completed.returncode == 0, completed.stderr
    assert completed.stdout.strip() == "imported"


class ShippingPool(LocalPool):
    """This process, but treated like a cluster node that does not see the driver's files."""

    def __init__(self) -> None:
        super().__init__(1)
        self.shares_filesystem = False


def test_a_training_on_a_node_without_the_drivers_files_comes_back_whole(tmp_path):
    pytest.importorskip("stable_baselines3")
    import yaml

    from mybot.agents.training.artifacts import RunRecord
    from mybot.agents.training.loading import load_trained
    from mybot.experiments.studies.comparison import ComparisonPlan, run_comparison

    entry = {"policy": "MlpPolicy", "n_envs": 1, "normalize": False, "n_steps": 32}
    entry |= {"batch_size": 32, "n_epochs": 1, "policy_kwargs": {"net_arch": [16]}}
    (tmp_path / "ppo.yml").write_text(yaml.safe_dump({"MyBotArm-v0": entry}))
    plan = ComparisonPlan(
        timesteps={"ppo": 32}, warm_starts={"ppo": ()}, seeds=(0,), config_dir=tmp_path
    )
    rows = run_comparison(tmp_path / "out", plan, progress=False, backend=ShippingPool())
    run_dir = tmp_path / "out" / "runs" / "ppo-none-s0"
    record = RunRecord.read(run_dir)
    assert record.status == "finished" and record.num_timesteps == 32
    assert load_trained(run_dir).run.seed == 0
    assert not list(run_dir.parent.glob(".*"))  # no scratch directory left behind
    before = (run_dir / "run.json").stat().st_mtime_ns
    again = run_comparison(tmp_path / "out", plan, progress=False, backend=ShippingPool())
    assert (run_dir / "run.json").stat().st_mtime_ns == before  # finished: not trained again
    assert [row.per_seed for row in again] == [row.per_seed for row in rows]


def test_a_run_policy_carries_its_run_to_a_worker_that_cannot_see_it(tmp_path):
    pytest.importorskip("stable_baselines3")
    from mybot.agents.benchmark import benchmark_policy
    from mybot.agents.policies import RunPolicy
    from mybot.agents.training.loading import load_trained
    from mybot.agents.training.trainer import TrainingConfig, train

    hyperparameters = {"policy": "MlpPolicy", "n_envs": 1, "n_steps": 32, "batch_size": 32}
    hyperparameters |= {"n_epochs": 1, "normalize": True, "policy_kwargs": {"net_arch": [8]}}
    train(
        TrainingConfig(
            "ppo", REACH, tmp_path / "run", hyperparameters, 32, checkpoint_freq=0,
            eval_freq=0, eval_episodes=1, progress=False,
        )
    )  # fmt: skip
    direct = benchmark_policy(load_trained(tmp_path / "run"), count=2, progress=False)
    factory = RunPolicy(tmp_path / "run")
    (tmp_path / "run").rename(tmp_path / "elsewhere")  # the worker has only what travels
    shipped = benchmark_policy(pickle.loads(pickle.dumps(factory)), count=2, progress=False)
    np.testing.assert_array_equal(shipped.ratios, direct.ratios)


def test_an_interrupted_optimum_plans_only_the_missing_tasks(tmp_path, monkeypatch):
    from mybot.agents import optimum

    plan_task, planned = optimum.optimum_of_task, []

    def interrupted(seed):
        planned.append(seed)
        if len(planned) == 2:
            raise KeyboardInterrupt
        return plan_task(seed)

    monkeypatch.setattr(optimum, "optimum_of_task", interrupted)
    out = tmp_path / "optimum-test.json"
    argv = ["optimum", "--split", "test", "--count", "3", "--workers", "1", "--out", str(out)]
    assert main(argv) == 130
    assert len(list((tmp_path / ".optimum-test.json.units").glob("seed_*.json"))) == 1
    planned.clear()
    monkeypatch.setattr(optimum, "optimum_of_task", lambda s: planned.append(s) or plan_task(s))
    assert main(argv) == 0
    seeds = split_seeds("test", 3)
    assert planned == seeds[1:]  # the first one was kept
    table = optimum.load_optimum("test", out)
    assert [t.seed for t in table.tasks] == seeds
    # against plans made here: a reach's optimum may differ between machines (test_benchmark.py)
    assert [t.cost for t in table.tasks] == pytest.approx(
        [plan_task(seed).cost for seed in seeds], rel=1e-9
    )
    assert not (tmp_path / ".optimum-test.json.units").exists()
