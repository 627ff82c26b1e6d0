"""Expert demonstrations as local Minari datasets: round trip, recovered env, no network."""

import json
import socket
import warnings

import gymnasium as gym
import minari
import minari.namespace
import minari.storage.hosting
import numpy as np
import pytest
import torch
from minari.data_collector.episode_buffer import EpisodeBuffer
from stable_baselines3 import PPO, SAC
from stable_baselines3.common.env_util import make_vec_env

from mybot.agents import minari_dataset
from mybot.agents.behaviour_cloning import BehaviourCloningConfig, behaviour_clone
from mybot.agents.collection import collect_demonstrations
from mybot.agents.demonstrations import (
    EPISODE_ARRAYS,
    DemonstrationFormatError,
    DemonstrationWriter,
    load_demonstrations,
)
from mybot.agents.minari_dataset import (
    dataset_id_for,
    datasets_path,
    is_minari_dataset,
    write_minari_dataset,
)
from mybot.agents.replay_seeding import seed_replay_buffer
from mybot.experiments.studies.demonstrations import main as demos

torch.set_num_threads(1)
PAPER = "mybot_env:MyBotArm-v0"
KWARGS = {"horizon": 20, "reset_noise_scale": 0.01}
DATASET_ID = "mybot/paper/ddp-v0"


def _offline(monkeypatch: pytest.MonkeyPatch) -> None:
    """Make any remote call of Minari, and any socket connection, fail the test."""

    def refuse(*args, **kwargs):
        raise AssertionError("a code path tried to reach the network")

    monkeypatch.setattr(minari.storage.hosting, "get_cloud_storage", refuse)
    monkeypatch.setattr(minari.namespace, "get_cloud_storage", refuse)
    monkeypatch.setattr(socket.socket, "connect", refuse)


@pytest.fixture(scope="module")
def npz_set(tmp_path_factory):
    directory = tmp_path_factory.mktemp("npz")
    return collect_demonstrations(PAPER, 2, directory, env_kwargs=KWARGS, progress=False)


@pytest.fixture(scope="module")
def root(npz_set, tmp_path_factory):
    root = tmp_path_factory.mktemp("minari")
    with pytest.MonkeyPatch.context() as monkeypatch:
        _offline(monkeypatch)
        assert write_minari_dataset(npz_set, root, DATASET_ID) == root / DATASET_ID
    return root


def test_the_minari_dataset_loads_as_the_npz_arrays(npz_set, root):
    npz, loaded = load_demonstrations(npz_set), load_demonstrations(root / DATASET_ID)
    assert loaded.episodes == 2 and len(loaded) == 40
    for name in [*EPISODE_ARRAYS, "episode_starts", "episode_costs", "episode_seeds"]:
        expected, actual = getattr(npz, name), getattr(loaded, name)
        assert actual.dtype == expected.dtype, name
        np.testing.assert_array_equal(actual, expected, err_msg=name)
    assert loaded.metadata == {**npz.metadata, "minari_dataset_id": DATASET_ID}
    assert load_demonstrations(root / DATASET_ID / "data").episodes == 2
    assert is_minari_dataset(root / DATASET_ID) and not is_minari_dataset(npz_set)


def test_reading_touches_neither_the_network_nor_the_default_minari_folder(
    root, tmp_path, monkeypatch
):
    _offline(monkeypatch)
    with pytest.raises(AssertionError, match="network"):  # the guard is in place
        minari.list_remote_datasets()
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.delenv("MINARI_DATASETS_PATH", raising=False)
    assert load_demonstrations(root / DATASET_ID).episodes == 2
    assert not (tmp_path / ".minari").exists()


def test_minari_opens_it_and_recovers_the_env_that_reproduces_it(root, monkeypatch):
    _offline(monkeypatch)
    with datasets_path(root):
        assert DATASET_ID in minari.list_local_datasets()
        dataset = minari.load_dataset(DATASET_ID)
        env = dataset.recover_environment()
    assert env.spec.id == "MyBotArm-v0" and env.spec.kwargs == KWARGS
    metadata = dataset.storage.metadata
    assert metadata["mybot"]["expert"]["mode"] == "closed_loop"
    assert metadata["mybot"]["env_kwargs"] == KWARGS
    assert f"mujoco=={metadata['mybot']['versions']['mujoco']}" in metadata["requirements"]
    infos = list(dataset.storage.get_episode_metadata([0, 1]))
    assert [info["seed"] for info in infos] == [0, 1]
    assert {info["solver_status"] for info in infos} <= {
        "converged_gradient",
        "max_iterations",
        "converged_expected_reduction",
    }
    for episode, info in zip(dataset.iterate_episodes(), infos, strict=True):
        observation, _ = env.reset(seed=info["seed"])
        observations, rewards = [observation], []
        for action in episode.actions:
            observation, reward, terminated, truncated, _ = env.step(action)
            observations.append(observation)
            rewards.append(reward)
        np.testing.assert_array_equal(np.array(observations), episode.observations)
        np.testing.assert_array_equal(np.array(rewards), episode.rewards)
        assert truncated and not terminated and episode.truncations[-1]
        np.testing.assert_allclose(info["cost"], -episode.rewards.sum(), rtol=1e-12)
    env.close()


def test_behaviour_cloning_and_replay_seeding_accept_a_minari_dataset(root):
    demos = load_demonstrations(root / DATASET_ID)
    env = make_vec_env(PAPER, 1, env_kwargs=KWARGS)
    ppo = PPO("MlpPolicy", env, n_steps=64, seed=0, policy_kwargs={"net_arch": [16]})
    config = BehaviourCloningConfig(epochs=20, batch_size=20, learning_rate=1e-3)
    result = behaviour_clone(ppo, demos, config)
    assert result.fit_sizes == [40] and result.losses[-1] < result.losses[0]
    sac = SAC("MlpPolicy", env, seed=0, buffer_size=100, policy_kwargs={"net_arch": [16]})
    assert seed_replay_buffer(sac, demos).transitions == 40
    np.testing.assert_array_equal(sac.replay_buffer.observations[:40, 0], demos.observations)


def test_a_failed_rebuild_keeps_the_previous_dataset(npz_set, root, monkeypatch):
    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(minari, "create_dataset_from_buffers", interrupted)
    with pytest.raises(KeyboardInterrupt):
        write_minari_dataset(npz_set, root, DATASET_ID)
    assert load_demonstrations(root / DATASET_ID).episodes == 2
    assert not [path.name for path in root.iterdir() if path.name.startswith(".")]
    with pytest.raises(FileExistsError, match="replace=True"):
        write_minari_dataset(npz_set, root, DATASET_ID, replace=False)


def test_demos_study_writes_minari_datasets_and_a_rerun_extends(tmp_path, monkeypatch, capsys):
    _offline(monkeypatch)
    monkeypatch.chdir(tmp_path)  # a relative --out
    argv = ["--out", "sets", "--format", "minari", "--paper-and-random", "1"]
    argv += ["--env-kwargs", json.dumps({"horizon": 5}), "--no-progress"]
    assert demos(argv) == 0
    assert "MINARI_DATASETS_PATH=sets" in capsys.readouterr().out
    with datasets_path("sets"):
        assert set(minari.list_local_datasets()) == {"mybot/paper/ddp-v0", "mybot/reach/ddp-v1"}
        reach = minari.load_dataset("mybot/reach/ddp-v1")
        assert reach.total_episodes == 1 and reach.recover_environment().spec.kwargs == {
            "horizon": 5
        }
    # The npz store keeps the episodes; the same command again adds none, a larger count
    # extends the store and rebuilds the dataset.
    assert load_demonstrations(tmp_path / "sets/npz/mybot/reach/ddp-v1").episodes == 1
    assert demos(argv) == 0
    assert load_demonstrations("sets/mybot/reach/ddp-v1").episodes == 1
    argv[argv.index("--paper-and-random") + 1] = "2"
    assert demos(argv) == 0
    reach = load_demonstrations("sets/mybot/reach/ddp-v1")
    np.testing.assert_array_equal(reach.episode_seeds, [0, 1])
    assert reach.metadata["env_id"] == "mybot_env:MyBotArmReach-v1"


def test_a_reach_dataset_carries_the_scores_of_the_reference_and_the_optimum(
    root, tmp_path, monkeypatch
):
    """Two reaches, the last train one (planned for its scores) and the first validation one
    (its stored optimum): Minari's normalized score is 0 at the reference's mean return and about
    1 at the closed-loop DDP expert's own episodes. A dataset of a changed task carries none."""
    from mybot.agents.optimum import load_optimum
    from mybot.planning.plan import plan

    _offline(monkeypatch)
    reach = "mybot_env:MyBotArmReach-v1"
    npz = collect_demonstrations(reach, 2, tmp_path / "npz", seed=99_999, progress=False)
    planned, plan_task = [], minari_dataset.optimum_of_task

    def recorded(seed, **kwargs):
        planned.append(seed)
        return plan_task(seed, **kwargs)

    monkeypatch.setattr(minari_dataset, "optimum_of_task", recorded)
    write_minari_dataset(npz, tmp_path / "root", "mybot/reach/ddp-v1")
    assert planned == [99_999]  # the validation reach's scores are the stored ones
    with datasets_path(tmp_path / "root"):
        dataset = minari.load_dataset("mybot/reach/ddp-v1")
    env = gym.make(reach).unwrapped
    reference, optimum = [], []
    for seed in (99_999, 100_000):
        env.reset(seed=seed)
        reference.append(plan(task=env.task, max_iterations=1, coarse_factor=None).cost_history[0])
        optimum.append(plan(task=env.task).cost)
    assert optimum[1] == pytest.approx(load_optimum("validation").tasks[0].cost, rel=1e-6)
    metadata = dataset.storage.metadata
    assert metadata["ref_min_score"] == pytest.approx(-np.mean(reference), rel=1e-9)
    assert metadata["ref_max_score"] == pytest.approx(-np.mean(optimum), rel=1e-6)
    returns = [episode.rewards.sum() for episode in dataset.iterate_episodes()]
    assert minari.get_normalized_score(dataset, -np.mean(reference)) == pytest.approx(0, abs=1e-9)
    assert minari.get_normalized_score(dataset, np.mean(returns)) == pytest.approx(1, abs=1e-5)
    with datasets_path(root):  # the paper task with a horizon of 20 steps: no known optimum
        paper = minari.load_dataset(DATASET_ID)
    with pytest.raises(ValueError, match="Reference score not provided"):
        minari.get_normalized_score(paper, np.zeros(1))


def test_demos_study_checks_the_dataset_id(tmp_path):
    with pytest.raises(SystemExit, match="--dataset-id goes with"):
        demos(["--out", str(tmp_path), "--dataset-id", "a/b-v0"])
    argv = ["--out", str(tmp_path), "--format", "minari", "--env", PAPER]
    with pytest.raises(SystemExit, match="--dataset-id: Malformed dataset ID"):
        demos([*argv, "--dataset-id", "no version/"])
    with pytest.raises(SystemExit, match="no dataset id is defined for 'CartPole-v1'"):
        demos([*argv[:-1], "CartPole-v1"])
    assert not list(tmp_path.iterdir())  # refused before collecting anything


def test_dataset_ids_follow_env_and_expert_mode():
    assert dataset_id_for(PAPER) == "mybot/paper/ddp-v0"
    assert dataset_id_for("mybot_env:MyBotArmReach-v0", "mpc") == "mybot/reach/ddp-mpc-v0"
    assert dataset_id_for("mybot_env:MyBotArmReach-v1") == "mybot/reach/ddp-v1"
    assert dataset_id_for("MyBotArm-v0", "open_loop", version=2) == "mybot/paper/ddp-open-loop-v2"
    with pytest.raises(ValueError, match="--dataset-id"):
        dataset_id_for("CartPole-v1")


def test_unchained_episodes_and_foreign_datasets_are_refused(npz_set, tmp_path):
    episode = next(minari_dataset.iter_episodes(npz_set))
    shuffled = episode.__class__(
        **{name: getattr(episode, name) for name in EPISODE_ARRAYS if name != "observations"},
        observations=episode.observations[::-1].copy(),
        seed=0,
        cost=episode.cost,
    )
    DemonstrationWriter(tmp_path / "bad", {"env_id": PAPER, "env_kwargs": KWARGS}).write(shuffled)
    with pytest.raises(DemonstrationFormatError, match="only chained episodes"):
        write_minari_dataset(tmp_path / "bad", tmp_path / "root", DATASET_ID)
    # A hand-written set (no expert metadata) whose episodes chain converts.
    DemonstrationWriter(tmp_path / "plain", {"env_id": PAPER, "env_kwargs": KWARGS}).write(episode)
    plain = load_demonstrations(write_minari_dataset(tmp_path / "plain", tmp_path, "plain/set-v1"))
    np.testing.assert_array_equal(plain.observations, episode.observations)
    assert plain.metadata["env_kwargs"] == KWARGS and "expert" not in plain.metadata
    with datasets_path(tmp_path / "foreign"):
        buffer = EpisodeBuffer(
            observations=np.zeros((3, 46)),
            actions=np.zeros((2, 7)),
            rewards=[0.0, 0.0],
            terminations=[False, False],
            truncations=[False, True],
            infos={},
        )
        with warnings.catch_warnings():  # Minari warns of the missing author, etc.
            warnings.simplefilter("ignore")
            minari.create_dataset_from_buffers("other/set-v0", [buffer], env=gym.make(PAPER))
    with pytest.raises(DemonstrationFormatError, match="not written by the demonstrations study"):
        load_demonstrations(tmp_path / "foreign" / "other/set-v0")
