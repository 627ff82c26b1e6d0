"""The compiled linear algebra against numpy, and its failure reports."""

import numpy as np
import pytest

from mybot_env.linalg import (
    cholesky_factor,
    cholesky_solve,
    determinant,
    dot,
    gaussian_solve,
    matmul,
    norm,
)


def spd(n: int, seed: int) -> np.ndarray:
    a = np.random.default_rng(seed).normal(size=(n, n))
    return a @ a.T + n * np.eye(n)


@pytest.mark.parametrize("shift", [0.0, 0.3])
def test_factor_and_solve_match_numpy(shift):
    matrix = spd(7, seed=1)
    factor = np.zeros((7, 7))
    assert cholesky_factor(matrix, shift, factor)
    shifted = matrix + shift * np.eye(7)
    np.testing.assert_allclose(np.tril(factor), np.linalg.cholesky(shifted), rtol=1e-13)
    rows = np.random.default_rng(2).normal(size=(3, 7))
    solved = rows.copy()
    cholesky_solve(factor, solved)
    np.testing.assert_allclose(solved, np.linalg.solve(shifted, rows.T).T, rtol=1e-12)


def test_solve_works_on_transposed_views():
    """A column-major right-hand side (a transposed view) is solved in place as well."""
    matrix, factor = spd(4, seed=3), np.zeros((4, 4))
    assert cholesky_factor(matrix, 0.0, factor)
    columns = np.random.default_rng(4).normal(size=(4, 5))
    expected = np.linalg.solve(matrix, columns)
    cholesky_solve(factor, columns.T)
    np.testing.assert_allclose(columns, expected, rtol=1e-12)


def test_factor_reports_an_indefinite_or_nan_matrix():
    indefinite = np.diag([1.0, -1e-9, 2.0])
    factor = np.zeros((3, 3))
    assert not cholesky_factor(indefinite, 0.0, factor)
    assert cholesky_factor(indefinite, 1e-6, factor)  # a large enough shift makes it definite
    assert not cholesky_factor(np.full((2, 2), np.nan), 1.0, np.zeros((2, 2)))


def test_determinant_and_gaussian_solve_match_numpy():
    matrix = np.random.default_rng(3).normal(size=(6, 6))
    assert determinant(matrix) == pytest.approx(np.linalg.det(matrix), rel=1e-12)
    right = np.random.default_rng(4).normal(size=(6, 2))
    solution = right.copy()
    assert gaussian_solve(matrix.copy(), solution)
    np.testing.assert_allclose(solution, np.linalg.solve(matrix, right), rtol=1e-10, atol=1e-12)


def test_gaussian_solve_reports_a_singular_matrix():
    singular = np.ones((3, 3))
    assert determinant(singular) == 0.0
    assert not gaussian_solve(singular.copy(), np.ones((3, 1)))


def test_products_match_numpy():
    rng = np.random.default_rng(5)
    left, right, vector = rng.normal(size=(6, 7)), rng.normal(size=(7, 3)), rng.normal(size=7)
    np.testing.assert_allclose(matmul(left, right), left @ right, rtol=1e-13, atol=1e-14)
    assert dot(vector, vector) == pytest.approx(vector @ vector, rel=1e-14)
    assert norm(vector) == pytest.approx(np.linalg.norm(vector), rel=1e-14)
