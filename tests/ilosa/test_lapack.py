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


def _to_round_off(actual, desired):
    np.testing.assert_allclose(actual, desired, rtol=1e-11, atol=1e-13 * np.abs(desired).max())


@pytest.mark.parametrize("n", [1, 9, 300, 1100])
@pytest.mark.parametrize("extra", [0, 37])
def test_leading_block_matches_scipy_bit_for_bit(n, extra, rng):
    """On a (n, n) buffer these are scipy's own calls: the same bits. In a larger buffer (lda = n + extra)
    the bits are the kernel's business (Sandybridge's differ with lda, Haswell's do not), so there the
    results are held to round-off, and to repeat themselves bit for bit for the same buffer."""
    K = kernel_matrix(n, rng)
    L = cholesky(K, lower=True, check_finite=False)
    same = np.testing.assert_array_equal if not extra else _to_round_off

    def factor():
        buf = np.full((n + extra, n + extra), np.nan, order="F")  # whatever lies outside the lower block is not read
        buf[:n, :n] = np.tril(K) + np.triu(np.full((n, n), np.nan), 1)
        cholesky_inplace(buf, n)
        return buf

    buf = factor()
    np.testing.assert_array_equal(np.tril(factor()[:n, :n]), np.tril(buf[:n, :n]))
    same(np.tril(buf[:n, :n]), L)
    b = rng.normal(size=n)
    B = np.asfortranarray(rng.normal(size=(n, 5)))
    same(solve_lower(buf, n, solve_lower(buf, n, b.copy()), transpose=True),
         cho_solve((L, True), b, check_finite=False))
    same(solve_lower(buf, n, solve_lower(buf, n, B.copy(order="F")), transpose=True),
         cho_solve((L, True), B, check_finite=False))
    for trans in (False, True):
        same(solve_lower_trtrs(buf, n, b.copy(), transpose=trans),
             solve_triangular(L, b, lower=True, trans="T" if trans else "N", check_finite=False))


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
