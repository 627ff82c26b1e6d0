"""Via points: the task's checks, the reference through them, the via-point term's derivatives,
MyBotArmViaPoint-v1 and its replay, and ``mybot viapoint``."""

import json
import pickle
from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import mybot_env  # noqa: F401  (registers the ids)
from mybot.agents.expert import DDPExpert
from mybot.agents.expert_plans import reference_tail
from mybot.experiments.cli import main
from mybot.experiments.via_point_experiment import via_point_task
from mybot.planning.plan import plan
from mybot.planning.problem import MyBotProblem
from mybot_env.cost import TrackingCost, trajectory_cost
from mybot_env.envs.mybot_via_point import VIA_OBSERVATION_DIM, MyBotArmViaPointEnv
from mybot_env.kinematics import ArmKinematics
from mybot_env.reference import compute_reference, minimum_jerk_path
from mybot_env.task import Task, ViaPoint
from mybot_env.via_point_path import minimum_jerk_via_path

VIA_ID = "mybot_env:MyBotArmViaPoint-v1"


@pytest.fixture(scope="module")
def via_task():
    """The paper's p0 and pN through the via points MyBotArmViaPoint-v1 draws for them at
    seed 0 (the task of ``mybot viapoint``)."""
    return via_point_task(seed=0)


@pytest.fixture(scope="module")
def via_reference(model, via_task):
    return compute_reference(model, via_task)


@pytest.mark.parametrize(
    ("via_points", "message"),
    [
        ([(0.505, np.zeros(6))], "not on the sample grid"),
        ([(0.0, np.zeros(6))], "strictly inside"),
        ([(2.0, np.zeros(6))], "strictly inside"),
        ([(1.0, np.zeros(6)), (0.5, np.zeros(6))], "increase strictly"),
        ([(0.5, np.zeros(5))], "6 finite numbers"),
        ([(0.5, [np.nan] * 6)], "6 finite numbers"),
        ([3.0], "ViaPoint\\(time, pose\\)"),
    ],
)
def test_task_rejects_bad_via_points(via_points, message):
    with pytest.raises(ValueError, match=message):
        Task(via_points=via_points)
    with pytest.raises(ValueError, match="via_point_weight"):
        Task(via_point_weight=-1.0)


def test_task_takes_pairs_and_gives_their_steps():
    task = Task(via_points=[(0.5, [0.1] * 6), (1.25, np.ones(6))])
    assert task.via_steps == (50, 125)
    assert all(isinstance(point, ViaPoint) for point in task.via_points)


def test_reference_passes_through_every_via_pose(model, via_task, via_reference):
    kinematics = ArmKinematics(model)
    assert len(via_reference.via_ik) == len(via_task.via_points) >= 2
    for step, point in zip(via_task.via_steps, via_task.via_points, strict=True):
        desired_pose = kinematics.pose(via_reference.desired.positions[step])
        np.testing.assert_allclose(desired_pose, point.pose, atol=1e-5)  # the IK's tolerance
        # computed torque with the torque held over each step tracks it to about a millimetre
        assert np.linalg.norm(via_reference.poses[step, :3] - point.pose[:3]) < 3e-3
    # and it still ends at rest at pN, from x*_0 at p0
    np.testing.assert_allclose(via_reference.desired.velocities[[0, -1]], 0, atol=1e-12)
    assert np.linalg.norm(via_reference.poses[-1, :3] - via_task.target_pose[:3]) < 1e-3


def _jerk_and_snap(coefficients, tau):
    j = np.arange(6)
    jerk = sum(
        j[k] * (j[k] - 1) * (j[k] - 2) * coefficients[k] * tau ** (k - 3) for k in range(3, 6)
    )
    snap = sum(
        j[k] * (j[k] - 1) * (j[k] - 2) * (j[k] - 3) * coefficients[k] * tau ** (k - 4)
        for k in range(4, 6)
    )
    return jerk, snap


def test_via_path_is_continuous_and_minimizes_jerk():
    rng = np.random.default_rng(0)
    knots = rng.uniform(-1, 1, (5, 3))
    times = np.array([0.0, 0.4, 0.9, 1.5, 2.0])
    path = minimum_jerk_via_path(knots, times)
    for k in range(1, 4):
        left = path.evaluate(times[k : k + 1], np.array([k - 1]))
        right = path.evaluate(times[k : k + 1], np.array([k]))
        for a, b in zip(left, right, strict=True):  # position, velocity, acceleration
            np.testing.assert_allclose(a, b, atol=1e-10)
        np.testing.assert_allclose(left[0][0], knots[k], atol=1e-12)
        # optimality of the free via velocities and accelerations: jerk and snap continuous
        # too (Flash & Hogan's via-point solution)
        h = times[k] - times[k - 1]
        left_js = _jerk_and_snap(path.coefficients[k - 1], h)
        right_js = _jerk_and_snap(path.coefficients[k], 0.0)
        for a, b in zip(left_js, right_js, strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-8, atol=1e-8)


def test_via_path_without_via_points_is_eq_4():
    q0, qN = np.array([0.1, -0.3]), np.array([1.0, 0.4])
    path = minimum_jerk_via_path(np.array([q0, qN]), np.array([0.0, 2.0]))
    t = np.arange(201) * 0.01
    expected = minimum_jerk_path(q0, qN, 200, 0.01)
    for got, want in zip(
        path.evaluate(t, np.zeros(201, dtype=int)),
        (expected.positions, expected.velocities, expected.accelerations),
        strict=True,
    ):
        np.testing.assert_allclose(got, want, atol=1e-12)


def _via_cost(model, via_reference):
    return MyBotProblem(model, via_reference), TrackingCost.for_reference(via_reference)


def test_via_term_derivatives_match_finite_differences(model, via_task, via_reference):
    """The via term's part of l_x (with it minus without it) against central differences of
    its value, and its Gauss-Newton l_xx against the exact Hessian where e_v = 0."""
    kinematics = ArmKinematics(model)
    rng = np.random.default_rng(1)
    X = via_reference.states + rng.normal(0, 0.02, via_reference.states.shape)
    U = via_reference.actions
    with_via = TrackingCost.for_reference(via_reference)
    without = TrackingCost.for_reference(
        replace(via_reference, task=replace(via_task, via_point_weight=0))
    )
    assert without.via_points is None and with_via.via_points is not None

    def via_term(states):
        return trajectory_cost(with_via, kinematics, states, U).via_point

    def via_derivatives(states):
        arguments = (
            kinematics.trajectory_derivatives(states[:, :7], states[:, 7:14]),
            U,
            states[:, :7],
        )
        full, base = with_via.derivatives(*arguments), without.derivatives(*arguments)
        return full["lx"] - base["lx"], full["lxx"] - base["lxx"]

    lx, _ = via_derivatives(X)
    h = 1e-6
    for step in via_task.via_steps:
        for a in range(14):
            plus, minus = X.copy(), X.copy()
            plus[step, a] += h
            minus[step, a] -= h
            numeric = (via_term(plus) - via_term(minus)) / (2 * h)
            assert lx[step, a] == pytest.approx(numeric, rel=1e-5, abs=1e-9)
    assert np.count_nonzero(np.abs(lx).sum(axis=1)) == len(via_task.via_steps)

    # At a state whose pose is the via pose the residual is zero and Gauss-Newton is exact.
    step = via_task.via_steps[0]
    at_via = X.copy()
    at_via[step, :7] = via_reference.via_ik[0].joint_positions
    target = kinematics.pose(at_via[step, :7])
    points = (ViaPoint(via_task.via_points[0].time, target), *via_task.via_points[1:])
    with_via = TrackingCost.for_reference(
        replace(via_reference, task=replace(via_task, via_points=points))
    )
    _, lxx = via_derivatives(at_via)
    h = 1e-4
    for a in range(7):
        for b in range(7):
            shifted = {}
            for sa, sb in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
                states = at_via.copy()
                states[step, a] += sa * h
                states[step, b] += sb * h
                shifted[sa, sb] = via_term(states)
            numeric = (shifted[1, 1] - shifted[1, -1] - shifted[-1, 1] + shifted[-1, -1]) / (
                4 * h * h
            )
            assert lxx[step, a, b] == pytest.approx(numeric, rel=1e-3, abs=1e-6)


def test_ddp_plan_on_a_via_task_replays_through_the_env(via_task):
    result = plan(via_task)
    assert result.status.value.startswith("converged")
    env = gym.make("mybot_env:MyBotArm-v0", task=via_task)
    env.reset(seed=0)
    unwrapped = env.unwrapped
    np.testing.assert_array_equal(unwrapped.state, result.X[0])
    total, via = 0.0, 0.0
    for u in result.U:
        _, reward, terminated, truncated, info = env.step(unwrapped.action_from_torque_rate(u))
        total += reward
        via += info["reward_via_point"]
    assert truncated and not terminated
    assert -total == pytest.approx(result.cost, rel=1e-9)
    cost = trajectory_cost(unwrapped.cost, unwrapped.kinematics, result.X, result.U)
    assert -via == pytest.approx(cost.via_point, rel=1e-9) and cost.via_point > 0


def test_via_point_env_passes_check_env_and_draws_one_to_three_via_points():
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gym.make(VIA_ID)
    check_env(env.unwrapped, skip_render_check=True)
    sb3_check_env(gym.make(VIA_ID))
    counts = set()
    for seed in range(8):
        observation, _ = env.reset(seed=seed)
        task = env.unwrapped.task
        assert observation.shape == (VIA_OBSERVATION_DIM,)
        counts.add(len(task.via_points))
        assert observation[67:70].sum() == len(task.via_points)
        named = MyBotArmViaPointEnv.task_from_observation(task, observation[34:])
        assert named.via_steps == task.via_steps
        for a, b in zip(named.via_points, task.via_points, strict=True):
            np.testing.assert_array_equal(a.pose, b.pose)
    assert counts <= {1, 2, 3} and len(counts) > 1
    assert gym.make("mybot_env:MyBotArm-v0").observation_space.shape == (46,)


def test_via_point_env_reset_options_and_pickle():
    env = MyBotArmViaPointEnv(via_point_weight=500.0)
    with pytest.raises(ValueError, match="not on the sample grid"):
        env.reset(seed=0, options={"via_points": [(0.333, np.zeros(6))]})
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(seed=0, options={"via": []})
    env.reset(seed=2)
    for _ in range(5):
        env.step(np.full(7, 0.1))
    copy = pickle.loads(pickle.dumps(env))
    assert copy.task.via_point_weight == 500.0
    assert copy.task.via_steps == env.task.via_steps
    np.testing.assert_array_equal(copy.step(np.zeros(7))[0], env.step(np.zeros(7))[0])


def test_expert_on_the_via_point_env_reproduces_its_plan():
    env = gym.make(VIA_ID)
    expert = DDPExpert(VIA_ID, mode="open_loop")
    observation, _ = env.reset(seed=5)
    total, done = 0.0, False
    while not done:
        action, _ = expert.predict(observation)
        observation, reward, terminated, truncated, _ = env.step(action)
        total += reward
        done = terminated or truncated
    nominal = expert.solves[0]
    assert nominal.nominal and nominal.status.value.startswith("converged")
    assert -total == pytest.approx(nominal.cost, rel=1e-9)
    expert.close()


def test_viapoint_command_runs_at_a_tiny_budget(tmp_path, capsys):
    assert main(["viapoint", "--out", str(tmp_path), "--max-iterations", "2"]) == 0
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    columns = metrics["columns"]
    assert list(columns) == ["reference", "optimized", "optimized, w_v = 0"]
    count = len(metrics["via_points"])
    assert all(len(column["via_point_errors"]) == count for column in columns.values())
    assert columns["optimized"]["cost"] < columns["reference"]["cost"]
    for name in ("viapoint.md", "viapoint_fig3_paths.png", "viapoint_fig4_position_error.png"):
        assert (tmp_path / name).stat().st_size > 0
    assert "error at via 1" in capsys.readouterr().out


def test_mpc_tail_keeps_the_via_points_inside_its_window(model, via_task, via_reference):
    """A tail i..N of a via-point reference costs the full problem's l_i + ... + l_N."""
    start = via_task.via_steps[0] - 10
    tail = reference_tail(via_reference, start)
    assert tail.task.via_steps == tuple(k - start for k in via_task.via_steps)
    kinematics = ArmKinematics(model)
    full_cost = TrackingCost.for_reference(via_reference)
    X, U = via_reference.states, via_reference.actions
    poses, velocities = kinematics.trajectory(X[:, :7], X[:, 7:14])
    head = sum(
        full_cost.stage(i, poses[i], velocities[i], U[i], X[i, :7]).total for i in range(start)
    )
    full = trajectory_cost(full_cost, kinematics, X, U).total
    tail_cost = trajectory_cost(TrackingCost.for_reference(tail), kinematics, X[start:], U[start:])
    assert tail_cost.via_point > 0
    assert tail_cost.total == pytest.approx(full - head, rel=1e-12)
