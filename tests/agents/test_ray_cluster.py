"""The commands and the demonstrations study on a real two-node Ray cluster on 127.0.0.1,
started and stopped here.

The cluster's nodes have one CPU each. A worker process killed while it rolls out an episode
is retried by Ray; a driver killed mid-run leaves whole episode files only, and the same
command again rolls out just the missing ones. Either way the set equals the one a single
local process writes, and so do the benchmark JSON and the tuning studies. Skipped without the
``cluster`` extra.
"""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import optuna
import pytest

pytest.importorskip("ray")

from mybot.agents.collection import collect_demonstrations  # noqa: E402
from mybot.agents.demonstrations import episode_files, iter_episodes  # noqa: E402
from mybot.agents.local_cluster import LocalRayCluster, alive  # noqa: E402
from mybot.experiments.cli import main  # noqa: E402

pytestmark = pytest.mark.slow  # a local Ray cluster of several nodes

REACH = "mybot_env:MyBotArmReach-v0"
EPISODES = 8
UNIT_TASK = "roll_out_shard"
DRIVER_TIMEOUT_S = 120


@pytest.fixture(scope="module")
def cluster():
    with LocalRayCluster(nodes=2, cpus_per_node=1, object_store_bytes=80_000_000) as started:
        nodes = [process.pid for process in started.processes]
        yield started
    assert not any(alive(pid) for pid in nodes)  # stop() checked their children too


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    directory = tmp_path_factory.mktemp("reference")
    return collect_demonstrations(REACH, EPISODES, directory, progress=False, backend=1)


def demos_on(cluster: LocalRayCluster, out) -> list[str]:
    command = [sys.executable, "-m", "mybot.experiments.studies.demonstrations", "--out", str(out)]
    return command + ["--env", REACH, "--episodes", str(EPISODES), "--cluster", cluster.address]


def assert_same_set(directory, reference):
    names = [path.name for path in episode_files(directory)]
    assert names == [f"episode_{k:05d}.npz" for k in range(EPISODES)]  # none lost or doubled
    assert not list(directory.glob("*.tmp"))
    for ours, theirs in zip(iter_episodes(directory), iter_episodes(reference), strict=True):
        assert ours.seed == theirs.seed and ours.cost == theirs.cost
        for name in ("observations", "actions", "rewards", "next_observations"):
            np.testing.assert_array_equal(getattr(ours, name), getattr(theirs, name))


def test_a_killed_worker_is_retried_and_the_set_is_the_local_one(cluster, reference, tmp_path):
    driver = subprocess.Popen(demos_on(cluster, tmp_path), stderr=subprocess.PIPE, text=True)
    killed = None
    while killed is None and driver.poll() is None:
        busy = cluster.worker_processes(UNIT_TASK)
        if busy:
            os.kill(busy[0], signal.SIGKILL)
            killed = busy[0]
        time.sleep(0.005)
    _, errors = driver.communicate(timeout=DRIVER_TIMEOUT_S)
    assert driver.returncode == 0, errors
    assert killed is not None and not alive(killed)
    assert_same_set(tmp_path, reference)


def test_a_killed_driver_resumes_without_redoing_finished_episodes(cluster, reference, tmp_path):
    driver = subprocess.Popen(demos_on(cluster, tmp_path), stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + DRIVER_TIMEOUT_S
    while len(episode_files(tmp_path)) < 2 and time.monotonic() < deadline:
        time.sleep(0.005)
    driver.kill()
    driver.wait()
    kept = {path.name: path.stat().st_mtime_ns for path in episode_files(tmp_path)}
    assert 2 <= len(kept) < EPISODES
    again = subprocess.run(demos_on(cluster, tmp_path), capture_output=True, text=True)
    assert again.returncode == 0, again.stderr
    assert {p.name: p.stat().st_mtime_ns for p in episode_files(tmp_path) if p.name in kept} == kept
    assert_same_set(tmp_path, reference)


def test_the_benchmark_json_is_the_local_one(cluster, tmp_path):
    argv = ["benchmark", "--expert", "open_loop", "--count", "3", "--out"]
    assert main([*argv, str(tmp_path / "local"), "--workers", "1"]) == 0
    command = [sys.executable, "-m", "mybot.experiments.cli", *argv, str(tmp_path / "ray")]
    completed = subprocess.run(
        [*command, "--cluster", cluster.address], capture_output=True, text=True
    )
    assert completed.returncode == 0, completed.stderr
    local, on_cluster = (json.loads((tmp_path / d / "benchmark.json").read_text()) for d in
                         ("local", "ray"))  # fmt: skip
    assert on_cluster == local


def test_the_tuning_studies_are_the_local_ones(cluster, tmp_path):
    argv = ["tune", "--trials", "3", "--batch", "2", "--budgets", "0.05", "--max-iterations"]
    argv += ["10", "--sweep-scales", "1", "10", "--out"]
    assert main([*argv, str(tmp_path / "local"), "--workers", "1"]) == 0
    command = [sys.executable, "-m", "mybot.experiments.cli", *argv, str(tmp_path / "ray")]
    completed = subprocess.run(
        [*command, "--cluster", cluster.address], capture_output=True, text=True
    )
    assert completed.returncode == 0, completed.stderr
    for name in ("paper:front", "paper:budget-0.05m"):
        local = _trials(tmp_path / "local", name)
        assert [state for state, _, _ in local].count(optuna.trial.TrialState.COMPLETE) == 3
        assert _trials(tmp_path / "ray", name) == local


def _trials(directory, name: str) -> list:
    storage = f"sqlite:///{directory / 'study.sqlite3'}"
    return [
        (t.state, t.params, t.values)
        for t in optuna.load_study(study_name=name, storage=storage).trials
    ]
