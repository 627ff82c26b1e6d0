"""plan's ``initial_controls``: a caller's first guess, e.g. a learned policy's rollout."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from mybot.agents.optimum import load_optimum
from mybot.agents.policies import RunPolicy
from mybot.agents.policy_warm_start import policy_warm_start
from mybot.planning.plan import plan
from mybot.planning.problem import MyBotProblem
from mybot_env.model import load_model
from mybot_env.reference import compute_reference
from mybot_env.task import Task

POLICY = Path(__file__).resolve().parents[2] / "experiments" / "policies" / "reach-best"
SEEDS = (100_000, 100_001)
"""Validation reaches (the test split is scored only by the benchmark)."""
OPTIMUM_TOLERANCE = 1e-6
"""Relative J above the stored optimum a converged solve may end (both stop once the model
expects less than 1e-6 J)."""


@pytest.fixture(scope="module")
def learned():
    factory = RunPolicy(POLICY)
    policy, normalize = factory()
    env = gym.make("MyBotArmReach-v1", **factory.env_kwargs())
    yield env, policy, normalize
    env.close()


@pytest.mark.parametrize("seed", SEEDS)
def test_the_learned_start_converges_to_the_stored_optimum(learned, seed):
    """The policy's torque rates are the first iterate (its J is the problem's: the same task,
    model and reference), better than eq. (9)'s, and the solve from them ends at the optimum."""
    env, policy, normalize = learned
    controls = policy_warm_start(env, seed, policy, normalize)
    arm = env.unwrapped
    optimum = load_optimum("validation").check_task(seed, env)
    result = plan(arm.task, model=arm.model, reference=arm.reference, initial_controls=controls)
    problem = MyBotProblem(arm.model, arm.reference)
    first = problem.cost(problem.rollout(problem.initial_state, controls), controls)
    assert controls.shape == (arm.task.horizon, 7)
    assert result.warm_start is None
    assert result.cost_history[0] == pytest.approx(first, rel=1e-12)
    assert first < optimum.reference_cost
    assert result.converged, result.status
    assert result.cost <= (1.0 + OPTIMUM_TOLERANCE) * optimum.cost


def test_eq9_controls_given_reproduce_the_solve_from_eq9():
    task = Task.paper()
    reference = compute_reference(load_model(timestep=task.timestep), task)
    given = plan(task, reference=reference, initial_controls=reference.actions)
    eq9 = plan(task, reference=reference, coarse_factor=None)
    np.testing.assert_array_equal(given.U, eq9.U)
    assert given.iterations == eq9.iterations


@pytest.mark.parametrize(
    ("controls", "match"),
    [
        (np.zeros((199, 7)), r"shape \(200, 7\).*got \(199, 7\)"),
        (np.zeros((200, 6)), r"shape \(200, 7\).*got \(200, 6\)"),
        (np.zeros(1400), r"shape \(200, 7\).*got \(1400,\)"),
        (np.where(np.arange(1400).reshape(200, 7) == 75, np.nan, 0.0), "finite; step 10"),
        (np.full((200, 7), np.inf), "finite; step 0"),
        ([["a"] * 7] * 200, "must be numbers"),
    ],
)
def test_bad_initial_controls_are_refused(controls, match):
    with pytest.raises(ValueError, match=match):
        plan(Task.paper(), initial_controls=controls)


@pytest.mark.parametrize("factor", [None, 4])
def test_initial_controls_and_a_coarse_factor_are_refused(factor):
    with pytest.raises(ValueError, match="initial_controls or coarse_factor"):
        plan(Task.paper(), coarse_factor=factor, initial_controls=np.zeros((200, 7)))
