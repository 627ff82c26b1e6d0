"""Projected-Newton solver for box-constrained quadratic programs.

Solves ``min_x 0.5 x' H x + g' x`` subject to ``lower <= x <= upper`` with the algorithm of
Tassa, Mansard and Todorov, "Control-limited differential dynamic programming", ICRA 2014
(Algorithm 1): at each iteration the variables that sit on a bound with the gradient pushing
outwards are clamped, a Newton step is taken in the free subspace, and an Armijo line search
along the projected path ``clip(x + a * search)`` accepts it. It is a port of Tassa's
``boxQP.m`` and keeps its result codes, see :data:`RESULT_MESSAGES`.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import cho_solve

RESULT_MESSAGES = {
    -1: "Hessian is not positive definite",
    0: "No descent direction found",
    1: "Maximum main iterations exceeded",
    2: "Maximum line-search iterations exceeded",
    4: "Improvement smaller than tolerance",
    5: "Gradient norm smaller than tolerance",
    6: "All dimensions are clamped",
}
"""Meaning of the ``result_code`` returned by :func:`boxqp`; codes >= 1 are successes."""


def boxqp(
    H: np.ndarray,
    g: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    x0: np.ndarray | None = None,
    *,
    max_iterations: int = 100,
    min_gradient: float = 1e-8,
    min_relative_improvement: float = 1e-8,
    step_decrease: float = 0.6,
    min_step: float = 1e-22,
    armijo: float = 0.1,
) -> tuple[np.ndarray, int, np.ndarray, np.ndarray]:
    """Minimize ``0.5 x' H x + g' x`` subject to ``lower <= x <= upper``.

    Parameters
    ----------
    H : ndarray, shape (n, n)
        Symmetric Hessian; it must be positive definite on the free subspace.
    g : ndarray, shape (n,)
        Gradient at ``x = 0``.
    lower, upper : ndarray, shape (n,)
        Bounds, ``lower <= upper``; infinite entries are allowed.
    x0 : ndarray, shape (n,), optional
        Warm start, clipped into the box. Default: the box midpoint where both bounds are
        finite, the finite bound where only one is, zero otherwise.
    max_iterations, min_gradient, min_relative_improvement, step_decrease, min_step, armijo
        Stopping and line-search parameters of Tassa's implementation.

    Returns
    -------
    x : ndarray, shape (n,)
        The solution (the last iterate if ``result_code < 1``).
    result_code : int
        See :data:`RESULT_MESSAGES`; ``result_code >= 1`` means success.
    H_free_cholesky : ndarray, shape (n_free, n_free)
        Lower-triangular ``L`` with ``L @ L.T == H[free][:, free]`` (for reusing the
        factorization, e.g. for the DDP feedback gains).
    free_mask : ndarray of bool, shape (n,)
        Variables that are not clamped at the solution.
    """
    H, g = np.asarray(H, dtype=float), np.asarray(g, dtype=float)
    lower, upper = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
    n = g.shape[0]
    if x0 is None:
        x = np.zeros(n)
        finite_lower, finite_upper = np.isfinite(lower), np.isfinite(upper)
        both = finite_lower & finite_upper
        x[both] = 0.5 * (lower[both] + upper[both])
        x[finite_lower & ~finite_upper] = lower[finite_lower & ~finite_upper]
        x[finite_upper & ~finite_lower] = upper[finite_upper & ~finite_lower]
    else:
        x = np.clip(np.asarray(x0, dtype=float), lower, upper)

    def value(z: np.ndarray) -> float:
        return float(z @ g + 0.5 * z @ H @ z)

    free = np.ones(n, dtype=bool)
    H_free_cholesky = np.zeros((0, 0))
    result = 1
    current = value(x)
    previous = np.inf
    for iteration in range(max_iterations):
        if iteration > 0 and previous - current < min_relative_improvement * abs(previous):
            result = 4
            break
        previous = current
        gradient = g + H @ x
        clamped = ((x == lower) & (gradient > 0)) | ((x == upper) & (gradient < 0))
        if clamped.all():
            free = ~clamped
            H_free_cholesky = np.zeros((0, 0))
            result = 6
            break
        if iteration == 0 or np.any(free != ~clamped):
            free = ~clamped
            try:
                H_free_cholesky = np.linalg.cholesky(H[np.ix_(free, free)])
            except np.linalg.LinAlgError:
                result = -1
                break
        if np.linalg.norm(gradient[free]) < min_gradient:
            result = 5
            break
        # Newton step on the free variables with the clamped ones held at their bounds.
        gradient_clamped = g + H[:, clamped] @ x[clamped]
        search = np.zeros(n)
        search[free] = (
            -cho_solve((H_free_cholesky, True), gradient_clamped[free], check_finite=False)
            - x[free]
        )
        slope = search @ gradient
        if slope >= 0:  # Not a descent direction: only round-off can cause this.
            result = 0
            break
        # Armijo line search along the projected path.
        step = 1.0
        candidate = np.clip(x + search, lower, upper)
        candidate_value = value(candidate)
        while (candidate_value - current) / (step * slope) < armijo:
            step *= step_decrease
            candidate = np.clip(x + step * search, lower, upper)
            candidate_value = value(candidate)
            if step < min_step:
                result = 2
                break
        x, current = candidate, candidate_value
        if result == 2:
            break
    return x, result, H_free_cholesky, free
