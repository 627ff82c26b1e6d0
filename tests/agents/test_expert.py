"""The DDP expert as a policy: it replays the DDP optimum exactly, feeds back, re-plans."""

import gymnasium as gym
import numpy as np
import pytest

import mybot_env  # noqa: F401  (registers the ids)
from mybot.agents.evaluation import evaluate_policy_cost
from mybot.agents.expert import DDPExpert
from mybot.agents.expert_plans import CostToGo, reference_tail
from mybot.planning.plan import plan
from mybot.planning.problem import MyBotProblem
from mybot_env.envs.mybot_arm import OBSERVATION_LAYOUT

PAPER = "mybot_env:MyBotArm-v0"
REACH = "mybot_env:MyBotArmReach-v1"
NOISE = 0.05
"""Reset noise (rad, rad/s) under which open loop drifts: its J is about 5x closed loop's."""
MPC_MARGIN = 1e-9
"""Relative margin of MPC's J over closed loop's: MPC re-plans start from closed loop's
trajectory and only accept decreases, so it is never worse beyond round-off."""
WINDOW = 150
"""Receding-horizon MPC window (steps) of the tests."""
SHORT_WINDOW = 30
"""A window short enough that the myopic one (``window_terminal="stage"``) goes wrong: on the
noiseless paper task, re-planning every 10 steps, it costs 8.5 times the DDP optimum (0.41
more with 50 steps, 1.6e-4 with 150)."""
FULL_MPC_TOLERANCE = 1e-3
"""Relative gap allowed between value-terminal windowed MPC's J and full-horizon MPC's under
reset noise 0.05: measured 2.7e-5 and 4.8e-4 on seeds 0 and 1 with 30-step windows (at most
5.0e-4 with 20- to 50-step windows on seeds 0-2, re-planning every step or every 10). The
cost-to-go is quadratic around the nominal trajectory, so the gap shrinks with the window
(seed 1: 1.1e-4 with 80 steps, 2e-5 with 120)."""


@pytest.fixture(scope="module")
def optimum():
    return plan()


@pytest.fixture(scope="module")
def experts():
    env = gym.make(PAPER)
    made = {mode: DDPExpert(env, mode=mode) for mode in ("closed_loop", "open_loop")}
    yield made
    for expert in made.values():
        expert.close()


def _episode(env, expert, seed=0, options=None, actions=None):
    """J and the observations of one episode of ``expert`` in ``env``; its actions are
    appended to the list ``actions`` if one is given."""
    observation, _ = env.reset(seed=seed, options=options)
    total, start, observations = 0.0, True, []
    while True:
        observations.append(observation)
        action, _ = expert.predict(observation, episode_start=np.array([start]))
        if actions is not None:
            actions.append(action)
        observation, reward, terminated, truncated, _ = env.step(action)
        total, start = total + reward, False
        if terminated or truncated:
            return -total, np.array(observations)


@pytest.mark.parametrize("mode", ["closed_loop", "open_loop"])
def test_predict_reproduces_the_ddp_controls_from_the_nominal_start(experts, optimum, mode):
    env = gym.make(PAPER)
    unwrapped = env.unwrapped
    observation, _ = env.reset(seed=0)
    expert = experts[mode]
    np.testing.assert_array_equal(expert.nominal_plan(observation).U, optimum.U)
    total = 0.0
    for i, u in enumerate(optimum.U):
        action, state = expert.predict(observation)
        assert state is None and action.shape == (7,) and action.dtype == np.float64
        np.testing.assert_allclose(action, unwrapped.action_from_torque_rate(u), rtol=0, atol=1e-12)
        np.testing.assert_allclose(unwrapped.state, optimum.X[i], rtol=0, atol=1e-12)
        observation, reward, _, truncated, _ = env.step(action)
        total += reward
    assert truncated
    assert -total == pytest.approx(optimum.cost, rel=1e-9)
    assert expert.clipped_actions == 0


def test_closed_loop_beats_open_loop_under_reset_noise(experts):
    seeds = range(3)
    costs = {
        mode: evaluate_policy_cost(experts[mode], PAPER, seeds, {"reset_noise_scale": NOISE})
        for mode in experts
    }
    closed, opened = costs["closed_loop"].mean("cost"), costs["open_loop"].mean("cost")
    assert closed < 0.5 * opened
    assert np.all(costs["closed_loop"].cost < costs["open_loop"].cost)


def test_mpc_replans_at_the_scheduled_steps_and_is_no_worse_than_closed_loop(experts):
    env = gym.make(PAPER, reset_noise_scale=NOISE)
    mpc = DDPExpert(env, mode="mpc", replan_every=50, mpc_iterations=2)
    mpc_cost, _ = _episode(env, mpc, seed=1)
    replans = [record for record in mpc.solves if not record.nominal]
    assert [record.step for record in replans] == [0, 50, 100, 150]
    assert [record.horizon for record in replans] == [200, 150, 100, 50]
    assert all(record.iterations <= 2 for record in replans)
    closed_cost, _ = _episode(env, experts["closed_loop"], seed=1)
    assert mpc_cost <= closed_cost * (1 + MPC_MARGIN)
    # A second episode (time went back to step 0) starts a new schedule; the nominal plan is
    # reused from the cache.
    _episode(env, mpc, seed=2)
    assert [record.step for record in mpc.solves if not record.nominal][4:] == [0, 50, 100, 150]
    assert sum(record.nominal for record in mpc.solves) == 1
    mpc.close()


def test_mpc_without_noise_keeps_the_ddp_cost(optimum):
    env = gym.make(PAPER)
    mpc = DDPExpert(env, mode="mpc", replan_every=100, mpc_iterations=1)
    cost, _ = _episode(env, mpc)
    assert cost == pytest.approx(optimum.cost, rel=1e-9)
    mpc.close()


def test_windowed_mpc_replans_at_most_its_window_and_keeps_the_ddp_cost(optimum):
    env = gym.make(PAPER)
    mpc = DDPExpert(env, mode="mpc", replan_every=10, mpc_iterations=1, mpc_horizon=WINDOW)
    cost, _ = _episode(env, mpc)
    replans = [record for record in mpc.solves if not record.nominal]
    assert [record.step for record in replans] == list(range(0, 200, 10))
    assert [record.horizon for record in replans] == [
        min(WINDOW, 200 - i) for i in range(0, 200, 10)
    ]
    assert cost == pytest.approx(optimum.cost, rel=1e-9)
    settings = mpc.settings()
    assert settings["mpc_horizon"] == WINDOW and settings["window_terminal"] == "value"
    mpc.close()


def test_value_terminal_windows_replay_the_ddp_plan_without_noise():
    """From the nominal start, a window that ends with the nominal plan's cost-to-go beyond
    l_M is stationary at the nominal trajectory (its terminal gradient is V_x,M), so MPC replays
    the DDP actions; the myopic window drifts far from them.

    Stationary to 1e-9 needs a nominal converged far below the stopping tolerance, as the paper
    task's is from eq. (9) (quadratic convergence in 3 iterations); from the coarse-grid warm
    start it stops just inside the tolerance, and one window iteration still moves it."""
    optimum = plan(coarse_factor=None)
    env = gym.make(PAPER)
    nominal = np.array([env.unwrapped.action_from_torque_rate(u) for u in optimum.U])
    costs, actions = {}, {}
    for terminal in ("value", "stage"):
        mpc = DDPExpert(
            env,
            mode="mpc",
            replan_every=10,
            mpc_iterations=1,
            mpc_horizon=SHORT_WINDOW,
            window_terminal=terminal,
            coarse_factor=None,
        )
        actions[terminal] = []
        costs[terminal], _ = _episode(env, mpc, actions=actions[terminal])
        assert mpc.settings()["window_terminal"] == terminal
        mpc.close()
    actions = {terminal: np.array(values) for terminal, values in actions.items()}
    np.testing.assert_allclose(actions["value"], nominal, rtol=0, atol=1e-9)
    assert costs["value"] == pytest.approx(optimum.cost, rel=1e-9)
    assert np.abs(actions["stage"] - nominal).max() > 0.1 * np.abs(nominal).max()
    assert costs["stage"] > 2 * optimum.cost


def test_the_window_terminal_cost_is_the_cost_to_go_counted_once(optimum):
    """Eq. 7's terminal form l_M plus the cost-to-go beyond l_M has the gradient and Hessian of
    the nominal plan's V_M at X_M (l_M is not counted twice), and adds nothing at X_M."""
    env = gym.make(PAPER)
    model, reference = env.unwrapped.model, env.unwrapped.reference
    cost_to_go = CostToGo.of_plan(MyBotProblem(model, reference), optimum, second_order=False)
    np.testing.assert_array_equal(cost_to_go.states, optimum.X)
    assert not cost_to_go.gradient[-1].any() and not cost_to_go.hessian[-1].any()  # V_N = l_N
    start, stop = 120, 150
    window = MyBotProblem(
        model, reference_tail(reference, start, stop), terminal_cost=cost_to_go.terminal_cost(stop)
    )
    X, U = optimum.X[start : stop + 1], optimum.U[start:stop]
    d = window.derivatives(X, U, second_order=False)
    np.testing.assert_allclose(d.lx[-1], optimum.value_gradient[stop], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(d.lxx[-1], optimum.value_hessian[stop], rtol=1e-12, atol=1e-15)
    myopic = MyBotProblem(model, reference_tail(reference, start, stop))
    assert window.cost(X, U) == myopic.cost(X, U)


def test_value_terminal_windows_cost_what_full_horizon_mpc_costs():
    env = gym.make(PAPER, reset_noise_scale=NOISE)
    experts = {
        horizon: DDPExpert(env, mode="mpc", replan_every=10, mpc_iterations=1, mpc_horizon=horizon)
        for horizon in (None, SHORT_WINDOW)
    }
    for seed in (0, 1):
        full, window = (_episode(env, experts[h], seed=seed)[0] for h in (None, SHORT_WINDOW))
        assert window == pytest.approx(full, rel=FULL_MPC_TOLERANCE)
    assert all(record.horizon <= SHORT_WINDOW for record in experts[SHORT_WINDOW].solves[1:])
    for expert in experts.values():
        expert.close()


def test_the_tail_problem_costs_the_tail_of_eq_7(optimum):
    env = gym.make(PAPER)
    env.reset(seed=0)
    steps = [env.step(env.unwrapped.action_from_torque_rate(u)) for u in optimum.U]
    rewards, infos = [step[1] for step in steps], [step[4] for step in steps]
    reference = env.unwrapped.reference
    for start in (0, 1, 120, 199):
        problem = MyBotProblem(env.unwrapped.model, reference_tail(reference, start))
        assert problem.horizon == 200 - start
        tail = problem.cost(optimum.X[start:], optimum.U[start:])
        assert tail == pytest.approx(-sum(rewards[start:]), rel=1e-12)
    with pytest.raises(ValueError, match="start must be in"):
        reference_tail(reference, 200)
    # A window 120..150 costs stages 120..149 of eq. 7 and, at step 150, its terminal form:
    # l_150 without its torque-rate term.
    problem = MyBotProblem(env.unwrapped.model, reference_tail(reference, 120, 150))
    assert problem.horizon == 30
    window = problem.cost(optimum.X[120:151], optimum.U[120:150])
    terminal = -(infos[150]["reward_pose"] + infos[150]["reward_velocity"])
    assert window == pytest.approx(-sum(rewards[120:150]) + terminal, rel=1e-12)
    with pytest.raises(ValueError, match="stop must be in"):
        reference_tail(reference, 120, 120)


@pytest.mark.parametrize("mode", ["closed_loop", "mpc"])
def test_reach_expert_plans_the_new_target_after_each_reset(mode):
    env = gym.make(REACH)
    # From eq. (9), whose nominal plans converge far below the stopping tolerance, so that an
    # MPC iteration from the nominal start leaves it as it is (see the window test above).
    expert = DDPExpert(REACH, mode=mode, replan_every=100, mpc_iterations=1, coarse_factor=None)
    targets = []
    for seed in (0, 1):
        cost, observations = _episode(env, expert, seed=seed)
        target = env.unwrapped.task.target_pose
        targets.append(target)
        np.testing.assert_array_equal(observations[0, OBSERVATION_LAYOUT["target_pose"]], target)
        # Without reset noise the episode is the plan for this reference: the same J.
        assert cost == pytest.approx(expert.nominal_plan(observations[0]).cost, rel=1e-9)
    assert not np.allclose(targets[0], targets[1])
    nominal = [record for record in expert.solves if record.nominal]
    assert len(nominal) == 2
    expert.close()


def test_a_batch_is_predicted_row_by_row(experts):
    env = gym.make(PAPER, reset_noise_scale=NOISE)
    rows = [env.reset(seed=seed)[0] for seed in (3, 4)]
    expert = experts["closed_loop"]
    actions, _ = expert.predict(np.array(rows), episode_start=np.array([True, True]))
    assert actions.shape == (2, 7)
    for row, observation in enumerate(rows):
        np.testing.assert_array_equal(actions[row], expert.predict(observation)[0])
    single, _ = expert.predict(rows[0].astype(np.float32))  # a float32 copy is accepted
    np.testing.assert_allclose(single, actions[0], rtol=0, atol=1e-4)


def test_actions_beyond_the_bound_are_clipped_and_counted(optimum):
    env = gym.make(PAPER, action_scale=1.0)  # |U| reaches 3.6 Nm/s: beyond a bound of 1
    observation, _ = env.reset(seed=0)
    expert = DDPExpert(env, mode="open_loop")
    i = int(np.argmax(np.abs(optimum.U).max(axis=1)))
    observation[OBSERVATION_LAYOUT["phase"]] = i / 200
    action, _ = expert.predict(observation)
    np.testing.assert_array_equal(action, np.clip(optimum.U[i], -1, 1))
    assert expert.clipped_actions == 1
    expert.close()


def test_bad_inputs_raise_clear_errors(experts):
    expert = experts["closed_loop"]
    observation, _ = gym.make(PAPER).reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        expert.predict(observation[:45])
    with pytest.raises(ValueError, match="shape"):
        expert.predict(observation.reshape(1, 1, 46))
    bad = observation.copy()
    bad[3] = np.nan
    with pytest.raises(ValueError, match="row 0, entry 3"):
        expert.predict(bad)
    for phase in (0.5 / 200, 1.0):
        bad = observation.copy()
        bad[OBSERVATION_LAYOUT["phase"]] = phase
        with pytest.raises(ValueError, match="not i/N"):
            expert.predict(bad)
    with pytest.raises(ValueError, match="one flag per observation row"):
        expert.predict(observation, episode_start=np.array([True, False]))
    with pytest.raises(ValueError, match="mode must be one of"):
        DDPExpert(PAPER, mode="closed")
    with pytest.raises(ValueError, match="replan_every"):
        DDPExpert(PAPER, mode="mpc", replan_every=0)
    for horizon in (0, 5, 2.5, "50"):
        with pytest.raises(ValueError, match="mpc_horizon"):
            DDPExpert(PAPER, mode="mpc", replan_every=10, mpc_horizon=horizon)
    with pytest.raises(ValueError, match="window_terminal must be one of"):
        DDPExpert(PAPER, mode="mpc", mpc_horizon=50, window_terminal="terminal")
    with pytest.raises(TypeError, match="MyBot arm env"):
        DDPExpert(gym.make("CartPole-v1"))
