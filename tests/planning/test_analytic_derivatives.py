"""AnalyticRK4Provider against MuJoCo and Pinocchio: model, forward dynamics and its
derivatives, step, Jacobians, limit detection.

Every reference value comes from MuJoCo through :func:`mybot_env.dynamics.step`, or from
Pinocchio's ``aba``/``computeABADerivatives`` of the arm rebuilt here (an independent
implementation of the rigid-body derivatives); the finite differences are this file's own
central-difference loops (eq. 13), independent of both providers.
"""

import mujoco
import numpy as np
import pytest

from mybot.planning.analytic_derivatives import (
    AnalyticRK4Provider,
    JointLimitWarning,
    unmodelled_dynamics,
)
from mybot.planning.derivatives import FiniteDifferenceProvider
from mybot_env.chain import serial_chain
from mybot_env.dynamics import get_state, rollout, set_state, step
from mybot_env.model import load_model, model_path
from mybot_env.rigid_body_dynamics import forward_dynamics
from mybot_env.rk4 import rk4_step

FD_STEP = 1e-5
"""alpha of eq. (13) (Table II)."""


def mujoco_next(model: mujoco.MjModel, data: mujoco.MjData, x: np.ndarray, u: np.ndarray):
    """x_{i+1} = F(x, u) by MuJoCo."""
    set_state(data, x)
    step(model, data, u)
    return get_state(data)


def mujoco_jacobians(model, X, U, steps=None, h=FD_STEP):
    """F_x, F_u of :func:`mybot_env.dynamics.step` at ``steps`` by central differences."""
    data = mujoco.MjData(model)
    steps = range(len(U)) if steps is None else steps
    nx, nu = X.shape[1], U.shape[1]
    fx, fu = np.empty((len(steps), nx, nx)), np.empty((len(steps), nx, nu))
    for row, i in enumerate(steps):
        for a in range(nx + nu):
            plus, minus = [X[i].copy(), U[i].copy()], [X[i].copy(), U[i].copy()]
            which, index = (0, a) if a < nx else (1, a - nx)
            plus[which][index] += h
            minus[which][index] -= h
            column = (mujoco_next(model, data, *plus) - mujoco_next(model, data, *minus)) / (2 * h)
            if a < nx:
                fx[row, :, a] = column
            else:
                fu[row, :, index] = column
    return fx, fu


def relative_errors(actual: np.ndarray, expected: np.ndarray) -> np.ndarray:
    """Per step max |actual - expected| / max |expected|."""
    axes = tuple(range(1, expected.ndim))
    return np.abs(actual - expected).max(axis=axes) / np.abs(expected).max(axis=axes)


def limit_free(model: mujoco.MjModel) -> mujoco.MjModel:
    """A copy of the arm with MuJoCo's joint-limit constraint disabled."""
    free = load_model(model.opt.timestep)
    free.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_LIMIT
    return free


@pytest.fixture(scope="module")
def provider(model):
    return AnalyticRK4Provider(model)


@pytest.fixture(scope="module")
def random_trajectory(paper_reference, model):
    """60 steps from a perturbed reference state x*_40 under perturbed reference controls."""
    rng = np.random.default_rng(7)
    x0 = paper_reference.states[40] + rng.normal(0.0, 1.0, 21) * np.repeat([0.1, 0.3, 0.02], 7)
    actions = paper_reference.actions[40:100]
    U = actions + rng.normal(0.0, 1.0, actions.shape) * actions.std(axis=0)
    return rollout(model, x0, U), U


def build_pinocchio_model(model: mujoco.MjModel):
    """The MuJoCo arm as a Pinocchio model: same bodies, hinges, inertias and gravity."""
    pin = pytest.importorskip("pinocchio")
    pinocchio_model = pin.Model()
    basis = {0: pin.JointModelRX, 1: pin.JointModelRY, 2: pin.JointModelRZ}
    for joint in range(model.njnt):
        body = int(model.jnt_bodyid[joint])
        axis = int(np.flatnonzero(model.jnt_axis[joint])[0])
        np.testing.assert_array_equal(model.jnt_axis[joint], np.eye(3)[axis])
        placement = pin.SE3(quaternion_matrix(model.body_quat[body]), model.body_pos[body].copy())
        index = pinocchio_model.addJoint(
            joint, basis[axis](), placement, model.joint(joint).name
        )  # parent joint = the previous one: a serial chain
        principal = quaternion_matrix(model.body_iquat[body])
        tensor = principal @ np.diag(model.body_inertia[body]) @ principal.T
        inertia = pin.Inertia(float(model.body_mass[body]), model.body_ipos[body].copy(), tensor)
        pinocchio_model.appendBodyToJoint(index, inertia, pin.SE3.Identity())
    pinocchio_model.armature = model.dof_armature.copy()
    pinocchio_model.gravity = pin.Motion(np.concatenate([model.opt.gravity, np.zeros(3)]))
    return pinocchio_model


def quaternion_matrix(quaternion: np.ndarray) -> np.ndarray:
    matrix = np.empty(9)
    mujoco.mju_quat2Mat(matrix, quaternion)
    return matrix.reshape(3, 3)


def test_pinocchio_model_is_the_mujoco_arm(model):
    pin = pytest.importorskip("pinocchio")
    ours = build_pinocchio_model(model)
    parsed = pin.buildModelFromMJCF(str(model_path()))
    assert ours.nq == ours.nv == parsed.nv == model.nv
    np.testing.assert_allclose(parsed.gravity.linear, ours.gravity.linear, rtol=0, atol=1e-15)
    for joint in range(model.njnt):
        index = joint + 1
        inertia, reference = ours.inertias[index], parsed.inertias[index]
        assert ours.names[index] == parsed.names[index] == model.joint(joint).name
        np.testing.assert_allclose(inertia.inertia, reference.inertia, atol=1e-9)
        assert inertia.mass == pytest.approx(reference.mass, abs=1e-12)
        np.testing.assert_allclose(inertia.lever, reference.lever, atol=1e-12)
        placement, parsed_placement = ours.jointPlacements[index], parsed.jointPlacements[index]
        np.testing.assert_allclose(placement.homogeneous, parsed_placement.homogeneous, atol=1e-12)
        assert parsed.joints[index].shortname() == ours.joints[index].shortname()


def test_rigid_body_derivatives_equal_pinocchio(model):
    """qdd, d qdd/dq, d qdd/dqdot and M^-1 of the compiled kernel against Pinocchio's
    computeABADerivatives, at random states over (and beyond) the joint ranges."""
    pin = pytest.importorskip("pinocchio")
    pinocchio_model = build_pinocchio_model(model)
    data = pinocchio_model.createData()
    chain = serial_chain(model)
    rng = np.random.default_rng(3)
    for _ in range(30):
        q = rng.uniform(-3.0, 3.0, 7)
        qdot, tau = rng.normal(0.0, 2.0, 7), rng.normal(0.0, 5.0, 7)
        acceleration, jacobian = forward_dynamics(chain, q, qdot, tau)
        pin.computeABADerivatives(pinocchio_model, data, q, qdot, tau)
        expected = np.hstack([data.ddq_dq, data.ddq_dv, data.Minv])
        np.testing.assert_allclose(
            acceleration, data.ddq, rtol=0, atol=1e-12 * np.abs(data.ddq).max()
        )
        for block in range(3):
            columns = slice(7 * block, 7 * block + 7)
            scale = np.abs(expected[:, columns]).max()
            assert np.abs(jacobian[:, columns] - expected[:, columns]).max() < 1e-12 * scale


def test_rigid_body_derivatives_equal_finite_differences(model):
    """The same derivatives against central differences of the compiled qdd (no Pinocchio)."""
    chain = serial_chain(model)
    rng = np.random.default_rng(4)
    h = 1e-6
    for _ in range(5):
        z = np.concatenate([rng.uniform(-2, 2, 7), rng.normal(0, 2, 7), rng.normal(0, 5, 7)])
        _, jacobian = forward_dynamics(chain, z[:7], z[7:14], z[14:])
        expected = np.empty((7, 21))
        for a in range(21):
            plus, minus = z.copy(), z.copy()
            plus[a] += h
            minus[a] -= h
            expected[:, a] = (
                forward_dynamics(chain, plus[:7], plus[7:14], plus[14:])[0]
                - forward_dynamics(chain, minus[:7], minus[7:14], minus[14:])[0]
            ) / (2 * h)
        assert np.abs(jacobian - expected).max() < 1e-7 * np.abs(expected).max()


def test_forward_dynamics_equal_mujoco_qacc(model):
    rng = np.random.default_rng(1)
    low, high = model.jnt_range[:, 0], model.jnt_range[:, 1]
    data, chain = mujoco.MjData(model), serial_chain(model)
    for _ in range(20):
        q = low + (high - low) * rng.uniform(0.05, 0.95, model.nv)
        qdot, tau = rng.normal(0.0, 1.0, model.nv), rng.normal(0.0, 2.0, model.nv)
        data.qpos[:], data.qvel[:], data.act[:], data.ctrl[:] = q, qdot, tau, 0.0
        mujoco.mj_forward(model, data)
        acceleration, _ = forward_dynamics(chain, q, qdot, tau)
        scale = max(1.0, np.abs(data.qacc).max())
        assert np.abs(acceleration - data.qacc).max() / scale < 1e-10


def test_rk4_step_is_thread_count_independent(model, paper_reference):
    """The batch is split over threads: one thread and several give the same bits."""
    chain, states = serial_chain(model), paper_reference.states
    bounds = np.full(7, -np.inf), np.full(7, np.inf)
    serial = rk4_step(chain, states, model.opt.timestep, *bounds, True, threads=1)
    for threads in (2, 3, 250):
        parallel = rk4_step(chain, states, model.opt.timestep, *bounds, True, threads=threads)
        for one, many in zip(serial, parallel, strict=True):
            np.testing.assert_array_equal(one, many)


def test_provider_works_in_a_forked_child(model, paper_reference):
    """multiprocessing's default start method forks: a child of a process that has used the
    provider can use it too (numba's OpenMP layer would kill it)."""
    import multiprocessing

    X, U = paper_reference.states, paper_reference.actions
    provider = AnalyticRK4Provider(model, threads=2)
    expected = provider.jacobians(X, U)[0]
    context = multiprocessing.get_context("fork")
    with context.Pool(1) as pool:
        child = pool.apply_async(provider.jacobians, (X, U)).get(timeout=60)[0]
    np.testing.assert_array_equal(child, expected)


def test_serial_chain_rejects_a_tree():
    tree = mujoco.MjModel.from_xml_string(
        """<mujoco><worldbody>
        <body name="a"><joint name="j1" type="hinge"/><geom size=".1" mass="1"/>
          <body name="b"><joint name="j2" type="hinge"/><geom size=".1" mass="1"/></body>
          <body name="c"><joint name="j3" type="hinge"/><geom size=".1" mass="1"/></body>
        </body></worldbody></mujoco>"""
    )
    with pytest.raises(ValueError, match="serial chain"):
        serial_chain(tree)


def test_step_equals_mujoco_step(model, provider, paper_reference, random_trajectory):
    data = mujoco.MjData(model)
    for X, U in ((paper_reference.states, paper_reference.actions), random_trajectory):
        reached = provider.step(X[:-1], U)
        expected = [mujoco_next(model, data, x, u) for x, u in zip(X[:-1], U, strict=True)]
        assert provider.last_limit_steps.size == 0
        assert np.abs(reached - expected).max() < 1e-10


def test_jacobians_match_mujoco_along_the_paper_reference(model, provider, paper_reference):
    X, U = paper_reference.states, paper_reference.actions
    fx, fu = provider.jacobians(X, U)
    assert provider.last_limit_steps.size == 0
    expected_fx, expected_fu = mujoco_jacobians(model, X, U)
    free_fx, free_fu = mujoco_jacobians(limit_free(model), X, U)
    # The analytic step is MuJoCo's without limit constraints: equal at every step.
    assert relative_errors(fx, free_fx).max() < 1e-8
    np.testing.assert_allclose(fu, free_fu, rtol=0, atol=1e-10)
    np.testing.assert_allclose(fu, expected_fu, rtol=0, atol=1e-10)
    # With limits, the stencil of x_0 (q4 = 0 on ELY's upper limit, at rest) straddles the
    # limit: MuJoCo's step has a kink there and a central difference averages its sides.
    straddling = np.flatnonzero(np.abs(expected_fx - free_fx).max(axis=(1, 2)) > 0)
    assert X[0, 3] == model.jnt_range[3, 1]
    assert set(straddling) <= {0, 1}
    smooth = np.setdiff1d(np.arange(len(U)), straddling)
    assert relative_errors(fx[smooth], expected_fx[smooth]).max() < 1e-8


def test_jacobians_match_mujoco_along_a_random_trajectory(model, provider, random_trajectory):
    X, U = random_trajectory
    fx, fu = provider.jacobians(X, U)
    assert provider.last_limit_steps.size == 0
    expected_fx, expected_fu = mujoco_jacobians(model, X, U)
    assert relative_errors(fx, expected_fx).max() < 1e-8
    np.testing.assert_allclose(fu, expected_fu, rtol=0, atol=1e-10)


def test_second_order_matches_differences_of_mujoco_jacobians(model, provider, random_trajectory):
    X, U = random_trajectory
    steps, h = [10, 40], 1e-4
    fxx, fux, fuu = provider.second_order(X, U)
    assert fux is None and fuu is None
    np.testing.assert_array_equal(fxx[:, 14:], 0.0)
    np.testing.assert_allclose(fxx, np.swapaxes(fxx, 2, 3), rtol=0, atol=1e-12)
    for i in steps:
        expected = np.empty((21, 21, 21))
        for b in range(21):
            plus, minus = X[i : i + 2].copy(), X[i : i + 2].copy()
            plus[0, b] += h
            minus[0, b] -= h
            difference = (
                mujoco_jacobians(model, plus, U[i : i + 1], h=h)[0]
                - mujoco_jacobians(model, minus, U[i : i + 1], h=h)[0]
            )
            expected[:, :, b] = difference[0] / (2 * h)
        assert np.abs(fxx[i] - expected).max() / np.abs(expected).max() < 1e-5


def test_limit_detection(model, paper_reference):
    X, U = paper_reference.states[:21].copy(), paper_reference.actions[:20]
    X[5, 3] = 0.05  # ELY above its upper limit 0
    X[10, 0] = model.jnt_range[0, 0] - 0.01  # SHY below its lower limit
    X[15, 3], X[15, 10] = -1e-4, 2.0  # inside, but the RK4 stages cross ELY's limit
    provider = AnalyticRK4Provider(model, on_limit="ignore")
    fx, _ = provider.jacobians(X, U)
    assert provider.last_limit_steps.tolist() == [5, 10, 15]
    # Where detected, MuJoCo's Jacobian has the constraint's; elsewhere they agree.
    checked = [4, 5, 10, 15, 16]
    expected = mujoco_jacobians(model, X, U, steps=checked)[0]
    errors = dict(zip(checked, relative_errors(fx[checked], expected), strict=True))
    assert all(errors[i] > 1e-3 for i in (5, 10, 15)), errors
    assert all(errors[i] < 1e-8 for i in (4, 16)), errors
    provider.second_order(X, U)
    assert provider.last_limit_steps.tolist() == [5, 10, 15]
    provider.step(X[[4, 5, 15]], U[[4, 5, 15]])
    assert provider.last_limit_steps.tolist() == [1, 2]
    with pytest.warns(JointLimitWarning, match=r"3 of 20 steps \(first: \[5, 10, 15\]\)"):
        AnalyticRK4Provider(model, on_limit="warn").jacobians(X, U)
    with pytest.raises(ValueError, match="outside its range"):
        AnalyticRK4Provider(model, on_limit="raise").jacobians(X, U)


def test_limit_steps_take_mujocos_finite_differences(model, paper_reference):
    """The default on_limit="finite_differences": MuJoCo's constrained derivatives at the limit
    steps (FiniteDifferenceProvider's, eq. 13), the analytic ones elsewhere."""
    X, U = paper_reference.states[:21].copy(), paper_reference.actions[:20]
    X[5, 3] = 0.05  # ELY above its upper limit 0
    X[10, 0] = model.jnt_range[0, 0] - 0.01
    provider = AnalyticRK4Provider(model)
    finite_differences = FiniteDifferenceProvider(model)
    try:
        fx, fu = provider.jacobians(X, U)
        fxx = provider.second_order(X, U)[0]
        assert provider.last_limit_steps.tolist() == [5, 10]
        expected_fx = finite_differences.jacobians(X, U)[0]
        expected_fxx = finite_differences.second_order(X, U)[0]
    finally:
        provider.close()
        finite_differences.close()
    np.testing.assert_array_equal(fx[[5, 10]], expected_fx[[5, 10]])
    np.testing.assert_array_equal(fxx[[5, 10]], expected_fxx[[5, 10]])
    unconstrained = AnalyticRK4Provider(model, on_limit="ignore").jacobians(X, U)[0]
    assert np.abs(unconstrained[5] - fx[5]).max() > 1e-3 * np.abs(fx[5]).max()
    others = np.setdiff1d(np.arange(1, 20), [5, 10])  # step 0: x_0 sits on ELY's limit
    np.testing.assert_array_equal(fx[others], unconstrained[others])
    assert relative_errors(fx[others], expected_fx[others]).max() < 1e-8


def damped_arm(model: mujoco.MjModel) -> mujoco.MjModel:
    """A copy of the arm with a different joint damping d_j (Nm s/rad) on each joint."""
    damped = load_model(model.opt.timestep)
    damped.dof_damping[:] = [0.8, 0.6, 0.5, 0.4, 0.2, 0.1, 0.05]
    return damped


def test_damped_forward_dynamics_and_step_equal_mujocos(model, random_trajectory):
    """Joint damping -d qdot in the compiled dynamics: MuJoCo's qacc, and under RK4 (where
    MuJoCo's damping is explicit, a passive force at each stage) MuJoCo's step."""
    damped = damped_arm(model)
    chain, data = serial_chain(damped), mujoco.MjData(damped)
    rng = np.random.default_rng(3)
    low, high = damped.jnt_range[:, 0], damped.jnt_range[:, 1]
    for _ in range(10):
        q = low + (high - low) * rng.uniform(0.05, 0.95, damped.nv)
        qdot, tau = rng.normal(0.0, 1.0, damped.nv), rng.normal(0.0, 2.0, damped.nv)
        data.qpos[:], data.qvel[:], data.act[:], data.ctrl[:] = q, qdot, tau, 0.0
        mujoco.mj_forward(damped, data)
        acceleration, _ = forward_dynamics(chain, q, qdot, tau)
        assert np.abs(acceleration - data.qacc).max() / max(1.0, np.abs(data.qacc).max()) < 1e-10
    X = rollout(damped, random_trajectory[0][0], random_trajectory[1])
    provider = AnalyticRK4Provider(damped)
    reached = provider.step(X[:-1], random_trajectory[1])
    assert provider.last_limit_steps.size == 0
    assert np.abs(reached - X[1:]).max() < 1e-10
    assert np.abs(X - rollout(model, X[0], random_trajectory[1])).max() > 1e-2  # damping acts


def test_damped_jacobians_match_finite_differences(model, random_trajectory):
    damped = damped_arm(model)
    U = random_trajectory[1]
    X = rollout(damped, random_trajectory[0][0], U)
    fx, fu = AnalyticRK4Provider(damped).jacobians(X, U)
    finite = FiniteDifferenceProvider(damped, threads=0)
    expected_fx, expected_fu = finite.jacobians(X, U)
    finite.close()
    assert relative_errors(fx, expected_fx).max() < 1e-8
    np.testing.assert_allclose(fu, expected_fu, rtol=0, atol=1e-10)
    undamped = AnalyticRK4Provider(model).jacobians(X, U)[0]
    assert relative_errors(undamped, expected_fx).max() > 1e-4  # the damping terms matter


def test_rejects_what_it_does_not_model():
    rough = load_model()
    rough.dof_frictionloss[:] = 0.1
    assert "forward dynamics differ" in unmodelled_dynamics(rough)
    with pytest.raises(ValueError, match="friction loss"):
        AnalyticRK4Provider(rough)
    euler = load_model()
    euler.opt.integrator = mujoco.mjtIntegrator.mjINT_EULER
    with pytest.raises(ValueError, match="RK4"):
        AnalyticRK4Provider(euler)


def test_rejects_bad_arguments(model, provider, paper_reference):
    X, U = paper_reference.states, paper_reference.actions
    with pytest.raises(ValueError, match="on_limit"):
        AnalyticRK4Provider(model, on_limit="loud")
    with pytest.raises(ValueError, match="threads must be a positive integer"):
        AnalyticRK4Provider(model, threads=0)
    with pytest.raises(ValueError, match="X has shape"):
        provider.jacobians(X[:-1], U)
    bad = X.copy()
    bad[3, 2] = np.nan
    with pytest.raises(ValueError, match=r"X is not finite, first at X\[3, 2\]"):
        provider.jacobians(bad, U)
