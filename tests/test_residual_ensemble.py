"""Ensembles of distilled reach policies: the mean residual, saving, loading and clear errors."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
import torch as th

from mybot.agents.benchmark import benchmark_policy
from mybot.agents.fine_tuning import PriorCorrection
from mybot.agents.policies import RunPolicy
from mybot.agents.residual_policy import (
    POLICY_WEIGHTS,
    PolicyRecord,
    ResidualReachPolicy,
    ensemble_policy,
    load_residual_policy,
)
from mybot.agents.task_splits import TASK_FAMILY_ENV_ID
from mybot.experiments.cli import main

KWARGS = {"reference_residual": True, "residual_scale": 8.0}


def save_member(directory, seed, hidden=(16,), kwargs=KWARGS):
    """A small random policy saved like `mybot distill`'s."""
    th.manual_seed(seed)
    record = PolicyRecord(
        env_id=TASK_FAMILY_ENV_ID,
        env_kwargs=dict(kwargs),
        hidden=list(hidden),
        training={"seed": seed},
    )
    network = record.network()
    with th.no_grad():
        network.label_std.uniform_(0.1, 0.3)
        network.observation_std.uniform_(0.5, 2.0)
        network.feedback.normal_(0.0, 0.05)
    return ResidualReachPolicy(network, record).save(directory)


@pytest.fixture()
def members(tmp_path):
    return [save_member(tmp_path / f"member-{k}", seed=k) for k in range(3)]


def test_the_ensemble_acts_with_the_members_mean_residual_and_reloads(members, tmp_path):
    observations = np.random.default_rng(0).standard_normal((12, 74))
    ensemble = ensemble_policy(members)
    mean = np.mean([load_residual_policy(m).residual(observations) for m in members], axis=0)
    assert np.allclose(ensemble.residual(observations), mean, rtol=0, atol=1e-12)
    assert np.allclose(ensemble.predict(observations)[0], np.clip(mean / 8.0, -1, 1))
    loaded = load_residual_policy(ensemble.save(tmp_path / "ensemble"))
    assert loaded.record.members == 3
    assert np.array_equal(loaded.residual(observations), ensemble.residual(observations))
    sources = loaded.record.training["members"]
    assert [s["source"] for s in sources] == [str(m) for m in members]
    assert [s["training"] for s in sources] == [{"seed": 0}, {"seed": 1}, {"seed": 2}]
    digest = hashlib.sha256((members[1] / POLICY_WEIGHTS).read_bytes()).hexdigest()
    assert sources[1]["sha256"] == digest


def test_the_command_writes_a_policy_that_the_benchmark_scores(members, tmp_path):
    main(["ensemble", "--out", str(tmp_path / "ensemble"), *map(str, members[:2])])
    factory = RunPolicy(tmp_path / "ensemble")
    assert factory.env_kwargs() == KWARGS
    result = benchmark_policy(factory, count=1, env_kwargs=factory.env_kwargs(), progress=False)
    assert len(result.tasks) == 1 and np.isfinite(result.tasks[0].ratio)


def test_bad_members_raise_clear_errors(members, tmp_path):
    with pytest.raises(ValueError, match="at least 2 member policies"):
        ensemble_policy(members[:1])
    other = save_member(tmp_path / "wide", seed=5, hidden=(8, 8))
    with pytest.raises(ValueError, match="members must agree"):
        ensemble_policy([members[0], other])
    scaled = save_member(tmp_path / "scaled", seed=6, kwargs={**KWARGS, "residual_scale": 4.0})
    with pytest.raises(ValueError, match="members must agree"):
        ensemble_policy([members[0], scaled])
    nested = ensemble_policy(members[:2]).save(tmp_path / "nested")
    with pytest.raises(ValueError, match="is itself an ensemble"):
        ensemble_policy([nested, members[2]])
    with pytest.raises(ValueError, match="holds no residual reach policy"):
        ensemble_policy([members[0], tmp_path])
    with pytest.raises(ValueError, match="fine-tune a single distilled policy"):
        PriorCorrection(load_residual_policy(nested))
    with pytest.raises(SystemExit, match="mybot ensemble: an ensemble needs at least 2"):
        main(["ensemble", "--out", str(tmp_path / "one"), str(members[0])])


def test_a_member_of_an_ensemble_is_named_dir_colon_k(members, tmp_path):
    """``DIR:K`` takes member K out of a saved ensemble: an ensemble of two such members and a
    third single policy acts as the ensemble of the three original directories."""
    observations = np.random.default_rng(1).standard_normal((8, 74))
    pair = ensemble_policy(members[:2]).save(tmp_path / "pair")
    regrouped = ensemble_policy([f"{pair}:1", f"{pair}:0", members[2]])
    original = ensemble_policy([members[1], members[0], members[2]])
    assert np.allclose(
        regrouped.residual(observations), original.residual(observations), atol=1e-12
    )
    sources = regrouped.record.training["members"]
    assert [s["source"] for s in sources[:2]] == [f"{pair}:1", f"{pair}:0"]
    assert sources[0]["member_of"] == str(members[1]) and sources[0]["training"] == {"seed": 1}
    assert (
        sources[0]["member_sha256"]
        == hashlib.sha256((members[1] / POLICY_WEIGHTS).read_bytes()).hexdigest()
    )
    main(["ensemble", "--out", str(tmp_path / "cli"), f"{pair}:0", str(members[2])])
    assert load_residual_policy(tmp_path / "cli").record.members == 2
    with pytest.raises(ValueError, match="K must be below 2"):
        ensemble_policy([f"{pair}:2", members[2]])
    with pytest.raises(ValueError, match="a single policy, name it without :K"):
        ensemble_policy([f"{members[0]}:0", members[2]])
    with pytest.raises(ValueError, match=f"name its members as {pair}:K, K from 0 to 1"):
        ensemble_policy([pair, members[2]])


def test_members_of_two_versions_of_one_env_make_an_ensemble_of_the_newer(members, tmp_path):
    """A member trained on MyBotArmReach-v0 and one on v1 share their spaces: they average, and
    the ensemble acts in v1; another env is refused."""

    def saved_with_env(source, env_id, name):
        policy = load_residual_policy(source)
        policy.record.env_id = env_id
        return policy.save(tmp_path / name)

    old = saved_with_env(members[0], "MyBotArmReach-v0", "old")
    assert ensemble_policy([old, members[1]]).record.env_id == "MyBotArmReach-v1"
    assert ensemble_policy([members[1], old]).record.env_id == "MyBotArmReach-v1"
    paper = saved_with_env(members[0], "MyBotArm-v0", "paper")
    with pytest.raises(ValueError, match="members must agree"):
        ensemble_policy([paper, members[1]])


def test_members_that_observe_the_joint_range_distances_make_an_ensemble_of_their_size(tmp_path):
    kwargs = {**KWARGS, "joint_range_observation": True}
    members = [save_member(tmp_path / f"jr-{k}", seed=k, kwargs=kwargs) for k in range(2)]
    observations = np.random.default_rng(1).standard_normal((5, 88))
    ensemble = load_residual_policy(ensemble_policy(members).save(tmp_path / "jr-ensemble"))
    mean = np.mean([load_residual_policy(m).residual(observations) for m in members], axis=0)
    assert np.allclose(ensemble.residual(observations), mean, rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match=r"observations must have shape \(88,\)"):
        ensemble.predict(np.zeros(74))
    factory = RunPolicy(tmp_path / "jr-ensemble")
    assert factory.env_kwargs() == kwargs
    result = benchmark_policy(factory, count=1, env_kwargs=factory.env_kwargs(), progress=False)
    assert np.isfinite(result.tasks[0].ratio)
    with pytest.raises(ValueError, match="members must agree"):
        ensemble_policy([members[0], save_member(tmp_path / "plain", seed=3)])


def test_a_benchmark_store_is_not_reused_for_other_weights_at_the_same_path(members, tmp_path):
    """The per-task store of ``mybot benchmark --out`` belongs to the weights it scored: a
    policy saved anew at the same path is refused the old scores, not given them."""
    directory, store = tmp_path / "policy", tmp_path / "scores"
    load_residual_policy(members[0]).save(directory)
    kwargs = RunPolicy(directory).env_kwargs()
    first = benchmark_policy(RunPolicy(directory), count=1, env_kwargs=kwargs, progress=False,
                             label="p", store=store)  # fmt: skip
    again = benchmark_policy(RunPolicy(directory), count=1, env_kwargs=kwargs, progress=False,
                             label="p", store=store)  # fmt: skip
    assert again.tasks == first.tasks  # the same weights: the stored score
    load_residual_policy(members[1]).save(directory)
    with pytest.raises(ValueError, match="holds the finished units"):
        benchmark_policy(RunPolicy(directory), count=1, env_kwargs=kwargs, progress=False,
                         label="p", store=store)  # fmt: skip
