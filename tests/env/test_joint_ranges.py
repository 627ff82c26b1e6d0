"""The joint-range term: its derivatives, plans that keep inside the ranges, exact replay."""

import warnings
from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest

from mybot.agents.expert import DDPExpert
from mybot.optimizers import line_search as line_search_module
from mybot.optimizers.line_search import try_step
from mybot.planning.plan import plan
from mybot.planning.problem import MyBotProblem
from mybot_env.arm_parameters import JOINT_RANGES
from mybot_env.cost import TrackingCost, trajectory_cost
from mybot_env.joint_range_cost import ONSET, JointRangeBarrier, barrier_profile, joint_range_term
from mybot_env.kinematics import ArmKinematics
from mybot_env.task import Task

REACH_ID = "mybot_env:MyBotArmReach-v0"
FAILED_BEFORE = 1003
"""A reach whose plan ran into SHX's range and stopped with line_search_failed without the
term (its reference keeps 271 mrad from every range end)."""


def joint_margin(states):
    q = states[:, :7]
    return np.min(np.minimum(q - JOINT_RANGES[:, 0], JOINT_RANGES[:, 1] - q))


def replayed_cost(env, result):
    """Minus the return of ``result.U`` stepped through ``env`` (reset by the caller), and the
    joint-range part of it."""
    total = joint_range = 0.0
    for u in result.U:
        _, reward, _, _, info = env.step(env.unwrapped.action_from_torque_rate(u))
        total -= reward
        joint_range -= info["reward_joint_range"]
    return total, joint_range


@pytest.fixture(scope="module")
def barrier():
    start = np.array([0.0, 0.2, 0.0, 0.0, 0.0, 1.0, 0.0])  # ELY on its upper end (q4 = 0)
    return JointRangeBarrier.for_start(start, margin=0.05, weight=100.0, timestep=0.01)


def test_thresholds_keep_the_margin_except_where_the_start_lies_inside_it(barrier):
    np.testing.assert_allclose(barrier.lower, JOINT_RANGES[:, 0] + 0.05)
    expected_upper = JOINT_RANGES[:, 1] - 0.05
    expected_upper[3] = 0.0  # the start's q4: the start pays nothing
    np.testing.assert_allclose(barrier.upper, expected_upper)
    assert barrier.values(np.array([[0.0, 0.2, 0.0, 0.0, 0.0, 1.0, 0.0]]))[0] == 0.0


def test_gradient_and_hessian_match_finite_differences(barrier):
    rng = np.random.default_rng(0)
    # Configurations on both sides of every threshold, in and beyond the onset.
    offsets = rng.choice([-1, 1], (40, 7)) * rng.uniform(1e-3, 0.1, (40, 7))
    ends = np.where(rng.random((40, 7)) < 0.5, barrier.lower, barrier.upper)
    q = ends + offsets
    assert np.count_nonzero(barrier.hessian_diagonal(q)) > 100  # the barrier acts often
    h = 1e-6
    gradient = barrier.gradient(q)
    hessian = barrier.hessian_diagonal(q)
    for j in range(7):
        step = np.zeros(7)
        step[j] = h
        fd_gradient = (barrier.values(q + step) - barrier.values(q - step)) / (2 * h)
        np.testing.assert_allclose(gradient[:, j], fd_gradient, rtol=1e-6, atol=1e-10)
        fd_hessian = (barrier.gradient(q + step) - barrier.gradient(q - step)) / (2 * h)
        expected = np.zeros((40, 7))
        expected[:, j] = hessian[:, j]
        np.testing.assert_allclose(fd_hessian, expected, rtol=1e-6, atol=1e-8)
    compiled = [
        joint_range_term(row, barrier.half_ts_weight, barrier.lower, barrier.upper) for row in q
    ]
    np.testing.assert_allclose(compiled, barrier.values(q), rtol=1e-14, atol=0)


def test_the_profile_is_twice_continuously_differentiable_and_below_the_quadratic():
    """psi, psi', psi'' agree from both sides of the onset's ends d = 0 and d = s, psi'' is 0
    at the threshold and 2 beyond the onset, and psi <= d^2 (the plain quadratic barrier)."""
    for end in (0.0, ONSET):
        below, above = (barrier_profile(np.array([end - 1e-9, end + 1e-9])[i]) for i in (0, 1))
        for side_below, side_above in zip(below, above, strict=True):
            assert abs(side_above - side_below) < 1e-6  # a kink of the plain barrier: 2
    e = np.linspace(-0.1, 0.1, 2001)  # the excess, both signs
    value, slope, curvature = barrier_profile(e)
    np.testing.assert_allclose(value, value[::-1], rtol=1e-12)  # psi of |excess|
    onset = np.abs(e) <= ONSET
    np.testing.assert_allclose(value[onset], np.abs(e[onset]) ** 3 / (3 * ONSET), rtol=1e-14)
    assert np.all(value <= e**2)
    np.testing.assert_allclose(curvature[~onset], 2.0)
    np.testing.assert_allclose(np.gradient(value, e)[1:-1], (slope * np.sign(e))[1:-1], atol=1e-5)


def test_cost_derivatives_carry_the_term_into_lx_and_lxx(model, paper_reference):
    """TrackingCost.derivatives' l_x, l_xx with the term minus without it are the finite
    differences of the term's part of J in each q_i, along a trajectory that crosses thresholds."""
    task = replace(paper_reference.task, joint_range_margin=0.3)
    reference = replace(paper_reference, task=task)
    with_term = TrackingCost.for_reference(reference)
    without = TrackingCost.for_reference(
        replace(reference, task=replace(task, joint_range_weight=0))
    )
    X = reference.states.copy()
    X[:, 5] += 0.4  # WRY past its threshold at 2.3 rad along part of the motion
    kinematics = ArmKinematics(model)
    nv = model.nv
    frames = kinematics.trajectory_derivatives(X[:, :nv], X[:, nv : 2 * nv])
    U = reference.actions
    d_with = with_term.derivatives(frames, U, X[:, :nv])
    d_without = without.derivatives(frames, U)
    extra_lx = d_with["lx"] - d_without["lx"]
    extra_lxx = d_with["lxx"] - d_without["lxx"]
    assert np.count_nonzero(extra_lx) > 20
    h, barrier, q = 1e-6, with_term.joint_range, X[:, :nv]
    for j in range(nv):
        step = np.zeros(nv)
        step[j] = h
        # Away from the kinks (the paper's q4 starts on its threshold, 0).
        kink = np.minimum(np.abs(q[:, j] - barrier.lower[j]), np.abs(q[:, j] - barrier.upper[j]))
        smooth = kink > 10 * h
        fd_gradient = (barrier.values(q + step) - barrier.values(q - step)) / (2 * h)
        np.testing.assert_allclose(extra_lx[smooth, j], fd_gradient[smooth], rtol=1e-6, atol=1e-10)
        fd_hessian = (barrier.gradient(q + step) - barrier.gradient(q - step)) / (2 * h)
        np.testing.assert_allclose(
            extra_lxx[smooth, :nv, j], fd_hessian[smooth], rtol=1e-6, atol=1e-8
        )
    np.testing.assert_array_equal(extra_lx[:, nv:], 0.0)
    np.testing.assert_array_equal(extra_lxx[:, nv:, :], 0.0)
    with pytest.raises(ValueError, match="joint_positions"):
        with_term.derivatives(frames, U)


def test_a_reach_that_failed_converges_inside_the_ranges_and_replays_exactly():
    env = gym.make(REACH_ID)
    env.reset(seed=FAILED_BEFORE)
    task = env.unwrapped.task
    result = plan(task=task, preset="default")
    assert result.converged, result.status
    assert joint_margin(result.X) > 0.04  # the task's 50 mrad margin, up to the barrier's give
    env.reset(seed=FAILED_BEFORE)
    replayed, joint_range = replayed_cost(env, result)
    assert replayed == pytest.approx(result.cost, rel=1e-9)
    # Without the term the same reach runs into the range (and the solver into its kink).
    bare = plan(task=replace(task, joint_range_weight=0.0), preset="default", max_iterations=15)
    assert joint_margin(bare.X) < 0.01


def test_the_expert_plans_the_reach_with_the_term_and_no_warning():
    env = gym.make(REACH_ID)
    obs, _ = env.reset(seed=FAILED_BEFORE)
    expert = DDPExpert(REACH_ID, mode="closed_loop")
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        nominal = expert.nominal_plan(obs)
    expert.close()
    assert nominal.status.startswith("converged")
    assert joint_margin(nominal.X) > 0.04


def test_the_paper_task_keeps_its_optimum_and_replays_exactly(model, paper_reference):
    problem = MyBotProblem(model, paper_reference)
    barrier = problem.cost_model.joint_range
    assert barrier is not None and barrier.upper[3] == 0.0  # p0's elbow lies on ELY's limit
    result = plan(task=Task.paper(), preset="default")
    assert result.converged
    assert result.cost == pytest.approx(0.006675, abs=5e-7)
    # Its model is accurate: two full Newton steps, no interpolated one, then the stop.
    assert [entry.step for entry in result.log] == [1.0, 1.0, 0.0]
    assert barrier.values(result.X[:, :7]).sum() == 0.0  # the term never acts on it
    env = gym.make("mybot_env:MyBotArm-v0")
    env.reset(seed=0)
    replayed, joint_range = replayed_cost(env, result)
    assert joint_range == 0.0
    assert replayed == pytest.approx(result.cost, rel=1e-9)


def test_the_env_scores_the_term_as_the_cost_does_where_it_acts(model):
    """Push every joint hard: the env's per-step joint-range rewards and its return equal the
    shared cost's terms of the same states and torque rates."""
    env = gym.make("mybot_env:MyBotArm-v0")
    env.reset(seed=0)
    actions = np.tile(np.array([1.0, -1.0, 1.0, 1.0, -1.0, 1.0, -1.0]), (200, 1))
    states, applied, total, joint_range = [env.unwrapped.state], [], 0.0, 0.0
    for action in actions:
        _, reward, _, _, info = env.step(action)
        parts = sum(
            info[f"reward_{name}"] for name in ("pose", "velocity", "torque_rate", "joint_range")
        )
        assert reward == pytest.approx(parts, rel=1e-14)
        states.append(env.unwrapped.state)
        applied.append(info["torque_rate"])
        total -= reward
        joint_range -= info["reward_joint_range"]
    cost = trajectory_cost(
        env.unwrapped.cost, ArmKinematics(model), np.array(states), np.array(applied)
    )
    assert cost.joint_range > 0.01 * cost.total  # the term acts
    assert joint_range == pytest.approx(cost.joint_range, rel=1e-12)
    assert total == pytest.approx(cost.total, rel=1e-12)


def test_bad_settings_are_rejected_with_the_reason():
    with pytest.raises(ValueError, match="joint_range_margin"):
        Task(joint_range_margin=-0.1)
    with pytest.raises(ValueError, match="joint_range_weight"):
        Task(joint_range_weight=float("nan"))
    with pytest.raises(ValueError, match="no free range"):
        JointRangeBarrier.for_start(np.zeros(7), margin=1.5, weight=1.0, timestep=0.01)
    with pytest.raises(ValueError, match="inside the ranges"):
        JointRangeBarrier.for_start(np.full(7, 0.5), margin=0.05, weight=1.0, timestep=0.01)


def test_a_reach_whose_model_misses_curvature_converges_in_few_iterations():
    """Seed 2223's Gauss-Newton model misses curvature (actual / expected reduction about 0.15
    at full steps): the model's full steps overshoot and converge linearly; the interpolated
    step reaches the same optimum in a third of the iterations."""
    env = gym.make(REACH_ID)
    env.reset(seed=2223)
    task = env.unwrapped.task
    result = plan(task=task, preset="default")
    plain = plan(task=task, preset="default", overshoot_ratio=0.0)
    assert result.converged and plain.converged
    assert all(0.0 < e.actual_reduction < 0.3 * e.expected_reduction for e in plain.log[6:20])
    assert result.iterations <= 12 and plain.iterations >= 3 * result.iterations
    assert result.cost == pytest.approx(plain.cost, rel=1e-6)


CRAWL_ID = "mybot_env:MyBotArmReach-v1"
"""The portable reaches: the same task on every machine and BLAS, so the crawl below is too."""

CRAWLED_TO_A_THRESHOLD = 1354
"""A reach whose optimum ends just past SHZ's threshold (1.4 mrad): the model, blind to the
barrier until a state is past it, sends full steps deep past it, and from eq. (9) halving alone
crawls there in steps below 0.05 (4 of its 17 iterations)."""


def counted_trials(monkeypatch):
    """Record the (line search's context, alpha) of every trial rollout of the solver's line
    search (the contexts kept alive, so that their ids stay distinct)."""
    trials = []

    def spy(context, alpha):
        trials.append((context, alpha))
        return try_step(context, alpha)

    monkeypatch.setattr(line_search_module, "try_step", spy)
    return trials


def test_the_step_to_the_threshold_ends_the_crawl_toward_it(monkeypatch):
    env = gym.make(CRAWL_ID)
    env.reset(seed=CRAWLED_TO_A_THRESHOLD)
    task = env.unwrapped.task
    trials = counted_trials(monkeypatch)
    # From eq. (9): the coarse-grid warm start would do most of the crawl on its own grid.
    plain = plan(task=task, preset="default", step_to_bounds=False, coarse_factor=None)
    plain_trials = len(trials)
    trials.clear()
    result = plan(task=task, preset="default", coarse_factor=None)
    assert result.converged and plain.converged
    assert result.cost == pytest.approx(plain.cost, rel=1e-7)
    # Halving alone crawls toward the threshold in short accepted steps.
    assert sum(e.accepted and e.step < 0.05 for e in plain.log) >= 3
    assert result.iterations <= plain.iterations - 3
    assert len(trials) <= plain_trials / 2


def test_no_step_is_rolled_out_twice_in_one_line_search(monkeypatch):
    """The interpolated step capped at twice an accepted step is the step rejected just before
    it (the crawl of :data:`CRAWLED_TO_A_THRESHOLD` without the step to the threshold): its
    trial is reused, not rolled out again."""
    env = gym.make(CRAWL_ID)
    env.reset(seed=CRAWLED_TO_A_THRESHOLD)
    trials = counted_trials(monkeypatch)
    result = plan(
        task=env.unwrapped.task, preset="default", step_to_bounds=False, coarse_factor=None
    )
    assert result.converged
    assert len(trials) == len({(id(context), alpha) for context, alpha in trials})
    assert sum(entry.rollouts for entry in result.log) == len(trials)  # the log counts them
    capped = [e for e in result.log if e.accepted and e.step < 0.05]
    assert len(capped) >= 3  # steps whose interpolated step was the rejected twice as long


def test_the_problem_offers_the_thresholds_as_soft_state_bounds(model, paper_reference):
    problem = MyBotProblem(model, paper_reference)
    bounds = problem.soft_state_bounds()
    barrier = problem.cost_model.joint_range
    np.testing.assert_array_equal(bounds.lower[:7], barrier.lower)
    np.testing.assert_array_equal(bounds.upper[:7], barrier.upper)
    assert np.all(bounds.lower[7:] == -np.inf) and np.all(bounds.upper[7:] == np.inf)
    assert bounds.depth == 0.5 * ONSET
    no_term = replace(paper_reference, task=replace(paper_reference.task, joint_range_weight=0.0))
    assert MyBotProblem(model, no_term).soft_state_bounds() is None
