"""Expert demonstrations: episodes on disk, reruns that skip or extend, interruptions that keep
data."""

import json

import numpy as np
import pytest

from mybot.agents import collection
from mybot.agents.collection import collect_demonstrations
from mybot.agents.demonstrations import iter_episodes, load_demonstrations
from mybot.agents.expert import DDPExpert
from mybot.experiments.studies.demonstrations import main as demos

PAPER = "mybot_env:MyBotArm-v0"
NOISY = {"reset_noise_scale": 0.01}


def test_collection_writes_episodes_with_their_costs_and_metadata(tmp_path):
    directory = tmp_path / "demos"
    assert (
        collect_demonstrations(PAPER, 2, directory, env_kwargs=NOISY, progress=False) == directory
    )
    demonstrations = load_demonstrations(directory)
    assert demonstrations.episodes == 2 and len(demonstrations) == 400
    assert demonstrations.observations.shape == demonstrations.next_observations.shape == (400, 46)
    assert demonstrations.actions.shape == (400, 7)
    assert np.all(np.abs(demonstrations.actions) <= 1)
    np.testing.assert_array_equal(demonstrations.episode_seeds, [0, 1])
    per_episode = demonstrations.rewards.reshape(2, 200).sum(axis=1)
    np.testing.assert_allclose(demonstrations.episode_costs, -per_episode, rtol=1e-12)
    assert demonstrations.truncated.reshape(2, 200)[:, -1].all()
    assert not demonstrations.terminated.any()
    # Transitions chain: each next observation is the following observation.
    np.testing.assert_array_equal(
        demonstrations.next_observations[:199], demonstrations.observations[1:200]
    )
    metadata = demonstrations.metadata
    assert metadata["env_id"] == PAPER and metadata["env_kwargs"] == NOISY
    assert metadata["seed"] == 0 and metadata["expert"]["mode"] == "closed_loop"
    assert {"mybot-arm", "mujoco", "gymnasium", "numpy"} <= metadata["versions"].keys()
    assert "created" in metadata
    statuses = {episode.solver_status for episode in iter_episodes(directory)}
    assert statuses and statuses <= {
        "converged_gradient",
        "converged_expected_reduction",
        "max_iterations",
    }


def test_a_rerun_skips_finished_episodes_extends_the_set_and_checks_the_settings(tmp_path):
    collect_demonstrations(PAPER, 1, tmp_path, seed=5, env_kwargs=NOISY, progress=False)
    first = (tmp_path / "episode_00000.npz").stat().st_mtime_ns
    collect_demonstrations(PAPER, 3, tmp_path, seed=5, env_kwargs=NOISY, progress=False)
    collect_demonstrations(PAPER, 2, tmp_path, seed=5, env_kwargs=NOISY, progress=False)
    assert (tmp_path / "episode_00000.npz").stat().st_mtime_ns == first  # not rolled out again
    demonstrations = load_demonstrations(tmp_path)
    np.testing.assert_array_equal(demonstrations.episode_seeds, [5, 6, 7])
    with pytest.raises(ValueError, match="expert="):
        collect_demonstrations(
            PAPER, 1, tmp_path, seed=5, env_kwargs=NOISY, expert_mode="open_loop", progress=False
        )
    with pytest.raises(ValueError, match="seed="):
        collect_demonstrations(PAPER, 1, tmp_path, seed=0, env_kwargs=NOISY, progress=False)
    with pytest.raises(ValueError, match="episodes must be a positive integer"):
        collect_demonstrations(PAPER, 0, tmp_path / "other", progress=False)


def test_an_interrupted_collection_keeps_exactly_the_finished_episodes(tmp_path, monkeypatch):
    predict = DDPExpert.predict
    calls = []

    def interrupted(self, *args, **kwargs):
        calls.append(None)
        if len(calls) == 2 * 200 + 10:  # inside the third episode
            raise KeyboardInterrupt
        return predict(self, *args, **kwargs)

    monkeypatch.setattr(DDPExpert, "predict", interrupted)
    with pytest.raises(KeyboardInterrupt):
        collect_demonstrations(PAPER, 5, tmp_path, env_kwargs=NOISY, progress=False)
    demonstrations = load_demonstrations(tmp_path)
    assert demonstrations.episodes == 2 and len(demonstrations) == 400
    assert not list(tmp_path.glob("*.tmp"))
    # The same call again rolls out only the three missing episodes.
    calls.clear()
    calls.extend([None] * 1000)  # past the interruption: predict counts on
    collect_demonstrations(PAPER, 5, tmp_path, env_kwargs=NOISY, progress=False)
    assert len(calls) == 1000 + 3 * 200
    np.testing.assert_array_equal(load_demonstrations(tmp_path).episode_seeds, [0, 1, 2, 3, 4])


def test_package_versions_leave_out_missing_packages(monkeypatch):
    monkeypatch.setattr(collection, "VERSIONED_PACKAGES", ("numpy", "no-such-distribution"))
    assert list(collection.package_versions()) == ["numpy"]


def test_demos_study_writes_the_paper_and_reach_sets(tmp_path, capsys):
    assert demos(["--out", str(tmp_path), "--paper-and-random", "2", "--no-progress"]) == 0
    paper, reach = load_demonstrations(tmp_path / "paper"), load_demonstrations(tmp_path / "reach")
    assert paper.episodes == 1 and reach.episodes == 2
    assert reach.metadata["env_id"] == "mybot_env:MyBotArmReach-v1"
    targets = reach.observations[reach.episode_starts][:, 40:46]
    assert not np.allclose(targets[0], targets[1])
    assert "2 episodes of mybot_env:MyBotArmReach-v1" in capsys.readouterr().out


def test_demos_study_with_one_env(tmp_path):
    kwargs = json.dumps(NOISY)
    argv = ["--out", str(tmp_path), "--env", PAPER, "--episodes", "1", "--seed", "3"]
    assert demos([*argv, "--mode", "open_loop", "--env-kwargs", kwargs, "--no-progress"]) == 0
    demonstrations = load_demonstrations(tmp_path)
    assert demonstrations.episode_seeds.tolist() == [3]
    assert demonstrations.metadata["expert"]["mode"] == "open_loop"
    with pytest.raises(SystemExit, match="--episodes goes with --env"):
        demos(["--out", str(tmp_path / "x"), "--episodes", "2"])
