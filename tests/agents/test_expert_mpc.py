"""The MPC re-plan's pieces: the tail problem, its closed-loop warm start and episode tracking."""

import gymnasium as gym
import numpy as np
import pytest

import mybot_env  # noqa: F401  (registers the ids)
from mybot.agents.expert_mpc import MPCTrack, closed_loop_warm_start, tail_problem
from mybot.agents.expert_plans import NominalPlan, Plan
from mybot.planning.analytic_derivatives import AnalyticRK4Provider
from mybot.planning.plan import plan
from mybot_env.model import load_model
from mybot_env.reference import compute_reference
from mybot_env.task import Task

PAPER = "mybot_env:MyBotArm-v0"
START, WINDOW = 40, 30


@pytest.fixture(scope="module")
def nominal():
    task = Task.paper()
    model = load_model(timestep=task.timestep)
    reference = compute_reference(model, task)
    provider = AnalyticRK4Provider(model)
    yield model, provider, NominalPlan(reference, Plan.from_result(0, plan(task)), None)
    provider.close()


def test_the_warm_start_from_the_plans_own_state_is_its_tail(nominal):
    model, provider, nominal_plan = nominal
    problem = tail_problem(model, provider, nominal_plan, START, nominal_plan.plan.stop)
    U = nominal_plan.plan.U
    warm = closed_loop_warm_start(
        problem, nominal_plan.plan, nominal_plan.plan, START, nominal_plan.plan.X[START]
    )
    np.testing.assert_allclose(warm, U[START:], rtol=0, atol=1e-9)


def test_the_warm_start_applies_the_feedback_and_continues_past_a_window(nominal):
    model, provider, nominal_plan = nominal
    full = nominal_plan.plan
    window = Plan(START, full.X[START : START + 11], full.U[START : START + 10],
                  full.K[START : START + 10], full.cost, full.status)  # fmt: skip
    problem = tail_problem(model, provider, nominal_plan, START, START + WINDOW)
    x = full.X[START] + 1e-3
    warm = closed_loop_warm_start(problem, full, window, START, x)
    assert warm.shape == (WINDOW, 7)
    # an independent closed-loop rollout of the full plan: the window is the same plan's steps
    state = x
    for j in range(WINDOW):
        u = full.U[START + j] + full.K[START + j] @ (state - full.X[START + j])
        np.testing.assert_allclose(warm[j], u, rtol=0, atol=1e-12)
        state = problem.step(j, state, u)
    assert np.abs(warm[0] - full.U[START]).max() > 1e-6  # the offset was fed back


def test_the_tail_problem_costs_the_rewards_of_the_tail_steps(nominal):
    model, provider, nominal_plan = nominal
    full = nominal_plan.plan
    env = gym.make(PAPER)
    env.reset(seed=0)
    rewards = []
    for u in full.U:
        rewards.append(env.step(env.unwrapped.action_from_torque_rate(u))[1])
    env.close()
    tail = tail_problem(model, provider, nominal_plan, START, full.stop)
    # the rewards of steps START..N-1 sum to l_START + ... + l_N (the last one carries l_N)
    expected = -sum(rewards[START:])
    assert tail.cost(full.X[START:], full.U[START:]) == pytest.approx(expected, rel=1e-9)


def test_a_track_notices_a_new_episode():
    track = MPCTrack(b"task", plan=None, last_step=50)  # type: ignore[arg-type]
    assert not track.is_new_episode(b"task", 51)
    assert not track.is_new_episode(b"task", 50)
    assert track.is_new_episode(b"other", 51)  # a new reference
    assert track.is_new_episode(b"task", 0)
    assert track.is_new_episode(b"task", 49)  # time went back: a reset
