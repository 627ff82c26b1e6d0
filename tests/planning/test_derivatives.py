"""Derivatives for the DDP: the batched finite-difference provider and MyBotProblem's cost.

Reference checks are independent of the code under test: plain Python loops over
:func:`mybot_env.dynamics.step` with another step size, and finite differences of
:meth:`MyBotProblem.cost` itself.

The paper's reference starts at q = 0, i.e. exactly on ELY's upper joint limit (range
[-2.6, 0]), and q4 stays within 1e-3 of it for the first 9 steps: a perturbation of +alpha in q4
there can switch MuJoCo's soft limit constraint on, so central differences average two
different one-sided slopes and depend on the step size. The Jacobian comparisons therefore use
steps >= FIRST_SMOOTH_STEP, and the perturbed trajectory is checked to stay inside every joint
range from there on.
"""

import mujoco
import numpy as np
import pytest

from mybot.planning.derivatives import DynamicsDerivativeProvider, FiniteDifferenceProvider
from mybot.planning.problem import MyBotProblem
from mybot_env import dynamics
from mybot_env.arm_parameters import JOINT_RANGES
from mybot_env.cost import trajectory_cost
from mybot_env.joint_range_cost import ONSET
from mybot_env.model import load_model
from mybot_env.reference import compute_reference
from mybot_env.task import Task

NX, NU = 21, 7
FIRST_SMOOTH_STEP = 9


@pytest.fixture(scope="module")
def provider(model):
    fd = FiniteDifferenceProvider(model)
    yield fd
    fd.close()


@pytest.fixture(scope="module")
def problem(model, paper_reference, provider):
    return MyBotProblem(model, paper_reference, provider=provider)


@pytest.fixture(scope="module")
def perturbed(problem, paper_reference):
    """A trajectory away from the reference (where the cost gradient is zero)."""
    rng = np.random.default_rng(0)
    U = paper_reference.actions + rng.normal(scale=0.2, size=paper_reference.actions.shape)
    X = problem.rollout(problem.initial_state, U)
    q, ranges = X[FIRST_SMOOTH_STEP:, :7], np.array(JOINT_RANGES)
    assert min((q - ranges[:, 0]).min(), (ranges[:, 1] - q).min()) > 5e-4
    return X, U


def python_step(model, x, u):
    data = mujoco.MjData(model)
    dynamics.set_state(data, x)
    dynamics.step(model, data, u)
    return dynamics.get_state(data)


def python_jacobians(model, x, u, h=1e-6):
    """Central differences of mybot_env.dynamics.step in all 21 + 7 inputs, one step at a time."""
    fx, fu = np.empty((NX, NX)), np.empty((NX, NU))
    for a in range(NX):
        e = np.zeros(NX)
        e[a] = h
        fx[:, a] = (python_step(model, x + e, u) - python_step(model, x - e, u)) / (2 * h)
    for b in range(NU):
        e = np.zeros(NU)
        e[b] = h
        fu[:, b] = (python_step(model, x, u + e) - python_step(model, x, u - e)) / (2 * h)
    return fx, fu


def test_provider_satisfies_protocol(provider):
    assert isinstance(provider, DynamicsDerivativeProvider)


def test_jacobians_match_independent_python_finite_differences(model, provider, perturbed):
    X, U = perturbed
    fx, fu = provider.jacobians(X, U)
    assert fx.shape == (len(U), NX, NX) and fu.shape == (len(U), NX, NU)
    for i in (FIRST_SMOOTH_STEP, 40, 120, len(U) - 1):
        fx_ref, fu_ref = python_jacobians(model, X[i], U[i])
        assert np.abs(fx[i] - fx_ref).max() / np.abs(fx_ref).max() < 1e-5, i
        assert np.abs(fu[i] - fu_ref).max() / np.abs(fu_ref).max() < 1e-5, i
        # The (q, qdot) rows do not depend on u (torque held over the step).
        assert np.abs(fu_ref[:14]).max() < 1e-9


def test_torque_rows_and_fu_are_exact(model, provider, paper_reference):
    fx, fu = provider.jacobians(paper_reference.states, paper_reference.actions)
    ts = model.opt.timestep
    assert np.array_equal(fx[:, 14:, :14], np.zeros((len(fx), 7, 14)))
    assert np.array_equal(fx[:, 14:, 14:], np.broadcast_to(np.eye(7), (len(fx), 7, 7)))
    assert np.array_equal(fu[:, 14:], np.broadcast_to(ts * np.eye(7), (len(fu), 7, 7)))
    assert np.array_equal(fu[:, :14], np.zeros((len(fu), 14, 7)))


def test_forward_differences_agree_with_central(model, provider, perturbed):
    X, U = perturbed
    forward = FiniteDifferenceProvider(model, central=False, threads=0)
    central_fx = provider.jacobians(X, U)[0][FIRST_SMOOTH_STEP:]
    forward_fx = forward.jacobians(X, U)[0][FIRST_SMOOTH_STEP:]
    assert np.abs(forward_fx - central_fx).max() / np.abs(central_fx).max() < 1e-4
    forward.close()


def test_thread_count_does_not_change_the_result(model, provider, perturbed):
    single = FiniteDifferenceProvider(model, threads=0)
    assert np.array_equal(single.jacobians(*perturbed)[0], provider.jacobians(*perturbed)[0])
    single.close()


def test_second_order_matches_differences_of_the_jacobians(provider, perturbed):
    X, U = perturbed
    steps = [10, 60, 130, len(U) - 1]
    Xs, Us = np.vstack([X[steps], X[-1:]]), U[steps]
    fxx, fux, fuu = provider.second_order(Xs, Us)
    assert fux is None and fuu is None
    assert fxx.shape == (len(steps), NX, NX, NX)
    assert np.array_equal(fxx, np.swapaxes(fxx, 2, 3))
    assert not fxx[:, 14:].any()
    h = 1e-4
    reference = np.empty_like(fxx)
    for b in range(NX):
        e = np.zeros(NX)
        e[b] = h
        reference[..., b] = provider.jacobians(Xs + e, Us)[0] - provider.jacobians(Xs - e, Us)[0]
        reference[..., b] /= 2 * h
    assert np.abs(fxx - reference).max() / np.abs(reference).max() < 2e-5


@pytest.mark.parametrize(
    ("X_shape", "U_shape"), [((200, 21), (200, 7)), ((201, 14), (200, 7)), ((201, 21), (200, 6))]
)
def test_provider_rejects_wrong_shapes(provider, X_shape, U_shape):
    with pytest.raises(ValueError, match="shape"):
        provider.jacobians(np.zeros(X_shape), np.zeros(U_shape))


def test_provider_rejects_nan(provider, paper_reference):
    X = paper_reference.states.copy()
    X[3, 5] = np.nan
    with pytest.raises(ValueError, match=r"X\[3, 5\]"):
        provider.second_order(X, paper_reference.actions)


@pytest.mark.parametrize(
    "kwargs", [{"step_size": 0.0}, {"second_order_step_size": np.nan}, {"threads": -1}]
)
def test_provider_rejects_bad_settings(model, kwargs):
    with pytest.raises(ValueError):
        FiniteDifferenceProvider(model, **kwargs)


def test_provider_rejects_other_models():
    model = mujoco.MjModel.from_xml_string(
        "<mujoco><worldbody><body><joint/><geom size='0.1'/></body></worldbody></mujoco>"
    )
    with pytest.raises(ValueError, match="layout"):
        FiniteDifferenceProvider(model)


# --- MyBotProblem --------------------------------------------------------------------------


def test_reference_controls_reproduce_reference_states(problem, paper_reference):
    X = problem.rollout(problem.initial_state, problem.initial_controls())
    assert np.abs(X - paper_reference.states).max() < 1e-10
    assert problem.state_dim == NX and problem.control_dim == NU and problem.horizon == 200


def test_rollout_and_steps_equal_the_environment_dynamics(model, problem, perturbed):
    X, U = perturbed
    assert np.array_equal(X, dynamics.rollout(model, problem.initial_state, U))
    stepped = [problem.initial_state]
    for i, u in enumerate(U):
        stepped.append(problem.step(i, stepped[-1], u))
    assert np.array_equal(np.array(stepped), X)


def test_step_does_not_depend_on_the_order_of_calls(model, problem, paper_reference):
    """step(i, x, u) is a function of (x, u): along a trajectory that drives joints into
    their limits (where MuJoCo's constraint solver, and its warm start, act), steps called
    as 5, 0, 5, then backwards, give exactly the states of the in-order calls, and those
    agree with the rollout (which carries the solver's warm start) to round-off."""
    rng = np.random.default_rng(1)
    U = paper_reference.actions + rng.normal(scale=50.0, size=paper_reference.actions.shape)
    X = problem.rollout(problem.initial_state, U)
    q, ranges = X[:, :7], np.array(JOINT_RANGES)
    assert ((q < ranges[:, 0]) | (q > ranges[:, 1])).any(axis=1).sum() > 100
    in_order = np.array([problem.step(i, X[i], U[i]) for i in range(problem.horizon)])
    for i in (5, 0, 5):
        assert np.array_equal(problem.step(i, X[i], U[i]), in_order[i])
    backwards = [problem.step(i, X[i], U[i]) for i in range(problem.horizon - 1, -1, -1)]
    assert np.array_equal(np.array(backwards[::-1]), in_order)
    np.testing.assert_allclose(in_order, X[1:], rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="step index i must be in 0..199"):
        problem.step(problem.horizon, X[0], U[0])


def test_cost_equals_trajectory_cost(problem, perturbed, paper_reference):
    for X, U in (perturbed, (paper_reference.states, paper_reference.actions)):
        expected = trajectory_cost(problem.cost_model, problem.kinematics, X, U).total
        assert problem.cost(X, U) == expected


def test_cost_gradients_match_finite_differences_of_cost(problem, perturbed):
    X, U = perturbed
    d = problem.derivatives(X, U, second_order=False)
    d.check_shapes(NX, NU, problem.horizon)
    assert d.fxx is None and d.fux is None and d.fuu is None
    h = 1e-6
    scale = np.abs(d.lx).max()
    for i, a in [(0, 3), (7, 0), (50, 4), (50, 9), (120, 13), (120, 16), (200, 1), (200, 12)]:
        Xp, Xm = X.copy(), X.copy()
        Xp[i, a] += h
        Xm[i, a] -= h
        numeric = (problem.cost(Xp, U) - problem.cost(Xm, U)) / (2 * h)
        # x_0's q4 = 0 lies on the joint-range term's threshold, where its curvature jumps
        # from 0 to Ts w: there the central difference is off by Ts w h / 4.
        barrier = problem.cost_model.joint_range
        on_threshold = a < 7 and X[i, a] in (barrier.lower[a], barrier.upper[a])
        slack = 0.25 * problem.model.opt.timestep * barrier.weight * h if on_threshold else 0.0
        assert abs(numeric - d.lx[i, a]) < 1e-6 * scale + slack, (i, a)
    for i, b in [(0, 0), (99, 3), (199, 6)]:
        Up, Um = U.copy(), U.copy()
        Up[i, b] += h
        Um[i, b] -= h
        numeric = (problem.cost(X, Up) - problem.cost(X, Um)) / (2 * h)
        assert abs(numeric - d.lu[i, b]) < 1e-6 * np.abs(d.lu).max(), (i, b)
    assert not d.lx[:, 14:].any()  # the cost does not depend on tau


def test_gauss_newton_hessians_are_symmetric_psd(problem, perturbed):
    d = problem.derivatives(*perturbed, second_order=False)
    assert np.allclose(d.lxx, np.swapaxes(d.lxx, 1, 2), rtol=0, atol=1e-15 * np.abs(d.lxx).max())
    eigenvalues = np.linalg.eigvalsh(d.lxx)
    assert eigenvalues.min() > -1e-12 * eigenvalues.max()
    assert np.all(np.linalg.eigvalsh(d.luu) > 0)
    assert not d.lux.any()


def test_full_cost_hessian_matches_second_differences_of_cost(problem, perturbed):
    X, U = perturbed
    full = problem.cost_hessian(X, U)
    assert np.array_equal(full, np.swapaxes(full, 1, 2))
    h = 1e-4
    for i, a, b in [(30, 0, 0), (30, 1, 3), (90, 2, 9), (200, 3, 5), (200, 8, 8)]:
        shifted = {}
        for sa in (1, -1):
            for sb in (1, -1):
                Xs = X.copy()
                Xs[i, a] += sa * h
                Xs[i, b] += sb * h
                shifted[sa, sb] = problem.cost(Xs, U)
        numeric = (shifted[1, 1] - shifted[1, -1] - shifted[-1, 1] + shifted[-1, -1]) / (4 * h**2)
        assert abs(numeric - full[i, a, b]) < 1e-5 * np.abs(full[i]).max(), (i, a, b)


def test_full_cost_hessian_is_gauss_newton_at_zero_residual(problem, paper_reference):
    X, U = paper_reference.states, paper_reference.actions
    gauss_newton = problem.derivatives(X, U, second_order=False).lxx
    full = problem.cost_hessian(X, U)
    # x_0 and x_1 have q4 = 0, on the joint-range term's threshold at ELY's end, where its
    # curvature is 0 but that of its onset rises as Ts w d / s: the central difference (step h)
    # of its gradient there is (Ts w / 2) h / (2 s).
    barrier, h = problem.cost_model.joint_range, 1e-6  # h: cost_hessian's default step
    steps, joints = np.nonzero((X[:, :7] == barrier.lower) | (X[:, :7] == barrier.upper))
    assert steps.tolist() == [0, 1] and joints.tolist() == [3, 3]
    full[steps, joints, joints] -= barrier.half_ts_weight * h / (2 * ONSET)
    assert np.abs(full - gauss_newton).max() < 1e-8 * np.abs(gauss_newton).max()


def test_second_order_derivatives_on_a_short_task(model):
    reference = compute_reference(model, Task(horizon=12))
    problem = MyBotProblem(model, reference)
    d = problem.derivatives(reference.states, reference.actions, second_order=True)
    d.check_shapes(NX, NU, 12)
    assert d.fxx is not None and d.fux is None and d.fuu is None
    assert len(problem.derivative_times) == 1 and problem.derivative_times[0].second_order > 0


def test_problem_rejects_bad_inputs(model, problem, paper_reference):
    X, U = paper_reference.states, paper_reference.actions
    with pytest.raises(ValueError, match="X has shape"):
        problem.cost(X[:-1], U)
    with pytest.raises(ValueError, match="U has shape"):
        problem.derivatives(X, U[:, :6], second_order=False)
    bad = U.copy()
    bad[4, 2] = np.inf
    with pytest.raises(ValueError, match=r"U\[4, 2\]"):
        problem.rollout(X[0], bad)
    with pytest.raises(ValueError, match="x0"):
        problem.rollout(np.full(NX, np.nan), U)
    with pytest.raises(ValueError, match="timestep"):
        MyBotProblem(load_model(timestep=0.005), paper_reference)
    with pytest.raises(TypeError, match="provider"):
        MyBotProblem(model, paper_reference, provider=object())


def test_cost_derivatives_equal_the_dense_gauss_newton_products(problem, perturbed):
    """l_x = Ts (dr/dx)' W r and l_xx = Ts (dr/dx)' W (dr/dx) with the full (T, 12, 21) residual
    Jacobian, as eq. (7) defines them, against the block-wise products of TrackingCost."""
    X, U = perturbed
    cost = problem.cost_model
    kinematics = problem.kinematics.trajectory_derivatives(X[:, :7], X[:, 7:14])
    d = cost.derivatives(kinematics, U, X[:, :7])
    residual = np.concatenate(
        [
            cost.pose_errors(kinematics["pose"]),
            kinematics["pose_velocity"] - cost.reference_pose_velocities,
        ],
        axis=1,
    )
    jacobian = np.zeros((len(X), 12, NX))
    jacobian[:, :6, :7] = kinematics["d_pose_dq"]
    jacobian[:, 6:, :7] = kinematics["d_velocity_dq"]
    jacobian[:, 6:, 7:14] = kinematics["jacobian"]
    weight = cost.timestep * np.concatenate([cost.weights.pose, cost.weights.velocity])
    lx = np.einsum("trx,r,tr->tx", jacobian, weight, residual)
    lxx = np.einsum("trx,r,try->txy", jacobian, weight, jacobian)
    lx[:, :7] += cost.joint_range.gradient(X[:, :7])  # the joint-range term's exact parts
    lxx[:, range(7), range(7)] += cost.joint_range.hessian_diagonal(X[:, :7])
    np.testing.assert_allclose(d["lx"], lx, rtol=0, atol=1e-12 * np.abs(lx).max())
    np.testing.assert_allclose(d["lxx"], lxx, rtol=0, atol=1e-12 * np.abs(lxx).max())
    np.testing.assert_array_equal(d["lu"], cost.timestep * cost.weights.torque_rate * U)
    np.testing.assert_array_equal(d["luu"][7], cost.timestep * np.diag(cost.weights.torque_rate))
