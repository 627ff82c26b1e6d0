"""Distillation of the DDP expert into the residual reach policy: labels, fit, save and load."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch as th

from mybot.agents import distillation
from mybot.agents.benchmark import benchmark_policy
from mybot.agents.distillation import (
    DistillationConfig,
    distill,
    fit,
    load_or_plan,
    plan_task,
    residual_env,
    rollout_samples,
    stabilized_gains,
)
from mybot.agents.policies import RunPolicy
from mybot.agents.residual_policy import (
    ResidualNetwork,
    load_residual_policy,
    mean_feedback_gain,
)
from mybot.agents.task_splits import TASK_FAMILY_ENV_ID
from mybot.experiments.cli import main
from mybot.planning.plan import plan
from mybot.planning.presets import preset_provider
from mybot.planning.problem import MyBotProblem
from mybot_env.envs.reference_residual import STATE_ERROR


@pytest.fixture(scope="module")
def expert():
    return plan_task(3)


def test_labels_on_the_plan_are_the_plans_controls_and_replay_its_cost(expert):
    env = residual_env(8.0)
    observations, labels = rollout_samples(env, expert, np.random.default_rng(0))
    reference = env.unwrapped.reference
    assert np.allclose(labels + reference.actions, expert.controls, rtol=0, atol=1e-9)
    assert (
        np.max(np.abs(observations[:, STATE_ERROR] + reference.states[:-1] - expert.states[:-1]))
        < 1e-9
    )
    total = 0.0
    env.reset(seed=expert.seed)
    for label in labels:
        total += env.step(label / 8.0)[1]
    assert -total == pytest.approx(expert.cost, rel=1e-9)


def test_labels_off_the_plan_follow_the_ddp_feedback_law(expert):
    env = residual_env(8.0)
    rng = np.random.default_rng(1)
    observations, labels = rollout_samples(env, expert, rng, noise=2.0)
    arm = env.unwrapped
    states = observations[:, STATE_ERROR] + arm.reference.states[: len(labels)]
    assert np.max(np.abs(states - expert.states[: len(labels)])) > 1e-4  # it did leave the plan
    law = [expert.torque_rate(i, x) - arm.reference.actions[i] for i, x in enumerate(states)]
    assert np.allclose(labels, law, rtol=0, atol=1e-9)


def test_fit_lowers_the_loss_and_the_linear_part_is_the_mean_gain(expert):
    env = residual_env(8.0)
    rng = np.random.default_rng(0)
    samples = [rollout_samples(env, expert, rng, noise) for noise in (0.0, 1.0)]
    observations = np.concatenate([o for o, _ in samples])
    labels = np.concatenate([y for _, y in samples])
    network = ResidualNetwork((32,))
    gain = mean_feedback_gain([expert.gains])
    network.set_statistics(gain, observations, labels)
    assert np.allclose(network.linear_part(observations), observations[:, STATE_ERROR] @ gain.T)
    generator = th.Generator().manual_seed(0)
    first = fit(network, observations, labels, 1, 1e-3, 64, generator)
    later = fit(network, observations, labels, 20, 1e-3, 64, generator)
    assert later < 0.5 * first


def test_distill_saves_a_policy_that_reloads_identically_and_plans_nothing_twice(
    tmp_path, monkeypatch
):
    config = DistillationConfig(
        tasks=2, noise_levels=(0.0,), dagger_rounds=1, hidden=(16,), epochs=2, dagger_epochs=1
    )
    policy = distill(config, tmp_path)
    loaded = load_residual_policy(tmp_path)
    env = residual_env(config.residual_scale)
    observation, _ = env.reset(seed=100_000)
    assert np.array_equal(policy.predict(observation)[0], loaded.predict(observation)[0])
    assert [r["round"] for r in loaded.record.training["rounds"]] == [0, 1]

    def no_planning(seed):
        raise AssertionError("planned again although the plans are cached")

    monkeypatch.setattr(distillation, "plan_task", no_planning)
    again = load_or_plan([0, 1], tmp_path / "plans")
    assert [p.seed for p in again] == [0, 1]
    factory = RunPolicy(tmp_path)
    assert factory.env_kwargs() == {"reference_residual": True, "residual_scale": 8.0}
    result = benchmark_policy(factory, count=2, env_kwargs=factory.env_kwargs(), progress=False)
    assert len(result.tasks) == 2 and all(np.isfinite(t.ratio) for t in result.tasks)


def test_a_policy_distilled_with_the_joint_range_distances_observes_and_records_them(tmp_path):
    config = DistillationConfig(
        tasks=1, noise_levels=(0.0,), dagger_rounds=0, hidden=(8,), epochs=1,
        joint_range_observation=True,
    )  # fmt: skip
    policy = distill(config, tmp_path)
    kwargs = {"reference_residual": True, "residual_scale": 8.0, "joint_range_observation": True}
    assert load_residual_policy(tmp_path).record.env_kwargs == kwargs
    env = residual_env(8.0, joint_range_observation=True)
    observation, _ = env.reset(seed=100_000)
    assert observation.shape == (88,) and policy.network.observation_mean.shape == (88,)
    # the fitted statistics span the new entries: the distances vary over the data
    assert np.all(policy.network.observation_std[74:].numpy() > 1e-3)
    assert np.all(np.abs(policy.predict(observation)[0]) <= 1.0)
    with pytest.raises(ValueError, match=r"observations must have shape \(88,\)"):
        policy.predict(observation[:74])


def test_bad_inputs_raise_clear_errors(tmp_path):
    with pytest.raises(ValueError, match="noise_levels"):
        DistillationConfig(noise_levels=(-1.0,))
    with pytest.raises(ValueError, match="dagger_beta"):
        DistillationConfig(dagger_beta=1.0)
    with pytest.raises(ValueError, match="holds no residual reach policy"):
        load_residual_policy(tmp_path)
    policy_dir = tmp_path / "p"
    with pytest.raises(ValueError, match="observations must have shape"):
        distill(
            DistillationConfig(
                tasks=1, noise_levels=(0.0,), dagger_rounds=0, hidden=(8,), epochs=1
            ),
            policy_dir,
        ).predict(np.zeros(46))


def test_stabilized_gains_add_joint_tracking_to_the_plans_own_feedback():
    env = residual_env(8.0)
    env.reset(seed=3)
    arm = env.unwrapped
    result = plan(task=arm.task, model=arm.model)
    problem = MyBotProblem(arm.model, arm.reference, provider=preset_provider(arm.model, "default"))
    unweighted = stabilized_gains(problem, result.X, result.U, 0.0)
    assert np.allclose(unweighted, result.K, rtol=1e-3, atol=1e-3 * np.abs(result.K).max())

    def joint_drift(gains: np.ndarray) -> float:
        rng = np.random.default_rng(5)
        env.reset(seed=3)
        drift = 0.0
        for i in range(len(result.U)):
            x = arm.state
            drift = max(drift, float(np.abs(x[:7] - result.X[i, :7]).max()))
            u = result.U[i] + gains[i] @ (x - result.X[i]) + 2.0 * rng.standard_normal(7)
            env.step((u - arm.reference.actions[i]) / 8.0)
        return drift

    stabilized = stabilized_gains(problem, result.X, result.U, 1e-3)
    assert joint_drift(stabilized) < 0.7 * joint_drift(result.K)


def test_command_defaults_are_the_configs():
    from mybot.experiments.commands import distill as command

    config = DistillationConfig()
    assert (
        config.tasks,
        config.noise_levels,
        config.dagger_rounds,
    ) == (command.TASKS, command.NOISE_LEVELS, command.DAGGER_ROUNDS)
    assert (config.hidden, config.epochs) == (command.HIDDEN, command.EPOCHS)


def test_the_command_keeps_plans_in_the_given_cache(tmp_path):
    out, cache = tmp_path / "policy", tmp_path / "shared-plans"
    main(["distill", "--out", str(out), "--tasks", "1", "--rounds", "0", "--noise", "0",
          "--hidden", "8", "--epochs", "1", "--plans", str(cache), "--workers", "1"])  # fmt: skip
    assert [p.name for p in cache.iterdir()] == ["plans-000000-1.npz"]
    assert not (out / "plans").exists() and load_residual_policy(out).record.hidden == [8]


def test_a_plan_cache_of_another_env_is_refused(tmp_path):
    """Plans are per reach seed and env: a block written for v0's reaches (before blocks named
    their env) must not stand in for the task family's."""
    cache = tmp_path / "plans"
    load_or_plan([0], cache)
    block = cache / "plans-000000-1.npz"
    with np.load(block) as stored:
        assert str(stored["env_id"]) == TASK_FAMILY_ENV_ID
        old = {key: stored[key] for key in stored.files if key != "env_id"}
    np.savez(block, **old)
    with pytest.raises(ValueError, match="holds plans of MyBotArmReach-v0's reaches"):
        load_or_plan([0], cache)


def test_the_command_scores_against_a_given_validation_optimum_and_refuses_a_short_one(
    tmp_path,
):
    from mybot.agents.optimum import compute_optimum, write_optimum

    table = tmp_path / "optimum-validation.json"
    write_optimum(compute_optimum("validation", 1, 1, progress=False), table)
    out = tmp_path / "policy"
    command = ["distill", "--out", str(out), "--tasks", "1", "--rounds", "0", "--noise", "0",
               "--hidden", "8", "--epochs", "1", "--workers", "1",
               "--validation-optimum", str(table)]  # fmt: skip
    with pytest.raises(SystemExit, match="only read with --validation-tasks"):
        main(command)  # a table given but no validation asked for
    with pytest.raises(SystemExit, match="fewer than --validation-tasks 2"):
        main([*command, "--validation-tasks", "2"])
    assert not (out / "policy.pt").exists()  # refused before the fit
    main([*command, "--validation-tasks", "1"])
    scored = json.loads((out / "validation" / "benchmark.json").read_text())
    assert [task["seed"] for task in scored["tasks"]] == [
        entry["seed"] for entry in json.loads(table.read_text())["tasks"]
    ]
