"""DAgger on fresh reaches with MPC labels: the labels, a tiny run, and the errors."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th

from mybot.agents.distillation import DistillationConfig, distill, load_or_plan, residual_env
from mybot.agents.expert import DDPExpert
from mybot.agents.fresh_dagger import (
    METHOD,
    FreshDaggerConfig,
    distilled_prior,
    fresh_dagger,
    learner_rollout,
)
from mybot.agents.residual_policy import (
    PolicyRecord,
    ResidualNetwork,
    ResidualReachPolicy,
    ensemble_policy,
    load_residual_policy,
    weights_digest,
)
from mybot.agents.task_splits import TASK_FAMILY_ENV_ID, split_seeds
from mybot.experiments.cli import main

STEPS = 200  # a reach episode


@pytest.fixture(scope="module")
def prior_dir(tmp_path_factory):
    """A policy distilled from two reaches, one epoch, no DAgger: weak, so it leaves the plan."""
    out = tmp_path_factory.mktemp("prior")
    config = DistillationConfig(
        tasks=2, noise_levels=(0.0,), dagger_rounds=0, hidden=(16,), epochs=1
    )
    distill(config, out)
    return out


def test_the_labels_are_the_mpc_experts_actions_on_the_learners_own_states(prior_dir):
    learner = load_residual_policy(prior_dir)
    seed = split_seeds("train", 3)[2]  # a reach the prior was not distilled on
    (plan,) = load_or_plan([seed], prior_dir / "plans")
    env = residual_env(learner.residual_scale)
    expert = DDPExpert(TASK_FAMILY_ENV_ID, mode="mpc")
    rollout = learner_rollout(env, seed, learner, expert)
    observations, labels = rollout.observations, rollout.labels
    assert observations.shape == (STEPS, 74) and labels.shape == (STEPS, 7)
    # the states are the learner's: its own actions replayed give the same episode
    replayed, _ = env.reset(seed=seed)
    wrapper = env.unwrapped_residual
    references, rewards, range_rewards = [], [], []
    for step in range(STEPS):
        assert np.array_equal(replayed, observations[step])
        references.append(wrapper.reference_torque_rate())
        action = learner.residual(replayed[None])[0] / wrapper.residual_scale
        replayed, reward, _, _, info = env.step(action)
        rewards.append(reward)
        range_rewards.append(info["reward_joint_range"])
    # its J and joint-range term are the replay's rewards summed, negated (eq. 7)
    assert rollout.cost == pytest.approx(-sum(rewards), rel=1e-12)
    assert rollout.joint_range_cost == pytest.approx(-sum(range_rewards), rel=1e-12, abs=0)
    env.close()
    expert.close()
    torque_rates = labels + np.array(references)
    # at the start the arm is on the plan, and the MPC re-plan from there is the DDP plan
    assert np.allclose(torque_rates[0], plan.controls[0], atol=1e-6 * np.abs(plan.controls).max())
    # off the plan, MPC's label is not the plan's linear law at the learner's state
    states = observations[:, :21]
    linear_law = [plan.torque_rate(i, x) for i, x in enumerate(states)]
    drift = np.abs(states - plan.states[:STEPS]).max(axis=1)
    assert drift[-1] > 1e-3
    assert not np.allclose(torque_rates[drift > 1e-3], np.array(linear_law)[drift > 1e-3])


def test_a_tiny_run_refits_the_mlp_on_the_prior_and_records_it(prior_dir, tmp_path):
    config = FreshDaggerConfig(fresh_tasks=1, rounds=1, epochs=1, fresh_noise_levels=(0.0,))
    out = tmp_path / "fresh"
    policy = fresh_dagger(prior_dir, out, config, plan_cache=prior_dir / "plans")
    loaded, prior = load_residual_policy(out), load_residual_policy(prior_dir)
    training = loaded.record.training
    assert training["method"] == METHOD and training["prior_sha256"] == weights_digest(prior_dir)
    assert training["prior_training"] == prior.record.training
    # the prior's 2 reaches: DART at its noise level and one DAgger round; 1 fresh: DART and MPC
    (entry,) = training["rounds"]
    assert entry["samples"] == (2 + 2 + 1 + 1) * STEPS
    assert entry["fresh_seeds"] == [split_seeds("train", 3)[2]] * 2
    fresh_state, prior_state = loaded.network.state_dict(), prior.network.state_dict()
    for name in ("feedback", "observation_mean", "observation_std", "label_std"):
        assert th.equal(fresh_state[name], prior_state[name])
    assert not th.equal(fresh_state["mlp.0.weight"], prior_state["mlp.0.weight"])
    observation = np.random.default_rng(0).standard_normal((3, 74))
    assert np.allclose(loaded.residual(observation), policy.residual(observation))


def test_bad_priors_and_settings_raise_clear_errors(prior_dir, tmp_path, capsys):
    with pytest.raises(ValueError, match="fresh_tasks >= rounds"):
        FreshDaggerConfig(fresh_tasks=1, rounds=2)
    with pytest.raises(ValueError, match="dagger_beta"):
        FreshDaggerConfig(dagger_beta=1.0)
    with pytest.raises(ValueError, match="fresh_noise_levels"):
        FreshDaggerConfig(fresh_noise_levels=(float("nan"),))
    ensemble = ensemble_policy([prior_dir, prior_dir]).save(tmp_path / "ensemble")
    with pytest.raises(ValueError, match="itself an ensemble of 2; name its members as"):
        distilled_prior(ensemble)
    member, digest = distilled_prior(f"{ensemble}:1")  # a member of an ensemble is a prior
    assert digest == weights_digest(prior_dir)
    prior = load_residual_policy(prior_dir)
    assert member.record.members == 1 and member.record.training == prior.record.training
    record = PolicyRecord(
        env_id=TASK_FAMILY_ENV_ID,
        env_kwargs={"reference_residual": True, "residual_scale": 8.0},
        hidden=[16],
        training={"method": "residual ARS fine-tuning"},
    )
    tuned = ResidualReachPolicy(ResidualNetwork((16,)), record).save(tmp_path / "tuned")
    with pytest.raises(ValueError, match="not written by `mybot distill`.*ARS"):
        distilled_prior(tuned)
    with pytest.raises(SystemExit, match="mybot fresh-dagger: .*ensemble"):
        main(["fresh-dagger", "--prior", str(ensemble), "--out", str(tmp_path / "x")])
    with pytest.raises(SystemExit, match="fresh_tasks >= rounds"):
        main(["fresh-dagger", "--prior", str(prior_dir), "--out", str(tmp_path / "x"),
              "--fresh-tasks", "1", "--rounds", "3"])  # fmt: skip
    assert not (tmp_path / "x").exists()
