"""DAgger on the reaches where a policy meets a joint range: the screening, a tiny run on the
shipped ensemble, and the errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch as th

from mybot.agents.distillation import residual_env
from mybot.agents.fresh_dagger import learner_rollout
from mybot.agents.hard_reach_dagger import (
    METHOD,
    HardReachDaggerConfig,
    hard_reach_dagger,
    members,
)
from mybot.agents.residual_policy import load_residual_policy, named_policy, weights_digest
from mybot.experiments.cli import main

ENSEMBLE = Path(__file__).parents[1] / "experiments" / "policies" / "reach-ensemble-fresh"
STEPS = 200  # a reach episode
# train reaches 2514-2516: the shipped ensemble meets a joint range on 2515 alone
FIRST, HARD_SEED = 2514, 2515


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("hard")
    config = HardReachDaggerConfig(
        first_task=FIRST, screen_tasks=3, hard_tasks=2, anchor_tasks=1, rounds=1, epochs=1
    )
    return out, hard_reach_dagger(ENSEMBLE, out, config)


def test_the_hard_set_is_the_screened_reaches_that_met_a_range(tiny_run):
    out, _ = tiny_run
    training = load_residual_policy(out).record.training
    prior = load_residual_policy(ENSEMBLE)
    env = residual_env(prior.residual_scale)
    costs = [learner_rollout(env, seed, prior).joint_range_cost for seed in (2514, 2515, 2516)]
    env.close()
    assert costs[1] > 1e-4 and costs[0] == costs[2] == 0.0  # an independent rollout agrees
    # hard_tasks=2, but only one reach met a range: the hard set holds just that one
    assert training["hard_seeds"] == [HARD_SEED]
    assert training["screening"]["with_joint_range_cost"] == 1
    assert training["screening"]["mean_joint_range_cost"] == pytest.approx(costs[1] / 3)
    (entry,) = training["rounds"]
    assert entry["hard_joint_range_cost_before"] == pytest.approx(costs[1], rel=1e-9)
    assert entry["samples"] == STEPS


def test_a_tiny_run_fits_every_member_and_keeps_their_gains(tiny_run):
    out, policy = tiny_run
    loaded, prior = load_residual_policy(out), load_residual_policy(ENSEMBLE)
    training = loaded.record.training
    assert training["method"] == METHOD and training["prior_sha256"] == weights_digest(ENSEMBLE)
    assert loaded.record.members == prior.record.members == 6
    assert len(training["rounds"][0]["losses"]) == 6
    for new, old in zip(members(loaded), members(prior), strict=True):
        assert th.equal(new.feedback, old.feedback)
        assert th.equal(new.observation_mean, old.observation_mean)
        assert not th.equal(new.mlp[0].weight, old.mlp[0].weight)
    observation = np.random.default_rng(0).standard_normal((3, 74))
    assert np.allclose(loaded.residual(observation), policy.residual(observation))
    member, source = named_policy(f"{out}:2")  # members stay addressable as DIR:K
    assert source["member_of"] == f"{ENSEMBLE}:2"
    with th.no_grad():
        third = members(loaded)[2](th.as_tensor(observation)).numpy()
    assert np.allclose(member.residual(observation), third)


def test_bad_settings_and_a_policy_that_meets_no_range_raise_clear_errors(tmp_path):
    with pytest.raises(ValueError, match="exceed the 10 screened reaches"):
        HardReachDaggerConfig(screen_tasks=10, hard_tasks=8, anchor_tasks=3)
    with pytest.raises(ValueError, match="learning_rate must be > 0"):
        HardReachDaggerConfig(learning_rate=0.0)
    config = HardReachDaggerConfig(first_task=FIRST, screen_tasks=1, hard_tasks=1, anchor_tasks=0)
    with pytest.raises(ValueError, match="met no joint range on the 1 screened reaches"):
        hard_reach_dagger(ENSEMBLE, tmp_path / "none", config)
    with pytest.raises(SystemExit, match="mybot hard-dagger: .*holds no residual reach policy"):
        main(["hard-dagger", "--prior", str(tmp_path), "--out", str(tmp_path / "x")])
    assert not (tmp_path / "x").exists() and not (tmp_path / "none").exists()
