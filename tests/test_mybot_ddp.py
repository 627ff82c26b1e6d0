"""The generic DDP/iLQR solver on the MyBot task (small budgets to keep it fast).

The solver tests use the paper task shortened to N = 140 (1.4 s): its optimum stays inside
every joint range. Much shorter horizons (N <= 80) make the optimizer drive joints into
MuJoCo's soft joint limits, where the dynamics are not smooth and the line search stalls.
"""

import numpy as np
import pytest

from mybot_env.cost import trajectory_cost
from mybot_env.dynamics import rollout
from mybot_env.reference import compute_reference
from mybot_env.task import Task
from optimizers.ddp import DDPOptions, DDPStatus, solve
from optimizers.derivatives import FiniteDifferenceProvider
from optimizers.mybot_problem import MyBotProblem, plan


@pytest.fixture(scope="module")
def short_problem(model):
    return MyBotProblem(model, compute_reference(model, Task(horizon=140)))


def test_ilqr_lowers_the_cost_monotonically(model, short_problem):
    p = short_problem
    result = solve(p, p.initial_state, p.initial_controls(), DDPOptions(max_iterations=4))
    reference_cost = p.cost(p.reference.states, p.reference.actions)
    assert result.cost_history[0] == reference_cost
    assert result.cost < 0.95 * reference_cost
    assert np.all(np.diff(result.cost_history) <= 0)
    accepted = [entry.cost for entry in result.log if entry.accepted]
    assert accepted == result.cost_history[1:]
    # One source of truth: the optimized controls rolled out through the environment's
    # dynamics give the optimizer's states and cost.
    X = rollout(model, p.initial_state, result.U)
    assert np.array_equal(X, result.X)
    assert trajectory_cost(p.cost_model, p.kinematics, X, result.U).total == result.cost


def test_full_ddp_converges_to_the_ilqr_optimum_quadratically(short_problem):
    p = short_problem
    x0, U0 = p.initial_state, p.initial_controls()
    ilqr = solve(p, x0, U0, DDPOptions(method="ilqr"))
    ddp = solve(p, x0, U0, DDPOptions(method="ddp"))
    assert ilqr.converged and ddp.converged
    assert ddp.iterations <= 5
    assert abs(ddp.cost - ilqr.cost) < 1e-6 * ilqr.cost


def test_paper_preset_runs_exactly_ten_iterations(model):
    result = plan(Task(horizon=30), preset="paper", model=model)
    assert result.iterations == 10 and result.status == DDPStatus.FIXED_STEP
    assert all(entry.step == 0.7 and entry.accepted for entry in result.log)
    assert result.cost < result.cost_history[0]


def test_plan_rejects_unknown_preset(model):
    with pytest.raises(ValueError, match="preset"):
        plan(Task(horizon=5), preset="fast", model=model)


def test_analytic_jacobians_reach_the_finite_difference_optimum(model, paper_reference):
    """The paper task with the default iLQR: AnalyticRK4Provider and FiniteDifferenceProvider
    converge to the same cost (relative 1e-6, the fast DDP's acceptance criterion)."""
    analytic = pytest.importorskip("optimizers.analytic_derivatives")
    finite_differences = FiniteDifferenceProvider(model)
    costs = []
    for provider in (finite_differences, analytic.AnalyticRK4Provider(model)):
        problem = MyBotProblem(model, paper_reference, provider=provider)
        result = solve(problem, problem.initial_state, problem.initial_controls(), DDPOptions())
        assert result.converged
        costs.append(result.cost)
    finite_differences.close()
    assert abs(costs[1] - costs[0]) <= 1e-6 * costs[0]
