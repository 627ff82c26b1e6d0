"""The learning pipeline's parts: the rollout, the labels, the DAgger round, the anchors, the
task sampler and the recipe schema."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from mybot.agents.expert import DDPExpert
from mybot.agents.learning import labelers
from mybot.agents.learning.dagger import (
    Collect,
    Round,
    Workspace,
    anchor_samples,
    dagger,
    screen,
)
from mybot.agents.learning.dataset import DatasetStore
from mybot.agents.learning.labelers import (
    PlanLabeler,
    load_or_plan,
    plan_task,
    stabilized_gains,
)
from mybot.agents.learning.learner import NetworkPolicy, combine, members, new_network
from mybot.agents.learning.policy import network_residuals
from mybot.agents.learning.recipe import parse_recipe
from mybot.agents.learning.rollout import COST_TERMS, rollout
from mybot.agents.learning.tasks import TrainReaches, anchor_reaches, hard_reaches
from mybot.agents.task_splits import TASK_FAMILY_ENV_ID
from mybot.planning.plan import plan
from mybot.planning.presets import preset_provider
from mybot.planning.problem import MyBotProblem
from mybot_env.envs.arguments import OBSERVATION_DIM
from mybot_env.envs.reference_residual import STATE_ERROR

KWARGS = {"reference_residual": True, "residual_scale": 8.0}
STEPS = 200  # a reach episode


@pytest.fixture(scope="module")
def expert_plan():
    return plan_task(3)


@pytest.fixture
def env():
    env = gym.make(TASK_FAMILY_ENV_ID, **KWARGS)
    yield env
    env.close()


def test_labels_on_the_plan_are_its_controls_and_replay_its_cost(expert_plan, env):
    played = rollout(env, 3, labeler=PlanLabeler({3: expert_plan}))
    reference = env.unwrapped.reference
    assert played.expert_acted.all() and played.labels.shape == (STEPS, 7)
    assert np.allclose(played.labels + reference.actions, expert_plan.controls, rtol=0, atol=1e-9)
    states = played.visited[:, STATE_ERROR] + reference.states[:-1]
    assert np.max(np.abs(states - expert_plan.states[:-1])) < 1e-9
    env.reset(seed=3)  # an independent replay of the labels
    rewards = [env.step(label / 8.0)[1] for label in played.labels]
    assert -sum(rewards) == pytest.approx(expert_plan.cost, rel=1e-9)


def test_labels_off_the_plan_follow_its_feedback_law(expert_plan, env):
    played = rollout(
        env, 3, labeler=PlanLabeler({3: expert_plan}), noise=2.0, rng=np.random.default_rng(1)
    )
    reference = env.unwrapped.reference
    states = played.visited[:, STATE_ERROR] + reference.states[:-1]
    assert np.max(np.abs(states - expert_plan.states[:-1])) > 1e-4  # it did leave the plan
    law = [expert_plan.torque_rate(i, x) - reference.actions[i] for i, x in enumerate(states)]
    assert np.allclose(played.labels, law, rtol=0, atol=1e-9)
    executed = played.actions * 8.0 - played.labels  # the noise it added
    assert 1.5 < executed.std() < 2.5


def test_a_rollouts_cost_is_minus_its_rewards_and_the_sum_of_its_terms(expert_plan, env):
    network = new_network((16,), 74, seed=0)
    played = rollout(env, 4, NetworkPolicy(network, 8.0))
    env.reset(seed=4)
    replayed = [env.step(action) for action in played.actions]
    rewards = np.array([step[1] for step in replayed])
    assert np.array_equal(played.rewards, rewards)
    assert played.cost == pytest.approx(-rewards.sum(), rel=1e-12)
    terms = played.cost_terms
    assert set(terms) == set(COST_TERMS)
    assert sum(terms.values()) == pytest.approx(played.cost, rel=1e-12)
    for term in COST_TERMS:
        assert terms[term] == pytest.approx(-sum(s[4][f"reward_{term}"] for s in replayed))
    assert played.final_position_error == replayed[-1][4]["position_error"]
    assert not played.expert_acted.any() and played.labels is None
    with pytest.raises(ValueError, match="needs an rng"):
        rollout(env, 4, NetworkPolicy(network, 8.0), PlanLabeler({4: expert_plan}), beta=0.5)
    with pytest.raises(ValueError, match="a policy or a labeler"):
        rollout(env, 4)


def test_a_dagger_round_holds_the_learners_states_with_the_mpc_labels(tmp_path, env):
    network = new_network((16,), 74, seed=0)
    seed = 5
    workspace = Workspace(tmp_path, KWARGS, {}, seed=0, progress=False)
    round_ = Round("mpc", (seed,), (Collect("mpc", 0.0),), epochs=1, learning_rate=1e-3)
    before = NetworkPolicy(new_network((16,), 74, seed=0), 8.0)  # a copy of the learner
    (record,) = dagger(network, [round_], workspace, (0,))
    data = DatasetStore(tmp_path).read("mpc")
    assert data.observations.shape == (STEPS, 74) and data.labels.shape == (STEPS, 7)
    # the states are the learner's: its own actions replayed give the same episode
    learner = rollout(env, seed, before)
    assert np.array_equal(learner.visited, data.observations)
    assert record["learner_cost"] == pytest.approx(learner.cost, rel=1e-12)
    # the labels are what an independent MPC expert applies there, minus u*_i
    expert = DDPExpert(TASK_FAMILY_ENV_ID, mode="mpc")
    env.reset(seed=seed)
    references = env.unwrapped.reference.actions
    labels = [
        expert.predict(obs[:OBSERVATION_DIM], episode_start=np.array([i == 0]))[0]
        * expert.action_scale
        - references[i]
        for i, obs in enumerate(data.observations)
    ]
    expert.close()
    assert np.allclose(data.labels, labels, rtol=0, atol=1e-12)
    assert record["samples"] == STEPS and np.isfinite(record["losses"][0])


def test_anchors_are_each_members_own_labels_on_the_screened_states(tmp_path):
    ensemble = combine([new_network((8,), 74, seed=k) for k in (0, 1)], (8,))
    workspace = Workspace(tmp_path, KWARGS, {}, seed=0, progress=False)
    visits = screen(ensemble, [6, 7], workspace, (0,))
    assert [visit.seed for visit in visits] == [6, 7] and visits[0].labels is None
    anchors = anchor_samples(ensemble, visits, [7])
    assert np.array_equal(anchors.observations, visits[1].observations)
    for k, member in enumerate(members(ensemble)):
        assert np.array_equal(anchors.labels[k], network_residuals(member, visits[1].observations))
    # a round fitted on them keeps them: the stored anchors are the labels given
    round_ = Round("hard-1", (6,), (Collect("mpc", 0.0),), epochs=1, learning_rate=1e-3)
    before = [network_residuals(m, anchors.observations) for m in members(ensemble)]
    records = dagger(ensemble, [round_], workspace, (1,), anchors=anchors)
    assert len(records[0]["losses"]) == 2
    assert records[0]["samples"] == STEPS + len(anchors)
    assert np.array_equal(anchors.labels, np.stack(before))


def test_plans_are_cached_per_block_and_another_envs_block_is_refused(tmp_path, monkeypatch):
    cache = tmp_path / "plans"
    (first,) = load_or_plan([0], cache, progress=False)

    def no_planning(seed):
        raise AssertionError("planned again although the plan is cached")

    monkeypatch.setattr(labelers, "plan_task", no_planning)
    (again,) = load_or_plan([0], cache, progress=False)
    assert np.array_equal(first.gains, again.gains) and first.cost == again.cost
    block = cache / "plans-000000-1.npz"
    with np.load(block) as stored:
        assert str(stored["env_id"]) == TASK_FAMILY_ENV_ID
        old = {key: stored[key] for key in stored.files if key != "env_id"}
    np.savez(block, **old)  # a block written before blocks named their env (v0's reaches)
    with pytest.raises(ValueError, match="holds plans of MyBotArmReach-v0's reaches"):
        load_or_plan([0], cache, progress=False)


def test_stabilized_gains_add_joint_tracking_to_the_plans_own_feedback(env):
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


def test_train_reaches_come_in_order_and_hard_reaches_by_their_joint_range_cost():
    train = TrainReaches()
    assert train.take(3) == [0, 1, 2] and train.take(2) == [3, 4]
    seeds = [10, 11, 12, 13, 14]
    assert hard_reaches(seeds, [0.0, 2e-3, 0.0, 5e-3, 2e-3], 2) == [13, 11]
    assert hard_reaches(seeds, [0.0, 2e-3, 0.0, 5e-3, 2e-3], 9) == [13, 11, 14]
    with pytest.raises(ValueError, match="met no joint range on the 5 screened reaches"):
        hard_reaches(seeds, [0.0] * 5, 2)
    rng = np.random.default_rng(0)
    anchors = anchor_reaches(seeds, [13, 11], 2, rng)
    assert len(anchors) == 2 and set(anchors) <= {10, 12, 14} and anchors == sorted(anchors)
    with pytest.raises(ValueError, match="only 3 screened reaches are not hard"):
        anchor_reaches(seeds, [13, 11], 4, rng)


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({}, "missing key distill"),
        ({"distill": {}}, "missing key distill.reaches"),
        ({"distill": {"reaches": 2, "epoch": 3}}, "unknown key distill.epoch"),
        ({"distill": {"reaches": 2}, "member": 2}, "unknown key member "),
        ({"distill": {"reaches": "2"}}, "distill.reaches must be an integer"),
        ({"distill": {"reaches": 0}}, "distill.reaches must be at least 1"),
        ({"distill": {"reaches": 2, "noise": [-1]}}, "distill.noise must be one or more"),
        ({"distill": {"reaches": 2, "dagger_beta": 1.0}}, r"dagger_beta must lie in \[0, 1\)"),
        ({"distill": {"reaches": 2}, "fresh": {"reaches": 1, "rounds": 2}}, "fresh.reaches"),
        ({"distill": {"reaches": 2}, "hard": {"screen": 3}}, "exceed the 3 screened reaches"),
        ({"distill": {"reaches": 2}, "joint_range_observation": 1}, "must be true or false"),
        ({"distill": {"reaches": 2}, "hidden": 64}, "hidden must be a list"),
        ("distill", "must be a mapping"),
    ],
)
def test_a_bad_recipe_is_refused_naming_the_key(data, message):
    with pytest.raises(ValueError, match=message):
        parse_recipe(data)
