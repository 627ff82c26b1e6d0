"""Minimum-jerk joint paths through via points: the paper's eq. (4) generalized.

Eq. (4) is the quintic that minimizes the jerk integral int_0^T |qddd|^2 dt between rest
postures q0 and qN. Through via postures q_1..q_V at times 0 < t_1 < ... < t_V < T (positions
prescribed, velocities and accelerations free, rest at both ends) the minimizer over all
smooth paths is Flash & Hogan's via-point solution, a quintic on each segment [t_k, t_k+1]
(the Euler-Lagrange equation q^(6) = 0 holds between the knots), joined with continuous
velocity, acceleration, jerk and snap. We compute it as piecewise quintics whose via
velocities and accelerations minimize the total jerk:

* a quintic on a segment of length h is fixed by its end values b = [p0, v0, a0, p1, v1, a1],
  and its jerk integral is the quadratic form b' H(h) b (H from the monomials' Gram matrix);
* summed over the segments, the total jerk is a quadratic form in the knot values, and
  minimizing it over the free ones (v_k, a_k at each via point) is one symmetric positive
  definite linear system of 2 V unknowns, shared by all joints (one right-hand side each).

This form was chosen over Flash & Hogan's closed form because it is a small, explicit linear
system for any number of via points, its continuity of velocity and acceleration holds by
construction (shared knot values), and with no via points it reduces to eq. (4) itself.
Jerk and snap continuity, which the closed form states, follow from the optimality of the
free knot values (stationarity of the total jerk in v_k and a_k).

The linear algebra (A^-1, the products, the Cholesky solve of the system, the evaluation of
the quintics) runs in compiled loops with a fixed order of operations (:mod:`mybot_env.linalg`),
not through BLAS or LAPACK, whose kernels differ per CPU: a path, and so whether the via-point
sampling keeps it inside the joint ranges, is the same bit for bit with every BLAS kernel.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from mybot_env.linalg import cholesky_factor, cholesky_solve, gaussian_solve, matmul

_POWERS = np.arange(6)


def _boundary_matrix(h: float) -> np.ndarray:
    """A (6, 6) with A c = [p(0), v(0), a(0), p(h), v(h), a(h)] for p(t) = sum_j c_j t^j."""
    matrix = np.zeros((6, 6))
    for row, t in ((0, 0.0), (3, h)):
        for order in range(3):
            for j in range(order, 6):
                factor = np.prod(np.arange(j - order + 1, j + 1))  # j! / (j - order)!
                matrix[row + order, j] = factor * t ** (j - order)
    return matrix


def _jerk_form(h: float) -> tuple[np.ndarray, np.ndarray]:
    """H (6, 6) with int_0^h pddd^2 dt = b' H b over end values b, and A^-1 (b -> c).

    Raises
    ------
    ValueError
        If A is singular in floating point (a segment too short, h^5 underflowing).
    """
    inverse = np.eye(6)
    if not gaussian_solve(_boundary_matrix(h), inverse):
        raise ValueError(f"a segment of {h} s is too short for a quintic; space the knot times")
    gram = np.zeros((6, 6))
    d = _POWERS * (_POWERS - 1) * (_POWERS - 2)  # d^3/dt^3 t^j = d_j t^(j-3)
    for i in range(3, 6):
        for j in range(3, 6):
            gram[i, j] = d[i] * d[j] * h ** (i + j - 5) / (i + j - 5)
    return matmul(matmul(inverse.T, gram), inverse), inverse


@dataclass(frozen=True)
class PiecewiseQuintic:
    """The path: knot ``times`` (S+1,) in s and ``coefficients`` (S, 6, nv), segment s being
    q(t) = sum_j c_sj (t - t_s)^j on [t_s, t_s+1]."""

    times: np.ndarray
    coefficients: np.ndarray

    def evaluate(self, t: np.ndarray, segment: np.ndarray) -> tuple[np.ndarray, ...]:
        """Positions, velocities, accelerations (len(t), nv) at times ``t`` on ``segment``
        (an index per time: the knot where two segments meet belongs to either)."""
        tau = np.asarray(t, dtype=float) - self.times[segment]
        return _evaluate(tau, self.coefficients[segment])


@numba.njit(cache=True)
def _evaluate(
    tau: np.ndarray, coefficients: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Positions, velocities and accelerations (len(tau), nv) of the quintics
    sum_j c_j tau^j with ``coefficients`` (len(tau), 6, nv), each by Horner's rule."""
    count, _, nv = coefficients.shape
    position = np.empty((count, nv))
    velocity = np.empty((count, nv))
    acceleration = np.empty((count, nv))
    for i in range(count):
        t = tau[i]
        for joint in range(nv):
            c = coefficients[i, :, joint]
            p, v, a = c[5], 5.0 * c[5], 20.0 * c[5]
            for j in range(4, -1, -1):
                p = p * t + c[j]
            for j in range(4, 0, -1):
                v = v * t + j * c[j]
            for j in range(4, 1, -1):
                a = a * t + j * (j - 1) * c[j]
            position[i, joint], velocity[i, joint], acceleration[i, joint] = p, v, a
    return position, velocity, acceleration


def minimum_jerk_via_path(knot_positions: np.ndarray, knot_times: np.ndarray) -> PiecewiseQuintic:
    """The minimum-jerk path through ``knot_positions`` (V+2, nv) at ``knot_times`` (V+2,):
    the start, the V via postures and the target, at rest at both ends (see the module
    docstring).

    Raises
    ------
    ValueError
        Unless the times increase strictly and there is one posture per time, or where a
        segment is too short for its quintic or the system of the free knot values is not
        positive definite in floating point.
    """
    positions = np.asarray(knot_positions, dtype=float)
    times = np.asarray(knot_times, dtype=float)
    if positions.ndim != 2 or len(positions) != len(times) or len(times) < 2:
        raise ValueError(
            f"need one posture per knot time (at least start and target), got "
            f"{positions.shape} postures for {times.shape} times"
        )
    if not np.all(np.diff(times) > 0):
        raise ValueError(f"knot times must increase strictly, got {times.tolist()}")
    knots, nv = positions.shape
    # Knot values z = [p_k, v_k, a_k] for k = 0..V+1, flattened knot-major (3 (V+2),).
    forms = [_jerk_form(h) for h in np.diff(times)]
    total = np.zeros((3 * knots, 3 * knots))
    for s, (form, _) in enumerate(forms):
        total[3 * s : 3 * s + 6, 3 * s : 3 * s + 6] += form
    values = np.zeros((3 * knots, nv))
    values[0::3] = positions
    free = np.array([3 * k + o for k in range(1, knots - 1) for o in (1, 2)], dtype=int)
    if len(free):
        fixed = np.setdiff1d(np.arange(3 * knots), free)
        factor = np.zeros((len(free), len(free)))
        if not cholesky_factor(total[np.ix_(free, free)], 0.0, factor):
            raise ValueError(
                f"the system of the free knot values is not positive definite in floating point "
                f"(knot times {times.tolist()}); space the knot times"
            )
        right = -matmul(total[np.ix_(free, fixed)], values[fixed])  # (2 V, nv)
        cholesky_solve(factor, right.T)  # one row per joint
        values[free] = right
    coefficients = np.stack(
        [matmul(inverse, values[3 * s : 3 * s + 6]) for s, (_, inverse) in enumerate(forms)]
    )
    return PiecewiseQuintic(times=times, coefficients=coefficients)
