"""Compiled Cholesky factorization and substitution for small dense symmetric systems.

For a symmetric A (n, n) and a shift mu >= 0, :func:`cholesky_factor` writes the lower triangle L
of A + mu 1 = L L^T (L_jj = sqrt(A_jj + mu - sum_{k<j} L_jk^2),
L_ij = (A_ij - sum_{k<j} L_ik L_jk) / L_jj for i > j) and returns False, without raising, where
a pivot is not positive (A + mu 1 not positive definite, or not finite), so that a compiled
caller can react: raise the shift (a regularized Newton or DDP step), or report. The mass matrix
of eq. (6) is factored with mu = 0. :func:`cholesky_solve` then overwrites each row x of X by
(L L^T)^-1 x (forward, then backward substitution). Both read only the lower triangles of their
inputs and accept any array layout (views included).
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True)
def cholesky_factor(matrix: np.ndarray, shift: float, factor: np.ndarray) -> bool:
    """Lower triangle of ``factor`` (n, n) <- L with L L^T = ``matrix`` + ``shift`` 1 (its
    lower triangle); True on success, False at the first non-positive (or NaN) pivot, where
    ``factor`` is left partly written. The strict upper triangle of ``factor`` is not touched."""
    n = matrix.shape[0]
    for i in range(n):
        for j in range(i + 1):
            value = matrix[i, j] + (shift if i == j else 0.0)
            for k in range(j):
                value -= factor[i, k] * factor[j, k]
            if i == j:
                if not value > 0.0:
                    return False
                factor[i, i] = np.sqrt(value)
            else:
                factor[i, j] = value / factor[j, j]
    return True


@numba.njit(cache=True)
def cholesky_solve(factor: np.ndarray, rows: np.ndarray) -> None:
    """Each row x of ``rows`` (m, n) <- (L L^T)^-1 x in place, L the lower triangle of
    ``factor`` from :func:`cholesky_factor`."""
    m, n = rows.shape
    for row in range(m):
        for i in range(n):
            value = rows[row, i]
            for k in range(i):
                value -= factor[i, k] * rows[row, k]
            rows[row, i] = value / factor[i, i]
        for i in range(n - 1, -1, -1):
            value = rows[row, i]
            for k in range(i + 1, n):
                value -= factor[k, i] * rows[row, k]
            rows[row, i] = value / factor[i, i]
