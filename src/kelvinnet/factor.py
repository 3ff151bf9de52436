"""Factorizations of the displacement system (the tangent ``K_xx`` or the Schur
complement of the internal variables), which every solver solves at every step.

Both matrices are symmetric: every link contributes ``(sigma_e - S) d2e/dd2 +
sigma_e' (de/dd)(de/dd)^T`` and the Schur correction ``-beta sigma_e' (de/dd)(de/dd)^T``.
On narrow-banded networks (lattices up to a few hundred free displacements across)
a banded Cholesky in a reverse Cuthill-McKee order is the fastest exact solver: on
the 20 x 20 lattice (760 unknowns, half-bandwidth 39) the factorization
(:func:`kelvinnet.compiled.band_cholesky`) takes 0.5 ms against SuperLU's 1.2-2 ms,
and LAPACK's ``dpbtrs`` solve 17 us against SuperLU's 57-90 us.
On wide ones the band fills far beyond SuperLU's fill, so :class:`DisplacementFactorizer`
picks the band only when its storage is within :data:`BAND_FILL_LIMIT` times the
matrix's non-zeros, and SuperLU (minimum-degree ordering) otherwise.  A matrix
that is not positive definite (compression past a limit point) or not symmetric
to round-off goes to SuperLU too; ``kind`` on the result says which ran.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sps
import scipy.sparse.linalg as spla
from scipy.linalg import lapack
from scipy.sparse.csgraph import reverse_cuthill_mckee

from .compiled import band_cholesky

__all__ = ["DisplacementFactorizer", "BandedCholesky", "superlu", "BAND_FILL_LIMIT"]

#: band storage ``n (kd + 1)`` allowed, as a multiple of the matrix's non-zeros
BAND_FILL_LIMIT = 4.0


def superlu(K: sps.csc_matrix):
    """SuperLU of a displacement-system matrix.  Its pattern is symmetric (that of
    ``K_xx``), so a minimum-degree ordering on ``K + K^T`` gives less fill than the
    default COLAMD: measured on the 20 x 20 lattice (760 unknowns) 18 % fewer factors,
    15 % faster factorization and 20 % faster solves."""
    return _SuperLU(spla.splu(K, permc_spec="MMD_AT_PLUS_A"))


class _SuperLU:
    """scipy's SuperLU object with the ``kind`` label (it takes no attributes)."""

    kind = "superlu"

    def __init__(self, lu) -> None:
        self.lu = lu
        self.solve = lu.solve


class BandedCholesky:
    """``P K P^T = U^T U`` with ``U`` in band storage (``factor.T`` is LAPACK's upper band
    layout); :meth:`solve` takes a vector or a matrix of right-hand sides (rows are
    unknowns)."""

    kind = "banded-cholesky"

    def __init__(self, factor: np.ndarray, perm: np.ndarray) -> None:
        self._factor = factor.T  # Fortran-ordered for dpbtrs: no copy per solve
        self._perm = perm

    def solve(self, b: np.ndarray) -> np.ndarray:
        x, info = lapack.dpbtrs(self._factor, np.asarray(b, dtype=float)[self._perm], lower=0)
        if info != 0:
            raise RuntimeError(f"dpbtrs: illegal argument {-info}")
        out = np.empty_like(x)
        out[self._perm] = x
        return out


class DisplacementFactorizer:
    """Factorizes matrices with one fixed symmetric sparsity pattern (CSC ``indices``,
    ``indptr`` of ``n x n``); the ordering and the scatter into band storage are
    computed once here."""

    def __init__(self, indices: np.ndarray, indptr: np.ndarray, n: int) -> None:
        self.n = n
        self.indices, self.indptr = indices, indptr
        nnz = int(indptr[-1])
        cols = np.repeat(np.arange(n), np.diff(indptr))
        rows = np.asarray(indices, dtype=np.int64)
        self.band = False
        if n == 0 or nnz == 0:
            return
        # Data index of each entry's transpose, for the symmetry check.
        key = rows * n + cols
        by_key = np.argsort(key)
        pos = np.minimum(np.searchsorted(key[by_key], cols * n + rows), nnz - 1)
        self._transpose = by_key[pos]
        if not np.array_equal(key[self._transpose], cols * n + rows):
            return  # not a symmetric pattern
        pattern = sps.csr_matrix((np.ones(nnz), (rows, cols)), shape=(n, n))
        perm = reverse_cuthill_mckee(pattern, symmetric_mode=True).astype(np.int64)
        inv = np.empty(n, dtype=np.int64)
        inv[perm] = np.arange(n)
        pr, pc = inv[rows], inv[cols]
        self.kd = int(np.max(np.abs(pr - pc)))
        if n * (self.kd + 1) > BAND_FILL_LIMIT * nnz:
            return
        self.band = True
        self._perm = perm
        self._upper = np.flatnonzero(pr <= pc)
        self._flat = pc[self._upper] * (self.kd + 1) + self.kd + pr[self._upper] - pc[self._upper]

    def __call__(self, K: sps.csc_matrix):
        """An exact factorization of ``K`` (same pattern), with ``.solve`` and ``.kind``."""
        if self.band and self._same_pattern(K) and self._symmetric(K.data):
            B = np.zeros(self.n * (self.kd + 1))
            B[self._flat] = K.data[self._upper]
            B = B.reshape(self.n, self.kd + 1)
            if band_cholesky(B, self.kd) == 0:
                return BandedCholesky(B, self._perm)
            # info > 0: not positive definite; SuperLU factors it (or reports singular).
        return superlu(K)

    def _same_pattern(self, K) -> bool:
        if K.shape != (self.n, self.n):
            return False
        return (K.indptr is self.indptr and K.indices is self.indices) or (
            np.array_equal(K.indptr, self.indptr) and np.array_equal(K.indices, self.indices))

    def _symmetric(self, data: np.ndarray) -> bool:
        scale = float(np.max(np.abs(data))) if data.size else 0.0
        return bool(np.max(np.abs(data - data[self._transpose])) <= 1e-12 * scale) if scale else True
