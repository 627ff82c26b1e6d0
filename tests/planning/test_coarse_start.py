"""The warm start from the coarse time grid: its reference, its controls and what it buys."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import mybot.planning.plan as planning
from mybot.optimizers.ddp import DDPOptions, solve
from mybot.optimizers.problem import QuadraticTerminalCost
from mybot.planning.coarse_start import coarse_model, coarsened_reference, refined_plan
from mybot.planning.plan import coarse_warm_start, plan
from mybot.planning.problem import MyBotProblem
from mybot_env import dynamics
from mybot_env.model import load_model
from mybot_env.reference import compute_reference
from mybot_env.task import Task, ViaPoint

SLOW_REACH = 1058
"""A reset of MyBotArmReach-v0 whose solve from eq. (9) takes 36 iterations."""


@pytest.fixture(scope="module")
def paper_reference():
    task = Task.paper()
    return compute_reference(load_model(timestep=task.timestep), task)


@pytest.fixture(scope="module")
def slow_reach():
    env = gym.make("mybot_env:MyBotArmReach-v0")
    env.reset(seed=SLOW_REACH)
    task = env.unwrapped.task
    env.close()
    model = load_model(timestep=task.timestep)
    return MyBotProblem(model, compute_reference(model, task))


def test_coarsened_reference_samples_the_fine_one(paper_reference):
    coarse = coarsened_reference(paper_reference, 4)
    assert (coarse.task.horizon, coarse.task.timestep) == (50, pytest.approx(0.04, rel=1e-15))
    np.testing.assert_array_equal(coarse.states, paper_reference.states[::4])
    np.testing.assert_array_equal(coarse.poses, paper_reference.poses[::4])
    np.testing.assert_array_equal(coarse.pose_velocities, paper_reference.pose_velocities[::4])
    np.testing.assert_allclose(coarse.times, np.arange(51) * 0.04, rtol=0, atol=1e-12)
    # eq. (9) on the coarse grid: the torque steps from node to node
    tau = paper_reference.states[::4, 14:]
    np.testing.assert_allclose(coarse.actions * 0.04, np.diff(tau, axis=0), rtol=0, atol=1e-12)


def test_coarsened_reference_exists_only_on_a_grid_of_the_task(paper_reference):
    assert coarsened_reference(paper_reference, 7) is None  # 200 steps are not 7 k
    via_pose = [0.15, 0.1, -0.2, 0, 0, 0]
    on_grid = Task(via_points=(ViaPoint(0.52, via_pose),), via_point_weight=1.0)
    on_reference = compute_reference(load_model(timestep=on_grid.timestep), on_grid)
    coarse = coarsened_reference(on_reference, 4)
    assert coarse is not None and coarse.task.via_steps == (13,)  # step 52 is node 13
    off_grid = Task(via_points=(ViaPoint(0.5, via_pose),), via_point_weight=1.0)
    off_reference = compute_reference(load_model(timestep=off_grid.timestep), off_grid)
    assert coarsened_reference(off_reference, 4) is None  # step 50 lies between nodes
    for factor in (1, 0, 2.5):
        with pytest.raises(ValueError, match="integer >= 2"):
            coarsened_reference(paper_reference, factor)


def test_coarse_model_is_a_copy_with_the_longer_step():
    model = load_model(timestep=0.01)
    coarse = coarse_model(model, 4)
    assert coarse.opt.timestep == pytest.approx(0.04, rel=1e-15)
    assert model.opt.timestep == 0.01
    np.testing.assert_array_equal(coarse.body_mass, model.body_mass)


def test_refined_plan_holds_the_coarse_plan_on_the_fine_grid(paper_reference):
    """The fine nominal passes through the coarse states at the nodes and the torque rates and
    gains are held over each node's F fine steps. Open loop, the held torque rates give the fine
    torque the coarse torque at every node (eq. 16 on both grids); the coarse gains then keep
    the fine rollout nearer the coarse plan than the open loop does (27 against 34 mrad)."""
    model = load_model(timestep=0.01)
    coarse_ref = coarsened_reference(paper_reference, 4)
    coarse = MyBotProblem(coarse_model(model, 4), coarse_ref)
    result = solve(coarse, coarse.initial_state, coarse.initial_controls(), DDPOptions())
    nominal, feedforward, gains = refined_plan(result.X, result.U, result.K, 4)
    assert (nominal.shape, feedforward.shape, gains.shape) == ((201, 21), (200, 7), (200, 7, 21))
    np.testing.assert_array_equal(nominal[::4], result.X)
    np.testing.assert_allclose(nominal[2], 0.5 * (result.X[0] + result.X[1]), rtol=1e-15)
    np.testing.assert_array_equal(feedforward[4:8], np.repeat(result.U[1:2], 4, axis=0))
    np.testing.assert_array_equal(gains[4:8], np.repeat(result.K[1:2], 4, axis=0))

    open_loop = dynamics.rollout(model, result.X[0], feedforward)
    np.testing.assert_allclose(open_loop[::4, 14:], result.X[:, 14:], rtol=0, atol=1e-12)
    closed_loop, _ = dynamics.closed_loop_rollout(model, None, nominal, feedforward, gains)
    drift = [np.max(np.abs(x[::4, :7] - result.X[:, :7])) for x in (open_loop, closed_loop)]
    assert drift[1] < drift[0], drift


def test_warm_start_converges_to_the_same_optimum_in_fewer_fine_iterations(slow_reach):
    options = DDPOptions()
    cold = solve(slow_reach, slow_reach.initial_state, slow_reach.initial_controls(), options)
    controls = coarse_warm_start(slow_reach, options).controls
    warm = solve(slow_reach, slow_reach.initial_state, controls, options)
    assert cold.status.value.startswith("converged") and warm.status.value.startswith("converged")
    assert warm.cost_history[0] < cold.cost_history[0]  # a better first iterate than eq. (9)
    # Both stop once the model expects less than 1e-6 J; along the Gauss-Newton tail's linear
    # rate the decrease left is a few times that, on either side.
    assert warm.cost == pytest.approx(cold.cost, rel=1e-5)
    assert warm.iterations <= cold.iterations // 3, (warm.iterations, cold.iterations)


def test_a_warm_start_dearer_than_the_reference_is_refused(slow_reach, monkeypatch):
    def dearer(states, controls, gains, factor):
        nominal, feedforward, gains = refined_plan(states, controls, gains, factor)
        return nominal, 50.0 * feedforward, gains

    monkeypatch.setattr(planning, "refined_plan", dearer)
    warm = coarse_warm_start(slow_reach, DDPOptions())
    np.testing.assert_array_equal(warm.controls, slow_reach.initial_controls())  # eq. (9)'s
    assert warm.coarse.iterations > 0


def test_the_paper_ddp_and_a_grid_without_nodes_start_from_eq_9(slow_reach):
    paper_ddp, default = DDPOptions(fixed_step=0.7), DDPOptions()
    for options, factor in ((paper_ddp, 4), (default, 3), (default, None)):
        warm = coarse_warm_start(slow_reach, options, factor)  # 200 steps are not 3 k
        assert warm.coarse is None
        np.testing.assert_array_equal(warm.controls, slow_reach.initial_controls())


def test_plan_starts_from_the_coarse_optimum_by_default():
    """plan's default first iterate is the warm start, cheaper than the reference; without it
    (and with the paper preset) it is the reference itself. The paper task's J moves by less
    than the fine solve's stopping tolerance."""
    task = Task.paper()
    model = load_model(timestep=task.timestep)
    reference = compute_reference(model, task)
    reference_cost = MyBotProblem(model, reference).cost(reference.states, reference.actions)
    cold = plan(task=task, coarse_factor=None)
    warm = plan(task=task)
    assert cold.cost_history[0] == pytest.approx(reference_cost, rel=1e-12)
    assert cold.warm_start is None
    assert warm.cost_history[0] < 0.95 * reference_cost
    assert warm.warm_start.X.shape == (51, 21) and warm.warm_start.converged
    assert warm.cost == pytest.approx(cold.cost, rel=1e-6)


def test_the_paper_preset_never_uses_the_warm_start():
    task = Task.paper()
    paper = plan(task=task, preset="paper", max_iterations=1)
    cold = plan(task=task, coarse_factor=None, max_iterations=1)
    assert paper.cost_history[0] == pytest.approx(cold.cost_history[0], rel=1e-12)


def test_the_expert_plans_as_plan_does():
    """The expert's nominal plan of a reach starts from the same coarse optimum as plan."""
    from mybot.agents.expert import DDPExpert

    env = gym.make("mybot_env:MyBotArmReach-v0")
    observation, _ = env.reset(seed=SLOW_REACH)
    expert = DDPExpert(env)
    try:
        nominal = expert.nominal_plan(observation)
    finally:
        expert.close()
    planned = plan(task=env.unwrapped.task)
    assert nominal.cost == pytest.approx(planned.cost, rel=1e-9)
    assert expert.solves[0].iterations == planned.iterations
    with pytest.raises(ValueError, match="coarse_factor must be None or an integer >= 2"):
        DDPExpert(env, coarse_factor=1)
    env.close()


def test_bad_factors_and_windows_are_refused(slow_reach):
    with pytest.raises(ValueError, match="coarse_factor=None"):
        plan(coarse_factor=1)
    terminal = QuadraticTerminalCost(np.zeros(21), np.zeros(21), np.eye(21))
    window = MyBotProblem(slow_reach.model, slow_reach.reference, terminal_cost=terminal)
    with pytest.raises(ValueError, match="terminal cost"):
        coarse_warm_start(window, DDPOptions())
