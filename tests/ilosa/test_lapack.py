"""LAPACK on the leading block of a larger buffer: the same bits as scipy's wrappers on a contiguous copy."""

import numpy as np
import pytest
from scipy.linalg import cho_solve, cholesky, solve_triangular

from ilosa.errors import NumericalError
from ilosa.kernel import cross_covariance
from ilosa.lapack import cholesky_inplace, solve_lower, solve_lower_trtrs


def kernel_matrix(n, rng):
    X = rng.uniform(0, 0.5, size=(n, 3))
    K = cross_covariance(X, X, np.array([0.1, 0.12, 0.08]), 0.01)
    K[np.diag_indices(n)] += 2.5e-4
    return K


@pytest.mark.parametrize("n", [1, 9, 300, 1100])
@pytest.mark.parametrize("extra", [0, 37])
def test_leading_block_matches_scipy_bit_for_bit(n, extra, rng):
    K = kernel_matrix(n, rng)
    L = cholesky(K, lower=True, check_finite=False)
    buf = np.full((n + extra, n + extra), np.nan, order="F")  # whatever lies outside the lower block is not read
    buf[:n, :n] = np.tril(K) + np.triu(np.full((n, n), np.nan), 1)
    cholesky_inplace(buf, n)
    np.testing.assert_array_equal(np.tril(buf[:n, :n]), L)
    b = rng.normal(size=n)
    B = np.asfortranarray(rng.normal(size=(n, 5)))
    np.testing.assert_array_equal(solve_lower(buf, n, solve_lower(buf, n, b.copy()), transpose=True),
                                  cho_solve((L, True), b, check_finite=False))
    np.testing.assert_array_equal(solve_lower(buf, n, solve_lower(buf, n, B.copy(order="F")), transpose=True),
                                  cho_solve((L, True), B, check_finite=False))
    for trans in (False, True):
        np.testing.assert_array_equal(solve_lower_trtrs(buf, n, b.copy(), transpose=trans),
                                      solve_triangular(L, b, lower=True, trans="T" if trans else "N",
                                                       check_finite=False))


def test_refusals(rng):
    K = kernel_matrix(5, rng)
    K[2, 2] = -1.0
    buf = np.asfortranarray(K)
    with pytest.raises(NumericalError, match="leading minor 3"):
        cholesky_inplace(buf, 5)
    with pytest.raises(ValueError, match="Fortran"):
        cholesky_inplace(np.ascontiguousarray(np.eye(5) + np.tri(5)), 5)
    with pytest.raises(ValueError, match="right-hand side"):
        solve_lower(np.asfortranarray(np.eye(5)), 5, np.ones(4))
