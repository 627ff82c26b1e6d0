"""Tests of the generic DDP / iLQR solver, its box-QP and the problem interface."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm
from scipy.optimize import lsq_linear

from mybot.optimizers.backward_pass import backward_pass, expand
from mybot.optimizers.boxqp import boxqp
from mybot.optimizers.ddp import (
    DDPOptions,
    DDPStatus,
    IterationLog,
    curved_backward_pass,
    solve,
)
from mybot.optimizers.line_search import (
    SearchContext,
    Trial,
    closed_loop_rollout_of,
    interpolated_step,
    step_to_bounds,
    try_step,
)
from mybot.optimizers.problem import (
    ClosedLoopRollout,
    Derivatives,
    LinearQuadraticProblem,
    StateBounds,
    TrajectoryProblem,
    validate_trajectory,
)

# ---------------------------------------------------------------------------------------------
# Test problems
# ---------------------------------------------------------------------------------------------


def random_lq(seed: int, nx: int = 4, nu: int = 2, horizon: int = 20, **kwargs):
    rng = np.random.default_rng(seed)
    S = rng.standard_normal((nx, nx))
    A = expm(0.1 * (S - S.T)) + 0.05 * rng.standard_normal((nx, nx))
    B = rng.standard_normal((nx, nu))
    M = rng.standard_normal((nx, nx))
    Q = M @ M.T / nx + 0.1 * np.eye(nx)
    Mr = rng.standard_normal((nu, nu))
    R = Mr @ Mr.T / nu + 0.1 * np.eye(nu)
    problem = LinearQuadraticProblem(A, B, Q, R, 10 * Q, horizon, **kwargs)
    return problem, rng.standard_normal(nx), rng.standard_normal((horizon, nu))


def riccati(A, B, Q, R, QN, horizon, x0):
    """Finite-horizon LQR: gains K_i (u_i = K_i x_i), optimal controls and optimal cost."""
    P, gains = QN, []
    for _ in range(horizon):
        K = -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
        P = Q + A.T @ P @ (A + B @ K)
        P = 0.5 * (P + P.T)
        gains.append(K)
    gains = gains[::-1]
    x, U = x0, []
    for K in gains:
        U.append(K @ x)
        x = A @ x + B @ U[-1]
    return np.array(gains), np.array(U), 0.5 * x0 @ P @ x0


class FiniteDifferenceProblem:
    """Quadratic cost ``0.5 dx'Q dx + 0.5 u'R u`` (terminal ``0.5 dx'QN dx``, ``dx = x - goal``)
    with dynamics derivatives, first and second order, by central differences."""

    def __init__(self, Q, R, QN, goal, horizon):
        self.Q, self.R, self.QN, self.goal = Q, R, QN, goal
        self.state_dim, self.control_dim, self.horizon = len(Q), len(R), horizon

    def step(self, i, x, u):
        raise NotImplementedError

    def rollout(self, x0, U):
        X = [np.asarray(x0, dtype=float)]
        for i, u in enumerate(U):
            X.append(self.step(i, X[-1], u))
        return np.array(X)

    def cost(self, X, U):
        dX = X - self.goal
        return 0.5 * float(
            np.einsum("ni,ij,nj->", dX[:-1], self.Q, dX[:-1])
            + np.einsum("ni,ij,nj->", U, self.R, U)
            + dX[-1] @ self.QN @ dX[-1]
        )

    def _jacobian(self, i, z, h=1e-5):
        nx = self.state_dim
        columns = []
        for j in range(len(z)):
            e = np.zeros_like(z)
            e[j] = h
            plus, minus = z + e, z - e
            columns.append(
                (self.step(i, plus[:nx], plus[nx:]) - self.step(i, minus[:nx], minus[nx:]))
                / (2 * h)
            )
        return np.array(columns).T  # (nx, nz)

    def _second_derivatives(self, i, z, h=1e-4):
        slices = []
        for j in range(len(z)):
            e = np.zeros_like(z)
            e[j] = h
            slices.append((self._jacobian(i, z + e) - self._jacobian(i, z - e)) / (2 * h))
        T = np.stack(slices, axis=-1)  # T[out, a, b] = d^2 f_out / dz_a dz_b
        return 0.5 * (T + np.swapaxes(T, 1, 2))

    def derivatives(self, X, U, second_order):
        nx, n = self.state_dim, self.horizon
        Z = np.hstack([X[:-1], U])
        J = np.array([self._jacobian(i, Z[i]) for i in range(n)])
        lxx = np.repeat(self.Q[None], n + 1, axis=0)
        lxx[n] = self.QN
        d = Derivatives(
            fx=J[:, :, :nx],
            fu=J[:, :, nx:],
            lx=np.einsum("nij,nj->ni", lxx, X - self.goal),
            lu=U @ self.R,
            lxx=lxx,
            luu=np.repeat(self.R[None], n, axis=0),
            lux=np.zeros((n, self.control_dim, nx)),
        )
        if second_order:
            T = np.array([self._second_derivatives(i, Z[i]) for i in range(n)])
            d.fxx, d.fux, d.fuu = T[:, :, :nx, :nx], T[:, :, nx:, :nx], T[:, :, nx:, nx:]
        return d


class Pendulum(FiniteDifferenceProblem):
    """Damped pendulum swing-up, RK4 with dt = 0.05; state (angle, angular velocity)."""

    def __init__(self, horizon=50):
        super().__init__(
            Q=1e-3 * np.eye(2),
            R=1e-2 * np.eye(1),
            QN=100 * np.eye(2),
            goal=np.array([np.pi, 0]),
            horizon=horizon,
        )

    @staticmethod
    def _rate(x, u):
        return np.array([x[1], -9.81 * np.sin(x[0]) - 0.2 * x[1] + u[0]])

    def step(self, i, x, u):
        dt = 0.05
        k1 = self._rate(x, u)
        k2 = self._rate(x + 0.5 * dt * k1, u)
        k3 = self._rate(x + 0.5 * dt * k2, u)
        k4 = self._rate(x + dt * k3, u)
        return x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


class TwoStepProblem(FiniteDifferenceProblem):
    """Two nonlinear steps; the second ignores the control, so that the cost-to-go after step
    0 is known exactly and DDP's first update of ``u_0`` must be Newton's step."""

    def __init__(self):
        super().__init__(
            Q=0.1 * np.eye(2),
            R=0.3 * np.eye(1),
            QN=np.eye(2),
            goal=np.array([2.0, -1.5]),
            horizon=2,
        )

    def step(self, i, x, u):
        if i == 0:
            return np.array(
                [x[0] + 0.5 * u[0] + 0.3 * u[0] ** 2 + 0.4 * u[0] * x[1],
                 x[1] + np.sin(u[0]) + 0.1 * x[0] ** 2]
            )  # fmt: skip
        return np.array([np.sin(x[0]) + 0.5 * x[1] ** 2, x[1] + x[0] * x[1]])


class DoubleWellControl:
    """``x' = x + 0.1 u`` with the non-convex control cost ``w (u^4 / 4 - u^2 / 2)``: ``l_uu`` is
    negative at ``u = 0``."""

    state_dim, control_dim, horizon = 1, 1, 10

    def step(self, i, x, u):
        return x + 0.1 * u

    def rollout(self, x0, U):
        return x0 + np.concatenate([[0.0], 0.1 * np.cumsum(U[:, 0])])[:, None]

    def cost(self, X, U):
        u = U[:, 0]
        return float(0.5 * np.sum(X**2) + np.sum(0.25 * u**4 - 0.5 * u**2))

    def derivatives(self, X, U, second_order):
        n = self.horizon
        return Derivatives(
            fx=np.ones((n, 1, 1)),
            fu=np.full((n, 1, 1), 0.1),
            lx=X.copy(),
            lu=U**3 - U,
            lxx=np.ones((n + 1, 1, 1)),
            luu=(3 * U**2 - 1)[:, :, None],
            lux=np.zeros((n, 1, 1)),
        )


class NaNForLargeControls(LinearQuadraticProblem):
    """Integrator driven towards x = 10, whose dynamics return NaN for |u| > 1."""

    def __init__(self):
        super().__init__([[1.0]], [[0.1]], [[0.0]], [[1e-3]], [[100.0]], 20, x_ref=10.0)

    def step(self, i, x, u):
        return np.full(1, np.nan) if abs(u[0]) > 1 else super().step(i, x, u)


class StepCounter:
    """Delegates to ``problem`` and counts the ``step`` calls made by the solver."""

    def __init__(self, problem):
        self.problem, self.calls = problem, 0
        self.state_dim, self.control_dim = problem.state_dim, problem.control_dim
        self.horizon = problem.horizon

    def step(self, i, x, u):
        self.calls += 1
        return self.problem.step(i, x, u)

    def rollout(self, x0, U):
        return self.problem.rollout(x0, U)

    def cost(self, X, U):
        return self.problem.cost(X, U)

    def derivatives(self, X, U, second_order):
        return self.problem.derivatives(X, U, second_order)


def assert_consistent(problem, x0, result):
    """The returned trajectory is finite, feasible for the dynamics, and its cost is correct."""
    assert np.isfinite(result.X).all() and np.isfinite(result.U).all()
    np.testing.assert_allclose(result.X, problem.rollout(x0, result.U), rtol=1e-12, atol=1e-12)
    assert result.cost == pytest.approx(problem.cost(result.X, result.U), rel=1e-12)
    assert result.cost == result.cost_history[-1]


# ---------------------------------------------------------------------------------------------
# 1. LQ: one iteration is exact
# ---------------------------------------------------------------------------------------------


def test_problems_satisfy_protocol():
    for problem in (random_lq(0)[0], Pendulum(), DoubleWellControl()):
        assert isinstance(problem, TrajectoryProblem)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_lq_one_iteration_matches_riccati(seed):
    problem, x0, U0 = random_lq(seed)
    p = problem
    gains, U_star, cost_star = riccati(p.A, p.B, p.Q, p.R, p.QN, p.horizon, x0)
    result = solve(problem, x0, U0, DDPOptions(max_iterations=1))
    assert result.log[0].step == 1.0 and result.log[0].accepted
    np.testing.assert_allclose(result.U, U_star, rtol=1e-8, atol=1e-10)
    assert result.cost == pytest.approx(cost_star, rel=1e-8)
    np.testing.assert_allclose(result.K, gains, rtol=1e-8, atol=1e-10)
    # The quadratic model is exact: predicted and actual reductions agree.
    assert result.log[0].actual_reduction == pytest.approx(result.log[0].expected_reduction)
    # The next backward pass finds nothing left to do.
    converged = solve(problem, x0, U0)
    assert converged.converged and converged.iterations == 2
    np.testing.assert_allclose(converged.U, U_star, rtol=1e-8, atol=1e-10)


@pytest.mark.parametrize("seed", [0, 1])
def test_lq_value_function_is_the_riccati_cost_to_go(seed):
    """V_xx,i is the Riccati matrix P_i and V_x,i = P_i x_i + p_i the gradient of the affine
    Riccati recursion's cost-to-go 0.5 x' P_i x + p_i' x at the optimal states, computed
    independently (here with state and control references, so p_i is not zero)."""
    rng = np.random.default_rng(10 + seed)
    nx, nu, n = 4, 2, 20
    x_ref, u_ref = rng.standard_normal((n + 1, nx)), rng.standard_normal((n, nu))
    problem, x0, U0 = random_lq(seed, nx, nu, n, x_ref=x_ref, u_ref=u_ref)
    result = solve(problem, x0, U0)
    assert result.converged
    np.testing.assert_array_equal(result.expansion_X, result.X)
    A, B, Q, R = problem.A, problem.B, problem.Q, problem.R
    P, p = problem.QN, -problem.QN @ x_ref[n]
    for i in range(n, -1, -1):
        np.testing.assert_allclose(result.value_hessian[i], P, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(result.value_gradient[i], P @ result.X[i] + p, atol=1e-9)
        if i == 0:
            break
        # Stage i-1: minimize 0.5 dx'Q dx + 0.5 du'R du + V_i(A x + B u) over u.
        H = R + B.T @ P @ B
        G = np.linalg.solve(H, B.T @ P @ A)  # u = -G x - g
        g = np.linalg.solve(H, B.T @ p - R @ u_ref[i - 1])
        closed = A - B @ G
        P_new = Q + G.T @ R @ G + closed.T @ P @ closed
        p_new = -Q @ x_ref[i - 1] + G.T @ (R @ (g + u_ref[i - 1])) + closed.T @ (p - P @ B @ g)
        P, p = 0.5 * (P_new + P_new.T), p_new
    # V_x,0 is the gradient of the optimal cost J*(x0) (exact for LQ: J* is quadratic).
    h = 1e-4
    gradient = [
        (solve(problem, x0 + h * e, U0).cost - solve(problem, x0 - h * e, U0).cost) / (2 * h)
        for e in np.eye(nx)
    ]
    np.testing.assert_allclose(result.value_gradient[0], gradient, rtol=1e-6, atol=1e-8)


# ---------------------------------------------------------------------------------------------
# 2. Nonlinear problems: descent, and second-order terms in "ddp"
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("method", ["ilqr", "ddp"])
def test_pendulum_cost_decreases_monotonically(method):
    problem, x0 = Pendulum(), np.zeros(2)
    U0 = np.zeros((problem.horizon, 1))
    result = solve(problem, x0, U0, DDPOptions(method=method, max_iterations=200))
    history = np.array(result.cost_history)
    assert np.all(np.diff(history) <= 0)
    assert result.cost < 0.05 * history[0]
    assert result.converged, result.status
    assert abs(result.X[-1, 0] - np.pi) < 0.1
    assert_consistent(problem, x0, result)


def test_ddp_step_is_newton_step_and_ilqr_is_not():
    """With the second step control-free, the exact cost-to-go after step 0 is quadratic-
    expanded by the backward pass, so DDP's update of u_0 is the Newton step on
    J(x0, u0) = l_0 + l_1 + l_N, and K_0 = -J_uu^-1 J_ux. This needs f_uu at step 0 and f_xx
    at step 1; iLQR (Gauss-Newton) must differ."""
    problem = TwoStepProblem()
    x0, U0 = np.array([0.3, -0.2]), np.array([[0.4], [0.0]])

    def J(z):
        return problem.cost(problem.rollout(z[:2], [z[2:], [0.0]]), np.array([z[2:], [0.0]]))

    z, h = np.concatenate([x0, U0[0]]), 1e-4
    E = h * np.eye(3)
    grad = np.array([(J(z + e) - J(z - e)) / (2 * h) for e in E])
    hess = np.array(
        [[(J(z + a + b) - J(z + a - b) - J(z - a + b) + J(z - a - b)) / (4 * h * h) for b in E]
         for a in E]
    )  # fmt: skip
    assert hess[2, 2] > 0
    newton_u0 = U0[0, 0] - grad[2] / hess[2, 2]
    newton_K0 = -hess[2, :2] / hess[2, 2]

    options = {"fixed_step": 1.0, "max_iterations": 1}
    ddp = solve(problem, x0, U0, DDPOptions(method="ddp", **options))
    ilqr = solve(problem, x0, U0, DDPOptions(method="ilqr", **options))
    assert ddp.U[0, 0] == pytest.approx(newton_u0, rel=1e-5)
    np.testing.assert_allclose(ddp.K[0, 0], newton_K0, rtol=1e-5)
    assert ddp.U[1, 0] == ilqr.U[1, 0] == 0.0
    assert abs(ilqr.U[0, 0] - newton_u0) > 0.1 * abs(newton_u0 - U0[0, 0])


def test_compiled_backward_pass_matches_the_textbook_recursion():
    """The compiled sweep against Tassa 2012's recursion written out in numpy, on random
    derivatives with second-order dynamics terms and regularization."""
    rng = np.random.default_rng(3)
    nx, nu, n, reg = 4, 2, 6, 0.3

    def spd(size, count):
        A = rng.normal(size=(count, size, size))
        return A @ np.swapaxes(A, 1, 2) + size * np.eye(size)

    fxx = 0.01 * rng.normal(size=(n, nx, nx, nx))
    fux = 0.01 * rng.normal(size=(n, nx, nu, nx))
    fuu = 0.01 * rng.normal(size=(n, nx, nu, nu))
    d = Derivatives(
        fx=0.5 * rng.normal(size=(n, nx, nx)),
        fu=rng.normal(size=(n, nx, nu)),
        lx=rng.normal(size=(n + 1, nx)),
        lu=rng.normal(size=(n, nu)),
        lxx=spd(nx, n + 1),
        luu=spd(nu, n),
        lux=0.1 * rng.normal(size=(n, nu, nx)),
        fxx=0.5 * (fxx + np.swapaxes(fxx, 2, 3)),
        fux=fux,
        fuu=0.5 * (fuu + np.swapaxes(fuu, 2, 3)),
    )
    backward = backward_pass(expand(d, nx, nu, n, second_order=True), reg, None, None)
    k, K, dV1, dV2 = backward.k, backward.K, backward.dV1, backward.dV2

    Vx, Vxx = d.lx[n], d.lxx[n]
    np.testing.assert_array_equal(backward.Vx[n], Vx)
    np.testing.assert_array_equal(backward.Vxx[n], Vxx)
    expected_dV1 = expected_dV2 = 0.0
    for i in range(n - 1, -1, -1):
        fx, fu = d.fx[i], d.fu[i]
        Qx, Qu = d.lx[i] + fx.T @ Vx, d.lu[i] + fu.T @ Vx
        Qxx = d.lxx[i] + fx.T @ Vxx @ fx + np.einsum("a,aij->ij", Vx, d.fxx[i])
        Qux = d.lux[i] + fu.T @ Vxx @ fx + np.einsum("a,aij->ij", Vx, d.fux[i])
        Quu = d.luu[i] + fu.T @ Vxx @ fu + np.einsum("a,aij->ij", Vx, d.fuu[i])
        regularized = Quu + reg * np.eye(nu)
        ki, Ki = -np.linalg.solve(regularized, Qu), -np.linalg.solve(regularized, Qux)
        np.testing.assert_allclose(k[i], ki, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(K[i], Ki, rtol=1e-10, atol=1e-12)
        expected_dV1 += ki @ Qu
        expected_dV2 += 0.5 * ki @ Quu @ ki
        Vx = Qx + Ki.T @ Quu @ ki + Ki.T @ Qu + Qux.T @ ki
        Vxx = Qxx + Ki.T @ Quu @ Ki + Ki.T @ Qux + Qux.T @ Ki
        Vxx = 0.5 * (Vxx + Vxx.T)
        np.testing.assert_allclose(backward.Vx[i], Vx, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(backward.Vxx[i], Vxx, rtol=1e-10, atol=1e-12)
    assert dV1 == pytest.approx(expected_dV1, rel=1e-10)
    assert dV2 == pytest.approx(expected_dV2, rel=1e-10)


# ---------------------------------------------------------------------------------------------
# 3. Fixed step (the paper's eps of eq. 14)
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("method", ["ilqr", "ddp"])
def test_fixed_step_runs_exactly_max_iterations_without_line_search(method):
    problem = StepCounter(Pendulum(horizon=30))
    x0, U0 = np.zeros(2), np.zeros((30, 1))
    result = solve(problem, x0, U0, DDPOptions(method=method, max_iterations=10, fixed_step=0.7))
    assert result.status == "fixed_step" and not result.converged
    assert result.iterations == len(result.log) == 10
    assert all(entry.step == 0.7 and entry.accepted for entry in result.log)
    assert problem.calls == 10 * problem.horizon  # one forward pass per iteration
    assert_consistent(problem, x0, result)


def test_fixed_step_on_lq_moves_fraction_of_the_way():
    """For LQ, the closed-loop forward pass with step alpha lands at U0 + alpha (U* - U0)."""
    problem, x0, U0 = random_lq(3)
    p = problem
    _, U_star, _ = riccati(p.A, p.B, p.Q, p.R, p.QN, p.horizon, x0)
    result = solve(problem, x0, U0, DDPOptions(max_iterations=1, fixed_step=0.7))
    np.testing.assert_allclose(result.U, U0 + 0.7 * (U_star - U0), rtol=1e-8, atol=1e-10)
    # Its value function is the expansion around the trajectory before the step, U0's: for
    # LQ the exact cost-to-go, so the optimum's expansion moved there.
    np.testing.assert_array_equal(result.expansion_X, problem.rollout(x0, U0))
    optimum = solve(problem, x0, U0)
    shift = result.expansion_X - optimum.X
    np.testing.assert_allclose(result.value_hessian, optimum.value_hessian, rtol=1e-9)
    np.testing.assert_allclose(
        result.value_gradient,
        optimum.value_gradient + np.einsum("nij,nj->ni", optimum.value_hessian, shift),
        rtol=1e-8,
        atol=1e-9,
    )


# ---------------------------------------------------------------------------------------------
# 4. Control limits
# ---------------------------------------------------------------------------------------------


def random_box_qp(rng):
    n = int(rng.integers(1, 9))
    M = rng.standard_normal((n, n))
    H = M @ M.T + 0.1 * np.eye(n)
    g = 3 * rng.standard_normal(n)
    center, width = 0.5 * rng.standard_normal(n), rng.uniform(0.1, 2, n)
    lower, upper = center - width, center + width
    lower[rng.random(n) < 0.2] = -np.inf
    upper[rng.random(n) < 0.2] = np.inf
    return H, g, lower, upper


def box_qp_reference(H, g, lower, upper):
    """Solve the box QP as bounded least squares: 0.5 x'Hx + g'x = 0.5 |L'x + L^-1 g|^2 + c."""
    L = np.linalg.cholesky(H)
    return lsq_linear(L.T, -np.linalg.solve(L, g), bounds=(lower, upper), method="bvls").x


def test_boxqp_matches_scipy_on_random_problems():
    rng = np.random.default_rng(42)
    for _ in range(200):
        H, g, lower, upper = random_box_qp(rng)
        warm = rng.standard_normal(len(g)) if rng.random() < 0.5 else None
        x, code, chol_free, free = boxqp(H, g, lower, upper, warm)
        assert code >= 1
        assert np.all(lower <= x) and np.all(x <= upper)
        reference = box_qp_reference(H, g, lower, upper)

        def value(z, H=H, g=g):
            return z @ g + 0.5 * z @ H @ z

        assert value(x) == pytest.approx(value(reference), rel=1e-9, abs=1e-10)
        np.testing.assert_allclose(x, reference, atol=1e-6)
        np.testing.assert_allclose(chol_free @ chol_free.T, H[np.ix_(free, free)], atol=1e-12)
        # KKT: zero gradient on free variables, outward gradient on clamped ones.
        gradient = g + H @ x
        assert np.all(np.abs(gradient[free]) < 1e-6)
        assert np.all((x[~free] == lower[~free]) | (x[~free] == upper[~free]))


def test_boxqp_reports_indefinite_hessian():
    x, code, _, _ = boxqp(-np.eye(2), np.ones(2), -np.ones(2), np.ones(2))
    assert code == -1 and np.isfinite(x).all()


def test_box_limited_lq_matches_dense_qp():
    problem, x0, U0 = random_lq(4, horizon=30, x_ref=[1.0, -1.0, 0.5, 0.0])
    x0 = 3 * x0
    u_min, u_max = np.array([-0.4, -0.3]), np.array([0.4, 0.5])
    result = solve(problem, x0, U0, DDPOptions(u_min=u_min, u_max=u_max, tol_gradient=1e-10))
    assert result.converged, result.status
    controls = result.U
    assert np.all(controls >= u_min) and np.all(controls <= u_max)

    # Dense open-loop QP in U: X = Phi x0 + Gamma U (stacked), written independently.
    p, n, nx, nu = problem, problem.horizon, problem.state_dim, problem.control_dim
    Phi = np.zeros(((n + 1) * nx, nx))
    Gamma = np.zeros(((n + 1) * nx, n * nu))
    Phi[:nx] = np.eye(nx)
    for i in range(n):
        rows, prev = slice((i + 1) * nx, (i + 2) * nx), slice(i * nx, (i + 1) * nx)
        Phi[rows] = p.A @ Phi[prev]
        Gamma[rows] = p.A @ Gamma[prev]
        Gamma[rows, i * nu : (i + 1) * nu] = p.B
    Qbar = np.kron(np.eye(n + 1), p.Q)
    Qbar[-nx:, -nx:] = p.QN
    H = Gamma.T @ Qbar @ Gamma + np.kron(np.eye(n), p.R)
    g = Gamma.T @ Qbar @ (Phi @ x0 - p.x_ref.ravel())
    U_qp = box_qp_reference(H, g, np.tile(u_min, n), np.tile(u_max, n)).reshape(n, nu)
    at_bound = (U_qp == u_min) | (U_qp == u_max)
    assert 0 < at_bound.sum() < at_bound.size  # the limits are active, but not everywhere

    np.testing.assert_allclose(result.U, U_qp, atol=1e-7)
    assert result.cost == pytest.approx(problem.cost(problem.rollout(x0, U_qp), U_qp), rel=1e-9)
    # Feedback rows of clamped controls are zero (Tassa 2014).
    assert np.all(result.K[(controls == u_min) | (controls == u_max)] == 0)
    assert_consistent(problem, x0, result)


def test_initial_controls_are_clipped_into_the_box():
    problem, x0, U0 = random_lq(5)
    result = solve(problem, x0, 10 * U0, DDPOptions(u_min=-0.5, u_max=0.5, max_iterations=1))
    assert np.all(np.abs(result.U) <= 0.5)
    assert_consistent(problem, x0, result)


# ---------------------------------------------------------------------------------------------
# 5. Input validation
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("x0", "U0", "message"),
    [
        (np.zeros(3), np.zeros((20, 2)), r"x0 has shape \(3,\), expected \(4,\)"),
        (np.zeros(4), np.zeros((19, 2)), r"U has shape \(19, 2\), expected \(20, 2\)"),
        (np.zeros(4), np.zeros(40), r"U has shape \(40,\)"),
        (np.array([0, np.nan, 0, 0]), np.zeros((20, 2)), r"x0 contains 1 non-finite.*x0\[1\]"),
        (np.zeros(4), np.full((20, 2), np.inf), r"U contains 40 non-finite"),
        (np.zeros(4), [["a", "b"]] * 20, "U must be a real numeric array"),
    ],
)
def test_bad_trajectory_raises(x0, U0, message):
    problem = random_lq(0)[0]
    with pytest.raises(ValueError, match=message):
        solve(problem, x0, U0)
    with pytest.raises(ValueError, match=message):
        validate_trajectory(problem, x0, U0)


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"fixed_step": 1.5}, "fixed_step"),
        ({"fixed_step": 0.0}, "fixed_step"),
        ({"method": "newton"}, "method"),
        ({"max_iterations": 0}, "max_iterations"),
        ({"line_search_steps": ()}, "line_search_steps"),
        ({"line_search_steps": (1.0, 2.0)}, "line_search_steps"),
        ({"accept_ratio": 1.0}, "accept_ratio"),
        ({"overshoot_ratio": 1.5}, "overshoot_ratio"),
        ({"max_extrapolation": 0.5}, "max_extrapolation"),
        ({"reg_min": 1.0, "reg_max": 0.1}, "reg_min"),
        ({"reg_factor": 1.0}, "reg_factor"),
        ({"u_min": [1.0, 0.0], "u_max": [0.0, 1.0]}, "u_min must be <= u_max"),
        ({"u_max": [np.nan]}, "u_max"),
    ],
)
def test_bad_options_raise(options, message):
    with pytest.raises(ValueError, match=message):
        DDPOptions(**options)


def test_limits_of_wrong_size_and_bad_problems_raise():
    problem, x0, U0 = random_lq(0)
    with pytest.raises(ValueError, match=r"options.u_min has shape \(3,\), expected \(2,\)"):
        solve(problem, x0, U0, DDPOptions(u_min=[-1.0, -1.0, -1.0]))
    with pytest.raises(ValueError, match="initial rollout is not finite"):
        solve(NaNForLargeControls(), np.zeros(1), np.full((20, 1), 2.0))

    class WrongDerivatives(LinearQuadraticProblem):
        def derivatives(self, X, U, second_order):
            d = super().derivatives(X, U, second_order)
            d.fu = d.fu[:, :, :1]
            return d

    p = problem
    bad = WrongDerivatives(p.A, p.B, p.Q, p.R, p.QN, p.horizon)
    with pytest.raises(ValueError, match=r"Derivatives.fu has shape \(20, 4, 1\), expected"):
        solve(bad, x0, U0)


# ---------------------------------------------------------------------------------------------
# 6. Robustness: indefinite Q_uu, NaN dynamics
# ---------------------------------------------------------------------------------------------


def test_indefinite_control_hessian_is_regularized():
    problem, x0 = DoubleWellControl(), np.array([1.0])
    U0 = np.zeros((problem.horizon, 1))
    result = solve(problem, x0, U0)
    assert result.log[0].regularization > 0  # the first backward pass needed it
    assert result.converged, result.status
    assert result.cost < result.cost_history[0]
    assert np.all(np.abs(result.U) > 0.5)  # away from the concave maximum of the control cost
    assert_consistent(problem, x0, result)


def test_regularization_exceeded_returns_initial_trajectory():
    problem, x0 = DoubleWellControl(), np.array([1.0])
    U0 = np.zeros((problem.horizon, 1))
    result = solve(problem, x0, U0, DDPOptions(reg_max=1e-3, method="ddp"))
    assert result.status == "regularization_exceeded" and not result.converged
    assert result.iterations == 0
    np.testing.assert_array_equal(result.U, U0)
    assert not result.value_gradient.any() and not result.value_hessian.any()
    np.testing.assert_array_equal(result.expansion_X, result.X)
    assert_consistent(problem, x0, result)


def test_nan_dynamics_count_as_failed_trials():
    problem, x0 = NaNForLargeControls(), np.zeros(1)
    U0 = np.zeros((problem.horizon, 1))
    result = solve(problem, x0, U0, DDPOptions(max_iterations=30))
    assert result.status in set(DDPStatus)
    assert any(entry.actual_reduction == -np.inf for entry in result.log)
    assert np.all(np.abs(result.U) <= 1)
    assert result.cost < result.cost_history[0]
    assert_consistent(problem, x0, result)


# ---------------------------------------------------------------------------------------------
# 7. Problem capabilities: required protocol, optional closed-loop rollout
# ---------------------------------------------------------------------------------------------


class CountingLQ(LinearQuadraticProblem):
    """LQ problem counting its ``step`` calls (no closed-loop rollout of its own)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.steps = 0

    def step(self, i, x, u):
        self.steps += 1
        return super().step(i, x, u)


class RolloutLQ(CountingLQ):
    """The same problem with a closed-loop rollout of its own, counting its calls."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.rollouts = 0

    def closed_loop_rollout(self, X, feedforward, K, u_min, u_max):
        self.rollouts += 1
        X_new, U_new = np.empty_like(X), np.empty_like(feedforward)
        X_new[0] = X[0]
        for i in range(len(feedforward)):
            u = feedforward[i] + K[i] @ (X_new[i] - X[i])
            U_new[i] = u if u_min is None else np.clip(u, u_min, u_max)
            X_new[i + 1] = self.A @ X_new[i] + self.B @ U_new[i]
        return X_new, U_new


@pytest.mark.parametrize("limits", [{}, {"u_min": -0.3, "u_max": 0.3}])
def test_closed_loop_rollout_is_used_where_declared_and_step_otherwise(limits):
    """Without :class:`ClosedLoopRollout` the forward pass calls ``step`` N times per trial;
    with it, only ``closed_loop_rollout``; both reach the same solution."""
    p, x0, U0 = random_lq(7)
    args = (p.A, p.B, p.Q, p.R, p.QN, p.horizon)
    plain, compiled = CountingLQ(*args), RolloutLQ(*args)
    assert not isinstance(plain, ClosedLoopRollout) and isinstance(compiled, ClosedLoopRollout)
    options = DDPOptions(**limits)
    by_steps, by_rollout = solve(plain, x0, U0, options), solve(compiled, x0, U0, options)
    trials = sum(1 for entry in by_steps.log if entry.step > 0)  # line-search trials >= this
    # Both call step N times in the initial rollout (LinearQuadraticProblem.rollout's loop).
    assert plain.steps >= (1 + trials) * p.horizon and trials > 0
    assert compiled.steps == p.horizon and compiled.rollouts >= trials
    assert by_steps.status == by_rollout.status and by_steps.converged
    np.testing.assert_allclose(by_rollout.U, by_steps.U, rtol=1e-10, atol=1e-12)
    assert by_rollout.cost == pytest.approx(by_steps.cost, rel=1e-12)


def test_object_missing_a_required_member_is_rejected_by_name():
    class NoDerivatives:
        state_dim, control_dim, horizon = 1, 1, 3

        def step(self, i, x, u):
            return x + u

        def rollout(self, x0, U):
            return x0 + np.concatenate([[0.0], np.cumsum(U[:, 0])])[:, None]

        def cost(self, X, U):
            return float(np.sum(X**2))

    assert not isinstance(NoDerivatives(), TrajectoryProblem)
    with pytest.raises(TypeError, match="NoDerivatives is not a TrajectoryProblem: it lacks deriv"):
        solve(NoDerivatives(), np.zeros(1), np.zeros((3, 1)))


# ---------------------------------------------------------------------------------------------
# 8. Logging
# ---------------------------------------------------------------------------------------------


def test_callback_log_and_timings():
    problem, x0 = Pendulum(horizon=30), np.zeros(2)
    received = []
    result = solve(problem, x0, np.zeros((30, 1)), DDPOptions(callback=received.append))
    assert received == result.log and len(received) == result.iterations > 1
    assert all(isinstance(entry, IterationLog) for entry in received)
    assert [entry.iteration for entry in received] == list(range(result.iterations))
    accepted = [entry for entry in received if entry.accepted]
    assert result.cost_history[1:] == [entry.cost for entry in accepted]
    assert set(result.timings) == {"derivatives", "backward", "forward", "total"}
    assert all(t >= 0 for t in result.timings.values())
    parts = result.timings["derivatives"] + result.timings["backward"] + result.timings["forward"]
    assert parts <= result.timings["total"]
    assert result.timings["backward"] == pytest.approx(sum(e.time_backward for e in received))


def test_verbose_prints_one_line_per_iteration(capsys):
    problem, x0, U0 = random_lq(6)
    result = solve(problem, x0, U0, DDPOptions(verbose=True))
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].split()[:2] == ["iter", "cost"]
    assert len(lines) == 1 + result.iterations


# ---------------------------------------------------------------------------------------------
# The interpolated step of the line search
# ---------------------------------------------------------------------------------------------


class MisCurvedLQ(LinearQuadraticProblem):
    """An LQ problem whose derivatives report the exact gradients but every Hessian scaled by
    ``1 / factor``: the quadratic model is the true cost with the wrong curvature, as a
    Gauss-Newton model that misses (``factor`` > 1) or overstates (< 1) curvature."""

    def __init__(self, factor: float, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.factor = factor

    def derivatives(self, X, U, second_order):
        d = super().derivatives(X, U, second_order)
        return Derivatives(
            fx=d.fx, fu=d.fu, lx=d.lx, lu=d.lu, lxx=d.lxx / self.factor,
            luu=d.luu / self.factor, lux=d.lux,
        )  # fmt: skip


def mis_curved_lq(factor: float, seed: int = 0):
    problem, x0, U0 = random_lq(seed)
    p = MisCurvedLQ(factor, problem.A, problem.B, problem.Q, problem.R, problem.QN, 20)
    return p, x0, U0


@pytest.mark.parametrize("factor", [1.8, 1.5])
def test_interpolated_step_removes_the_overshoot_of_an_under_curved_model(factor):
    # The model's step is `factor` times the Newton step; along it the cost is an exact
    # quadratic, so the interpolant's minimizer 1 / factor is the optimum in one step.
    problem, x0, U0 = mis_curved_lq(factor)
    _, _, optimum = riccati(problem.A, problem.B, problem.Q, problem.R, problem.QN, 20, x0)
    result = solve(problem, x0, U0)
    assert result.converged, result.status
    assert result.log[0].step == pytest.approx(1.0 / factor, rel=1e-9)
    assert result.cost == pytest.approx(optimum, rel=1e-9)
    assert result.iterations <= 3
    # Without it, every full step is accepted (actual / expected = 2 - factor > 0.1) and
    # leaves the fraction factor - 1 of the error: linear convergence.
    plain = solve(problem, x0, U0, DDPOptions(overshoot_ratio=0.0))
    assert plain.converged and all(e.step == 1.0 for e in plain.log[:-1])
    assert plain.iterations > 3 * result.iterations
    assert plain.cost == pytest.approx(optimum, rel=1e-6)


def test_interpolated_step_is_not_tried_when_the_model_is_exact():
    problem, x0, U0 = mis_curved_lq(1.0)
    counted = StepCounter(problem)
    result = solve(counted, x0, U0)
    assert result.iterations == 2 and result.log[0].step == 1.0
    assert counted.calls == problem.horizon  # one trial: the interpolated step is not tried


def test_interpolated_step_is_the_minimizer_of_the_interpolating_quadratic():
    slope, curvature, alpha = -3.0, 2.5, 0.5
    phi = slope * alpha + curvature * alpha**2  # cost change at alpha
    trial = Trial(alpha, 0.0, -phi, None, None, 1.0 + phi)
    assert interpolated_step(slope, trial) == pytest.approx(-slope / (2 * curvature))
    concave = Trial(alpha, 0.0, -(slope * alpha - alpha**2), None, None, 0.0)
    assert interpolated_step(slope, concave) == np.inf


class ScaledPendulum(Pendulum):
    """:class:`Pendulum` with its cost (all weights) multiplied by ``scale``."""

    def __init__(self, scale: float) -> None:
        super().__init__()
        self.Q, self.R, self.QN = scale * self.Q, scale * self.R, scale * self.QN


def test_stopping_rule_is_invariant_to_the_cost_scale():
    # The expected-reduction test is relative to |J|, and the gradient test to the controls,
    # so multiplying the cost by a constant changes neither where the solver stops nor its
    # trajectory (an absolute 1e-9 (1 + |J|) stops a cost 1e-4 times smaller much earlier).
    x0, U0 = np.zeros(2), np.zeros((50, 1))
    options = DDPOptions(max_iterations=200)
    unit = solve(Pendulum(), x0, U0, options)
    small = solve(ScaledPendulum(1e-4), x0, U0, options)
    assert unit.status == "converged_expected_reduction", unit.status
    assert not any(e.regularization for e in unit.log)  # mu is absolute: the premise
    assert small.status == unit.status and small.iterations == unit.iterations
    np.testing.assert_allclose(small.U, unit.U, rtol=1e-6, atol=1e-9)
    assert small.cost == pytest.approx(1e-4 * unit.cost, rel=1e-9)


def first_regularization(result) -> float:
    return next(entry.regularization for entry in result.log if entry.regularization > 0)


def test_regularization_floor_is_the_control_cost_curvature():
    # Large steps make NaN trials, so mu leaves 0: with reg_min_relative = 1 its first non-zero
    # value is l_uu = R = 1e-3 (below it Q_uu + mu I would be Q_uu to 1e-5 relative), else
    # reg_min, from which the schedule needs many failed searches to reach l_uu's scale.
    problem, x0 = NaNForLargeControls(), np.zeros(1)
    U0 = np.zeros((problem.horizon, 1))
    scaled = solve(problem, x0, U0, DDPOptions(max_iterations=30, reg_min_relative=1.0))
    plain = solve(problem, x0, U0, DDPOptions(max_iterations=30, reg_min_relative=0.0))
    assert first_regularization(scaled) == pytest.approx(1e-3, rel=1e-12)
    assert first_regularization(plain) == pytest.approx(DDPOptions().reg_min, rel=1e-12)
    assert all(e.regularization == 0 or e.regularization >= 1e-3 for e in scaled.log)
    assert scaled.cost <= scaled.cost_history[0]


# ---------------------------------------------------------------------------------------------
# The step to a problem's soft state bounds
# ---------------------------------------------------------------------------------------------


def lq_search_context(bounds):
    """The first line search's context of a random LQ problem (linear dynamics: the trial of
    step alpha is exactly the nominal plus alpha times the linearized full step), tracking a
    reference of +-10 that takes the optimum outside the nominal's range."""
    problem, x0, U0 = random_lq(3, x_ref=np.array([10.0, -10.0, 10.0, -10.0]))
    X = problem.rollout(x0, U0)
    expansion = expand(problem.derivatives(X, U0, False), problem.state_dim, 2, 20, False)
    backward = backward_pass(expansion, 0.0, None, None)
    rollout = closed_loop_rollout_of(problem)
    cost = problem.cost(X, U0)
    context = SearchContext(problem, rollout, X, U0, cost, backward, None, None, expansion, bounds)
    return context, try_step(context, 1.0).X


def test_the_step_to_bounds_takes_the_deepest_state_exactly_to_the_depth():
    context, full = lq_search_context(None)
    X = context.X
    # Thresholds halfway between the nominal's and the full step's extreme, on each state and
    # side where the full step goes beyond the nominal's range: crossed by it, not by X.
    above = full.max(axis=0) - X.max(axis=0)
    below = X.min(axis=0) - full.min(axis=0)
    assert (above > 0).any() and (below > 0).any()
    upper = np.where(above > 0, X.max(axis=0) + 0.5 * above, np.inf)
    lower = np.where(below > 0, X.min(axis=0) - 0.5 * below, -np.inf)
    bounds = StateBounds(lower=lower, upper=upper, depth=1e-3)
    context, _ = lq_search_context(bounds)
    alpha = step_to_bounds(context)
    assert 0.0 < alpha < 1.0
    deepest = lambda a: bounds.penetration(try_step(context, a).X).max()  # noqa: E731
    assert deepest(alpha) == pytest.approx(bounds.depth, rel=1e-9)
    assert deepest(0.99 * alpha) < bounds.depth < deepest(1.01 * alpha)


def test_the_step_to_bounds_is_none_where_the_full_step_stays_inside():
    context, full = lq_search_context(None)
    wide = StateBounds(
        lower=np.minimum(context.X, full).min(axis=0) - 1.0,
        upper=np.maximum(context.X, full).max(axis=0) + 1.0,
        depth=1e-3,
    )
    assert step_to_bounds(lq_search_context(wide)[0]) is None
    assert step_to_bounds(lq_search_context(None)[0]) is None


# ---------------------------------------------------------------------------------------------
# The problem's residual curvature
# ---------------------------------------------------------------------------------------------


class CurvatureLQ(MisCurvedLQ):
    """:class:`MisCurvedLQ` with an under-stated ``l_xx`` only (``l_uu`` exact), which offers
    the missing state curvature, times ``offered``, as its residual curvature."""

    def __init__(self, factor: float, offered: float, *args, **kwargs) -> None:
        super().__init__(factor, *args, **kwargs)
        self.offered = offered

    def derivatives(self, X, U, second_order):
        d = LinearQuadraticProblem.derivatives(self, X, U, second_order)
        return Derivatives(
            fx=d.fx, fu=d.fu, lx=d.lx, lu=d.lu, lxx=d.lxx / self.factor, luu=d.luu, lux=d.lux
        )

    def residual_curvature(self, X, U):
        exact = LinearQuadraticProblem.derivatives(self, X, U, False).lxx
        return self.offered * (1.0 - 1.0 / self.factor) * exact


def curvature_lq(factor: float, offered: float):
    problem, x0, U0 = random_lq(0)
    p = CurvatureLQ(factor, offered, problem.A, problem.B, problem.Q, problem.R, problem.QN, 20)
    return p, x0, U0


def test_the_residual_curvature_makes_the_model_exact():
    problem, x0, U0 = curvature_lq(4.0, offered=1.0)
    _, _, optimum = riccati(problem.A, problem.B, problem.Q, problem.R, problem.QN, 20, x0)
    result = solve(problem, x0, U0, DDPOptions(residual_curvature=True))
    assert result.converged and result.iterations == 2  # one exact Newton step, then the test
    assert result.log[0].step == 1.0
    assert result.cost == pytest.approx(optimum, rel=1e-12)
    plain = solve(problem, x0, U0)  # off by default
    assert plain.converged and plain.iterations > 2
    assert plain.cost == pytest.approx(optimum, rel=1e-6)


def test_an_indefinite_residual_curvature_is_scaled_down_or_left_out():
    # Offered -40 times the missing curvature, l_xx + f S is indefinite for every fraction f
    # the solver tries: it falls back to Gauss-Newton, which converges as without it.
    problem, x0, U0 = curvature_lq(4.0, offered=-40.0)
    X = problem.rollout(x0, U0)
    expansion = expand(problem.derivatives(X, U0, False), 4, 2, 20, False)
    curvature = problem.residual_curvature(X, U0)
    options = DDPOptions()
    _, _, _, model = curved_backward_pass(
        expansion, curvature, U0, 0.0, 1.0, 0.0, None, None, options
    )
    assert model is expansion  # the Gauss-Newton expansion itself
    # Offered 1.5 times (over-stated), fraction 1 keeps it positive definite and is taken.
    problem, x0, U0 = curvature_lq(4.0, offered=1.5)
    curvature = problem.residual_curvature(X, U0)
    _, _, _, model = curved_backward_pass(
        expansion, curvature, U0, 0.0, 1.0, 0.0, None, None, options
    )
    np.testing.assert_array_equal(model.lxx, expansion.lxx + curvature)
    indefinite, x0, U0 = curvature_lq(4.0, offered=-40.0)
    plain = solve(indefinite, x0, U0)
    result = solve(indefinite, x0, U0, DDPOptions(residual_curvature=True))
    assert result.converged and result.iterations == plain.iterations
    assert result.cost == pytest.approx(plain.cost, rel=1e-12)
