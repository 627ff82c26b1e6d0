"""Hard joint ranges: the augmented-Lagrangian term against finite differences, and plans that
stay inside every range where the barrier alone lets them leave one."""

from __future__ import annotations

from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest

import mybot_env  # noqa: F401  (registers the ids)
from mybot.planning.joint_range_constraint import (
    FIRST_CONSTRAINED_STEP,
    RangeMultipliers,
    aimed_bounds,
    model_ranges,
    range_excursion,
)
from mybot.planning.plan import plan
from mybot_env.arm_parameters import JOINT_RANGES
from mybot_env.cost import TrackingCost, trajectory_cost
from mybot_env.dynamics import rollout
from mybot_env.kinematics import ArmKinematics
from mybot_env.reference import compute_reference
from mybot_env.task import Task

WITHOUT_BARRIER = (7033, 7038)
"""Reaches of ``MyBotArmReach-v1`` whose plans, with the cost's barrier off
(``joint_range_weight=0``), leave a joint range by about 1 cm and stop there: MuJoCo's limit
force is the only thing between them and the range's end."""


@pytest.fixture(scope="module")
def multipliers() -> tuple[RangeMultipliers, np.ndarray]:
    """A term with some multipliers set, and positions that cross both bounds of some joints."""
    rng = np.random.default_rng(0)
    lower, upper, _ = aimed_bounds(JOINT_RANGES[:, 0], JOINT_RANGES[:, 1], horizon=12)
    term = RangeMultipliers.zero(lower, upper, penalty=30.0)
    term = RangeMultipliers(
        lower,
        upper,
        rng.uniform(0, 0.5, lower.shape) * (rng.random(lower.shape) < 0.3),
        rng.uniform(0, 0.5, lower.shape) * (rng.random(lower.shape) < 0.3),
        term.penalty,
    )
    positions = rng.uniform(JOINT_RANGES[:, 0] - 0.05, JOINT_RANGES[:, 1] + 0.05, (13, 7))
    return term, positions


def test_gradient_and_curvature_match_finite_differences(multipliers):
    term, positions = multipliers
    step = 1e-7
    gradient = np.zeros_like(positions)
    for index in np.ndindex(positions.shape):
        shift = np.zeros_like(positions)
        shift[index] = step
        gradient[index] = (term.value(positions + shift) - term.value(positions - shift)) / (
            2 * step
        )
    np.testing.assert_allclose(term.gradient(positions), gradient, rtol=1e-6, atol=1e-8)
    curvature = (term.gradient(positions + step) - term.gradient(positions - step)) / (2 * step)
    np.testing.assert_allclose(term.hessian_diagonal(positions), curvature, atol=1e-6)
    assert np.all(term.gradient(positions)[:FIRST_CONSTRAINED_STEP] == 0.0)


def test_inactive_bounds_cost_nothing_and_the_update_is_the_multiplier_rule(multipliers):
    term, positions = multipliers
    inside = np.clip(positions, term.lower + 1e-3, term.upper - 1e-3)
    zero = RangeMultipliers.zero(term.lower, term.upper)
    assert zero.value(inside) == 0.0
    assert np.all(zero.gradient(inside) == 0.0)
    updated = term.updated(positions)
    expected = np.maximum(0.0, term.upper_multipliers + term.penalty * (positions - term.upper))
    expected[:FIRST_CONSTRAINED_STEP] = 0.0
    np.testing.assert_array_equal(updated.upper_multipliers, expected)
    assert updated.penalty > term.penalty


def test_the_clearance_ramps_from_the_start():
    lower, upper, clearance = aimed_bounds(np.zeros(7) - 1, np.zeros(7), horizon=200)
    assert clearance[1, 0] == 0.0 and np.all(np.diff(clearance[:, 0]) >= 0)
    np.testing.assert_array_equal(upper, -clearance * np.ones(7))
    np.testing.assert_array_equal(lower, -1 + clearance * np.ones(7))


@pytest.mark.parametrize("seed", WITHOUT_BARRIER)
def test_without_the_barrier_the_plan_is_held_inside_every_range(seed):
    """With the barrier off, the solve alone leaves a range by millimetres and stops there
    (MuJoCo's limit makes the step non-smooth); the hard ranges hold every state inside to
    1e-6 rad, converged, and its J is the eq. (7) cost of an independent rollout of its
    controls."""
    env = gym.make("MyBotArmReach-v1")
    env.reset(seed=seed)
    model = env.unwrapped.model
    task = replace(env.unwrapped.task, joint_range_weight=0.0)
    reference = compute_reference(model, task)
    lower, upper = model_ranges(model, reference.states[0, :7])
    soft = plan(task, reference=reference, joint_ranges="soft")
    hard = plan(task, reference=reference)
    assert range_excursion(soft.X[1:, :7], lower, upper) > 1e-3 and not soft.converged
    assert range_excursion(hard.X[1:, :7], lower, upper) <= 1e-6
    assert hard.converged
    states = rollout(model, reference.states[0], hard.U)
    np.testing.assert_array_equal(states, hard.X)
    cost = trajectory_cost(
        TrackingCost.for_reference(reference), ArmKinematics(model), states, hard.U
    )
    assert abs(cost.total - hard.cost) <= 1e-12 * hard.cost


def test_a_plan_inside_the_ranges_is_returned_as_solved():
    """The paper's optimum keeps inside every range: the hard ranges leave it bit for bit."""
    soft = plan(Task.paper(), joint_ranges="soft")
    hard = plan(Task.paper())
    assert hard.cost == soft.cost
    np.testing.assert_array_equal(hard.U, soft.U)


def test_an_unknown_joint_ranges_mode_is_refused():
    with pytest.raises(ValueError, match="joint_ranges must be 'hard'"):
        plan(Task.paper(), joint_ranges="hrad")
