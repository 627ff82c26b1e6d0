"""The generic DDP/iLQR solver on the MyBot task (small budgets to keep it fast).

The solver tests use the paper task shortened to N = 140 (1.4 s): its optimum stays inside
every joint range. Much shorter horizons (N <= 80) make the optimizer drive joints into
MuJoCo's soft joint limits, where the dynamics are not smooth and the line search stalls.
"""

import gymnasium as gym
import numpy as np
import pytest

from mybot.optimizers.ddp import DDPOptions, DDPStatus, solve
from mybot.optimizers.problem import ClosedLoopRollout, QuadraticTerminalCost, TrajectoryProblem
from mybot.planning.analytic_derivatives import AnalyticRK4Provider
from mybot.planning.derivatives import FiniteDifferenceProvider
from mybot.planning.plan import plan
from mybot.planning.presets import preset_options, preset_provider
from mybot.planning.problem import MyBotProblem
from mybot_env.cost import trajectory_cost
from mybot_env.dynamics import rollout
from mybot_env.reference import compute_reference
from mybot_env.task import CostWeights, Task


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


def test_preset_options_are_the_papers_and_the_solver_defaults():
    """Sec. IV's DDP: 10 iterations at eps = 0.7, no regularization to start with; the default
    preset is the generic solver's defaults with iLQR. Overrides replace single fields."""
    paper = preset_options("paper")
    assert (paper.method, paper.max_iterations, paper.fixed_step) == ("ddp", 10, 0.7)
    assert paper.reg_init == 0.0
    assert preset_options("default") == DDPOptions(method="ilqr")
    limited = preset_options("paper", method="ilqr", max_iterations=3, u_max=2.0)
    assert (limited.method, limited.max_iterations, limited.fixed_step) == ("ilqr", 3, 0.7)
    assert limited.u_max == 2.0
    with pytest.raises(ValueError, match="preset must be 'default' or 'paper'"):
        preset_options("fast")


def test_the_forward_pass_uses_the_declared_closed_loop_rollout(model, monkeypatch):
    """MyBotProblem declares ClosedLoopRollout, so the solver never falls back to ``step``."""
    problem = MyBotProblem(model, compute_reference(model, Task(horizon=20)))
    assert isinstance(problem, TrajectoryProblem) and isinstance(problem, ClosedLoopRollout)

    def no_step(i, x, u):
        raise AssertionError("the forward pass called step")

    monkeypatch.setattr(problem, "step", no_step)
    x0, U0 = problem.initial_state, problem.initial_controls()
    result = solve(problem, x0, U0, DDPOptions(max_iterations=2))
    assert result.log and all(entry.step > 0 for entry in result.log)
    assert np.array_equal(result.X, rollout(model, x0, result.U))


def test_analytic_jacobians_reach_the_finite_difference_optimum(model, paper_reference):
    """The paper task with the default iLQR: AnalyticRK4Provider and FiniteDifferenceProvider
    converge to the same cost (relative 1e-6, the fast DDP's acceptance criterion)."""
    analytic = pytest.importorskip("mybot.planning.analytic_derivatives")
    finite_differences = FiniteDifferenceProvider(model)
    costs = []
    for provider in (finite_differences, analytic.AnalyticRK4Provider(model)):
        problem = MyBotProblem(model, paper_reference, provider=provider)
        result = solve(problem, problem.initial_state, problem.initial_controls(), DDPOptions())
        assert result.converged
        costs.append(result.cost)
    finite_differences.close()
    assert abs(costs[1] - costs[0]) <= 1e-6 * costs[0]


@pytest.mark.parametrize(("method", "tolerance"), [("ddp", 1e-3), ("ilqr", 3e-2)])
def test_value_function_predicts_the_closed_loop_cost_to_go(short_problem, method, tolerance):
    """V_x dx + 0.5 dx' V_xx dx is the change of the cost-to-go l_i + ... + l_N when x_i moves
    by dx and the plan's feedback u_j = U_j + K_j (x_j - X_j) acts from there: the first-order
    (odd) part to 1e-3, the second-order (even) part to 1e-3 for DDP (exact curvature) and to
    the Gauss-Newton error for iLQR (measured 0.1-2 %). Steps away from x_0, whose ELY sits
    on its joint limit (non-smooth dynamics)."""
    p = short_problem
    result = solve(p, p.initial_state, p.initial_controls(), DDPOptions(method=method))
    assert result.converged
    np.testing.assert_array_equal(result.expansion_X, result.X)

    def cost_from(i, x):
        X, U = result.X.copy(), result.U.copy()
        X[i] = x
        for j in range(i, p.horizon):
            U[j] = result.U[j] + result.K[j] @ (X[j] - result.X[j])
            X[j + 1] = p.step(j, X[j], U[j])
        return p.cost(X, U)

    rng = np.random.default_rng(0)
    for i in (30, 70):
        dx = 1e-3 * rng.standard_normal(p.state_dim)
        plus, minus = cost_from(i, result.X[i] + dx), cost_from(i, result.X[i] - dx)
        odd, even = 0.5 * (plus - minus), 0.5 * (plus + minus) - result.cost
        assert result.value_gradient[i] @ dx == pytest.approx(odd, rel=1e-3)
        assert 0.5 * dx @ result.value_hessian[i] @ dx == pytest.approx(even, rel=tolerance)


def test_terminal_cost_enters_the_cost_and_its_derivatives(model, short_problem):
    p = short_problem
    X, U = p.reference.states, p.reference.actions
    rng = np.random.default_rng(1)
    M = rng.standard_normal((p.state_dim, p.state_dim))
    terminal = QuadraticTerminalCost(
        X[-1] + 0.01 * rng.standard_normal(p.state_dim), rng.standard_normal(p.state_dim), M
    )
    np.testing.assert_array_equal(terminal.hessian, 0.5 * (M + M.T))  # its symmetric part
    with_term = MyBotProblem(model, p.reference, provider=p.provider, terminal_cost=terminal)
    assert with_term.cost(X, U) == pytest.approx(p.cost(X, U) + terminal.value(X[-1]), rel=1e-14)
    for second_order in (False, True):
        plain = p.cost_derivatives(X, U, second_order)
        added = with_term.cost_derivatives(X, U, second_order)
        np.testing.assert_allclose(added["lx"][-1], plain["lx"][-1] + terminal.derivative(X[-1]))
        np.testing.assert_allclose(added["lxx"][-1], plain["lxx"][-1] + terminal.hessian)
        for name in ("lx", "lxx"):
            np.testing.assert_array_equal(added[name][:-1], plain[name][:-1])
        for name in ("lu", "luu", "lux"):
            np.testing.assert_array_equal(added[name], plain[name])
    # The solver's gradient is the cost's: a central difference at x_N, tau moved too.
    gradient = with_term.derivatives(X, U, second_order=False).lx[-1]
    step = np.zeros_like(X)
    step[-1] = 1e-6 * rng.standard_normal(p.state_dim)
    slope = (with_term.cost(X + step, U) - with_term.cost(X - step, U)) / 2
    assert gradient @ step[-1] == pytest.approx(slope, rel=1e-6)


@pytest.mark.parametrize(
    ("arrays", "message"),
    [
        ((np.zeros(21), np.zeros(20), np.zeros((21, 21))), "gradient \\(nx,\\)"),
        ((np.zeros(21), np.zeros(21), np.zeros((21, 20))), "hessian \\(nx, nx\\)"),
        ((np.zeros((2, 21)), np.zeros(21), np.zeros((21, 21))), "state \\(nx,\\)"),
        ((np.zeros(21), np.full(21, np.nan), np.zeros((21, 21))), "gradient is not finite"),
        ((np.zeros(21), np.zeros(21), np.full((21, 21), np.inf)), "hessian is not finite"),
        ((np.zeros(21), ["a"] * 21, np.zeros((21, 21))), "gradient must be a real"),
    ],
)
def test_bad_terminal_costs_raise(arrays, message):
    with pytest.raises(ValueError, match=message):
        QuadraticTerminalCost(*arrays)


def test_terminal_cost_of_another_state_size_is_rejected(model, short_problem):
    small = QuadraticTerminalCost(np.zeros(4), np.zeros(4), np.eye(4))
    with pytest.raises(ValueError, match="QuadraticTerminalCost of 21 states"):
        MyBotProblem(model, short_problem.reference, terminal_cost=small)


def test_presets_differentiate_as_documented(model):
    """The paper preset keeps Table II's finite differences (eq. 13, alpha = 1e-5); the default
    uses the analytic provider, as MyBotProblem does by default."""
    paper = preset_provider(model, "paper")
    assert isinstance(paper, FiniteDifferenceProvider) and paper.step_size == 1e-5
    paper.close()
    assert isinstance(preset_provider(model, "default"), AnalyticRK4Provider)
    problem = MyBotProblem(model, compute_reference(model, Task(horizon=5)))
    assert isinstance(problem.provider, AnalyticRK4Provider)


def test_residual_curvature_is_the_position_residuals_missing_hessian(model):
    """l_xx (Gauss-Newton) plus the residual curvature is the central-difference Hessian of
    the cost with W1's position weights alone (no Euler-angle or velocity term)."""
    env = gym.make("mybot_env:MyBotArmReach-v0")
    env.reset(seed=1099)
    arm = env.unwrapped
    weights = CostWeights(pose=np.r_[10.0, 10.0, 10.0, 0.0, 0.0, 0.0], velocity=np.zeros(6))
    problem = MyBotProblem(arm.model, arm.reference, weights=weights)
    U = 1.3 * problem.initial_controls()  # off the reference: position errors of centimetres
    X = problem.rollout(problem.initial_state, U)
    curvature = problem.residual_curvature(X, U)
    assert np.abs(curvature).max() > 1e-3
    exact = problem.cost_hessian(X, U)
    gauss_newton = problem.cost_derivatives(X, U)["lxx"]
    np.testing.assert_allclose(gauss_newton + curvature, exact, rtol=0, atol=1e-8)


def test_a_reach_that_converged_linearly_converges_in_half_the_iterations_with_it():
    """Seed 1058's Gauss-Newton model converges linearly near its optimum, in a two-cycle of
    steps around 0.6 and 1.5; with the position residuals' curvature it takes about half the
    iterations, to the same J."""
    env = gym.make("mybot_env:MyBotArmReach-v0")
    env.reset(seed=1058)
    task = env.unwrapped.task
    # From eq. (9): the coarse-grid warm start leaves the fine solve no long tail to shorten.
    result = plan(task=task, preset="default", residual_curvature=True, coarse_factor=None)
    plain = plan(task=task, preset="default", coarse_factor=None)
    assert result.converged and plain.converged
    assert result.iterations <= 0.6 * plain.iterations
    assert result.cost == pytest.approx(plain.cost, rel=1e-6)


def test_a_poor_curved_step_makes_the_next_iteration_gauss_newton():
    """On seed 1183 the curved model turned nearly singular near the optimum: without the
    pause it kept predicting a full step that the line search cut to 1e-3, and its expected
    reduction never met the stopping test (81 iterations, 714 rollouts)."""
    env = gym.make("mybot_env:MyBotArmReach-v0")
    env.reset(seed=1183)
    task = env.unwrapped.task  # from eq. (9), where the Gauss-Newton tail is long
    result = plan(task=task, preset="default", residual_curvature=True, coarse_factor=None)
    plain = plan(task=task, preset="default", coarse_factor=None)
    assert result.converged and result.iterations <= 20
    assert result.cost == pytest.approx(plain.cost, rel=1e-6)
