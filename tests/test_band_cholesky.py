"""The compiled band Cholesky (four rows at a time) against numpy's dense Cholesky, and
bit for bit against the row-at-a-time order, here in plain Python."""

import numpy as np
import pytest

from kelvinnet.assembly.compiled import band_cholesky


def _spd_band(n, kd, rng):
    A = np.zeros((n, n))
    for o in range(1, min(kd, n - 1) + 1):
        v = rng.standard_normal(n - o)
        A[np.arange(n - o) + o, np.arange(n - o)] = v
    A = A + A.T
    A += np.diag(np.abs(A).sum(axis=1) + rng.random(n) + 0.5)  # diagonally dominant
    return A


def _rows(A, kd):
    n = A.shape[0]
    B = np.zeros((n, kd + 1))
    for j in range(n):
        for i in range(max(0, j - kd), j + 1):
            B[j, kd + i - j] = A[i, j]
    return B


def _upper(B, kd):
    n = B.shape[0]
    U = np.zeros((n, n))
    for j in range(n):
        for i in range(max(0, j - kd), j + 1):
            U[i, j] = B[j, kd + i - j]
    return U


def _row_at_a_time(B, kd):
    """The factorization one row at a time, each entry's sum in ascending order."""
    n = B.shape[0]
    for j in range(n):
        i0 = max(0, j - kd)
        for i in range(i0, j + 1):
            s = B[j, kd + i - j]
            for p in range(max(i0, i - kd), i):
                s -= B[i, kd + p - i] * B[j, kd + p - j]
            if i < j:
                B[j, kd + i - j] = s / B[i, kd]
            elif s > 0.0:
                B[j, kd] = np.sqrt(s)
            else:
                return j + 1
    return 0


CASES = [(1, 0), (2, 1), (3, 5), (4, 0), (5, 3), (7, 2), (9, 3), (13, 4), (16, 5),
         (50, 7), (61, 41), (203, 41)]


@pytest.mark.parametrize("n, kd", CASES)
def test_band_cholesky_is_the_dense_cholesky(n, kd):
    rng = np.random.default_rng(n * 100 + kd)
    A = _spd_band(n, kd, rng)
    B = _rows(A, kd)
    assert band_cholesky(B, kd) == 0
    U = _upper(B, kd)
    np.testing.assert_allclose(U, np.linalg.cholesky(A).T, rtol=1e-12, atol=1e-12)
    ref = _rows(A, kd)
    assert _row_at_a_time(ref, kd) == 0
    np.testing.assert_array_equal(B, ref)


@pytest.mark.parametrize("n, kd, bad", [(9, 3, 0), (9, 3, 5), (16, 5, 6), (16, 5, 15),
                                        (50, 7, 33), (7, 2, 4)])
def test_band_cholesky_names_the_first_column_not_positive_definite(n, kd, bad):
    rng = np.random.default_rng(bad)
    A = _spd_band(n, kd, rng)
    A[bad, bad] = -1.0
    B = _rows(A, kd)
    expect = next(k for k in range(1, n + 1)
                  if np.linalg.eigvalsh(A[:k, :k]).min() <= 0.0)
    assert expect == bad + 1
    assert band_cholesky(B, kd) == expect
