"""The demonstration format: round trip, validation, append and interruption safety."""

import json

import numpy as np
import pytest

from mybot.agents.demonstrations import (
    DemonstrationFormatError,
    DemonstrationWriter,
    Episode,
    episode_files,
    iter_episodes,
    load_demonstrations,
)

METADATA = {"env_id": "mybot_env:MyBotArm-v0", "env_kwargs": {"horizon": 5}}


def make_episode(length: int = 5, seed: int = 0, obs_dim: int = 46) -> Episode:
    rng = np.random.default_rng(seed)
    rewards = -rng.uniform(size=length)
    return Episode(
        observations=rng.normal(size=(length, obs_dim)),
        actions=rng.uniform(-1, 1, size=(length, 7)),
        rewards=rewards,
        next_observations=rng.normal(size=(length, obs_dim)),
        terminated=np.zeros(length, dtype=bool),
        truncated=np.arange(length) == length - 1,
        seed=seed,
        cost=float(-rewards.sum()),
    )


def test_round_trip_concatenates_episodes_in_order(tmp_path):
    writer = DemonstrationWriter(tmp_path, METADATA)
    episodes = [make_episode(5, seed=s) for s in range(3)]
    for episode in episodes:
        writer.write(episode)
    demos = load_demonstrations(tmp_path)
    assert len(demos) == 15 and demos.episodes == 3
    np.testing.assert_array_equal(demos.actions[5:10], episodes[1].actions)
    np.testing.assert_array_equal(demos.episode_starts.nonzero()[0], [0, 5, 10])
    np.testing.assert_array_equal(demos.episode_seeds, [0, 1, 2])
    assert demos.episode_costs[2] == pytest.approx(-episodes[2].rewards.sum())
    assert demos.metadata["env_kwargs"] == {"horizon": 5} and demos.metadata["version"] == 1


def test_the_solver_status_is_kept_and_optional(tmp_path):
    writer = DemonstrationWriter(tmp_path, METADATA)
    writer.write(Episode(**{**make_episode(seed=0).__dict__, "solver_status": "max_iterations"}))
    writer.write(make_episode(seed=1))
    statuses = [episode.solver_status for episode in iter_episodes(tmp_path)]
    assert statuses == ["max_iterations", None]


def test_a_second_writer_appends(tmp_path):
    DemonstrationWriter(tmp_path, METADATA).write(make_episode(seed=0))
    DemonstrationWriter(tmp_path, METADATA).write(make_episode(seed=1))
    assert [p.name for p in episode_files(tmp_path)] == ["episode_00000.npz", "episode_00001.npz"]


def test_appending_with_other_env_settings_is_refused(tmp_path):
    DemonstrationWriter(tmp_path, METADATA)
    with pytest.raises(DemonstrationFormatError, match="env_kwargs"):
        DemonstrationWriter(tmp_path, {**METADATA, "env_kwargs": {"horizon": 6}})


def test_interrupted_write_leaves_finished_episodes_readable(tmp_path):
    writer = DemonstrationWriter(tmp_path, METADATA)
    writer.write(make_episode(seed=0))
    (tmp_path / "tmpabc.tmp").write_bytes(b"half an episode")  # what a kill mid-write leaves
    assert load_demonstrations(tmp_path).episodes == 1


def test_invalid_episodes_are_refused_when_written(tmp_path):
    writer = DemonstrationWriter(tmp_path, METADATA)
    bad = make_episode()
    bad.actions[0, 0] = np.nan
    with pytest.raises(DemonstrationFormatError, match="actions contains NaN"):
        writer.write(bad)
    short = make_episode()
    with pytest.raises(DemonstrationFormatError, match="rewards has shape"):
        writer.write(Episode(**{**short.__dict__, "rewards": short.rewards[:-1]}))


def test_loading_says_what_is_wrong(tmp_path):
    with pytest.raises(DemonstrationFormatError, match="metadata.json is missing"):
        load_demonstrations(tmp_path)
    DemonstrationWriter(tmp_path, METADATA)
    with pytest.raises(DemonstrationFormatError, match="no episode files"):
        load_demonstrations(tmp_path)
    np.savez(tmp_path / "episode_00000.npz", actions=np.zeros((5, 7)))
    with pytest.raises(DemonstrationFormatError, match="lacks the arrays"):
        load_demonstrations(tmp_path)
    (tmp_path / "metadata.json").write_text(json.dumps({"format": "other"}))
    with pytest.raises(DemonstrationFormatError, match="does not describe"):
        load_demonstrations(tmp_path)


def test_pickled_objects_are_never_loaded(tmp_path):
    DemonstrationWriter(tmp_path, METADATA)
    episode = make_episode()
    arrays = {k: v for k, v in episode.__dict__.items() if isinstance(v, np.ndarray)}
    arrays["actions"] = np.array([object()] * 5, dtype=object)
    np.savez(tmp_path / "episode_00000.npz", **arrays, seed=0, cost=0.0)
    with pytest.raises(DemonstrationFormatError, match="not a readable npz"):
        load_demonstrations(tmp_path)
