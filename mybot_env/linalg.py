"""Compiled dense linear algebra for small systems, in explicit loops with a fixed order of
operations: no BLAS or LAPACK, whose kernels (and so whose round-off) differ per CPU.

For a symmetric A (n, n) and a shift mu >= 0, :func:`cholesky_factor` writes the lower triangle L
of A + mu 1 = L L^T (L_jj = sqrt(A_jj + mu - sum_{k<j} L_jk^2),
L_ij = (A_ij - sum_{k<j} L_ik L_jk) / L_jj for i > j) and returns False, without raising, where
a pivot is not positive (A + mu 1 not positive definite, or not finite), so that a compiled
caller can react: raise the shift (a regularized Newton or DDP step), or report. The mass matrix
of eq. (6) is factored with mu = 0. :func:`cholesky_solve` then overwrites each row x of X by
(L L^T)^-1 x (forward, then backward substitution). Both read only the lower triangles of their
inputs and accept any array layout (views included).

:func:`minimum_norm_step` solves J_c x = e for the least-norm x on some columns c of a wide J
(J_c^T (J_c J_c^T + mu 1)^-1 e: eq. (3)'s damped step, and Gauss-Newton's for mu = 0).

For a general square A, :func:`determinant` and :func:`gaussian_solve` run Gaussian elimination
with partial pivoting (P A = L U; det A = sign(P) prod_i U_ii). :func:`matmul`, :func:`dot` and
:func:`norm` sum their products in index order.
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


@numba.njit(cache=True)
def minimum_norm_step(
    jacobian: np.ndarray, error: np.ndarray, shift: float, columns: np.ndarray, step: np.ndarray
) -> bool:
    """``step[columns]`` <- J_c^T (J_c J_c^T + ``shift`` 1)^-1 ``error``, J_c the ``columns`` of
    ``jacobian`` (m, n), with J_c J_c^T (its lower triangle) and J_c^T x summed in index order
    and the system solved by :func:`cholesky_factor` and :func:`cholesky_solve`; the other
    entries of ``step`` are not touched. Returns False, with ``step`` untouched, where
    J_c J_c^T + shift 1 is not positive definite."""
    rows = jacobian.shape[0]
    normal = np.empty((rows, rows))
    for i in range(rows):
        for j in range(i + 1):
            value = 0.0
            for k in columns:
                value += jacobian[i, k] * jacobian[j, k]
            normal[i, j] = value
    factor = np.zeros((rows, rows))
    if not cholesky_factor(normal, shift, factor):
        return False
    solution = np.empty((1, rows))
    solution[0] = error
    cholesky_solve(factor, solution)
    for k in columns:
        value = 0.0
        for i in range(rows):
            value += jacobian[i, k] * solution[0, i]
        step[k] = value
    return True


@numba.njit(cache=True)
def _eliminate(matrix: np.ndarray, right: np.ndarray) -> float:
    """Gaussian elimination with partial pivoting in place: the upper triangle of ``matrix``
    (n, n) <- U of P A = L U, ``right`` (n, m) <- L^-1 P ``right``; returns sign(P), or 0.0 at
    a pivot column that is zero (A singular), where both are left partly eliminated."""
    n, m = right.shape[0], right.shape[1]
    sign = 1.0
    for column in range(n):
        pivot = column
        for row in range(column + 1, n):
            if abs(matrix[row, column]) > abs(matrix[pivot, column]):
                pivot = row
        if matrix[pivot, column] == 0.0:
            return 0.0
        if pivot != column:
            sign = -sign
            for k in range(column, n):
                matrix[pivot, k], matrix[column, k] = matrix[column, k], matrix[pivot, k]
            for k in range(m):
                right[pivot, k], right[column, k] = right[column, k], right[pivot, k]
        for row in range(column + 1, n):
            factor = matrix[row, column] / matrix[column, column]
            for k in range(column + 1, n):
                matrix[row, k] -= factor * matrix[column, k]
            for k in range(m):
                right[row, k] -= factor * right[column, k]
    return sign


@numba.njit(cache=True)
def determinant(matrix: np.ndarray) -> float:
    """det ``matrix`` (n, n) by Gaussian elimination with partial pivoting (0.0 where a pivot
    column is zero); ``matrix`` is not modified."""
    work = matrix.copy()
    value = _eliminate(work, np.empty((matrix.shape[0], 0)))
    if value == 0.0:
        return 0.0
    for i in range(matrix.shape[0]):
        value *= work[i, i]
    return value


@numba.njit(cache=True)
def gaussian_solve(matrix: np.ndarray, right: np.ndarray) -> bool:
    """``right`` (n, m) <- ``matrix``^-1 ``right`` in place, by Gaussian elimination with
    partial pivoting and back substitution; False where ``matrix`` (n, n, not modified) is
    singular (a zero pivot column), where ``right`` is left partly eliminated."""
    work = matrix.copy()
    if _eliminate(work, right) == 0.0:
        return False
    n, m = right.shape[0], right.shape[1]
    for i in range(n - 1, -1, -1):
        for k in range(m):
            value = right[i, k]
            for j in range(i + 1, n):
                value -= work[i, j] * right[j, k]
            right[i, k] = value / work[i, i]
    return True


@numba.njit(cache=True)
def matmul(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """``left`` (n, k) @ ``right`` (k, m), entry (i, j) summed in the order of the inner index."""
    n, inner, m = left.shape[0], left.shape[1], right.shape[1]
    product = np.zeros((n, m))
    for i in range(n):
        for j in range(m):
            value = 0.0
            for k in range(inner):
                value += left[i, k] * right[k, j]
            product[i, j] = value
    return product


@numba.njit(cache=True)
def dot(left: np.ndarray, right: np.ndarray) -> float:
    """sum_i left_i right_i of two vectors of one length, summed in index order."""
    value = 0.0
    for i in range(left.shape[0]):
        value += left[i] * right[i]
    return value


@numba.njit(cache=True)
def norm(vector: np.ndarray) -> float:
    """The Euclidean norm sqrt(sum_i vector_i^2), summed in index order."""
    return np.sqrt(dot(vector, vector))
