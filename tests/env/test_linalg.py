"""The compiled Cholesky routines against numpy, and their failure report."""

import numpy as np
import pytest

from mybot_env.linalg import cholesky_factor, cholesky_solve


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
