"""Factorizations of the displacement system (the tangent ``K_xx`` or the Schur
complement of the internal variables), which every solver solves at every step.

Both matrices are symmetric: every link contributes ``(sigma_e - S) d2e/dd2 +
sigma_e' (de/dd)(de/dd)^T`` and the Schur correction ``-beta sigma_e' (de/dd)(de/dd)^T``.
On narrow-banded networks (lattices up to a few hundred free displacements across)
a banded Cholesky in a reverse Cuthill-McKee order is the fastest exact solver: a
band of a few dozen is dense, contiguous work with no index lookups and no pivoting,
so both the factorization (:func:`kelvinnet.assembly.compiled.band_cholesky`) and
LAPACK's ``dpbtrs`` solve beat SuperLU's sparse LU on it (timings in
docs/developer.md, "Performance notes").
On wide ones the band fills far beyond SuperLU's fill, so :class:`DisplacementFactorizer`
takes the band at once when its storage is within :data:`BAND_FILL_LIMIT` times the
matrix's non-zeros, and SuperLU (minimum-degree ordering) otherwise.  A matrix
that is not positive definite (compression past a limit point) or not symmetric
to round-off goes to SuperLU too; ``kind`` on the result says which ran.

The constant tangent of affine links, factorized once per solve and applied at every
Newton iteration, may ask for more (``ldlt=True``): a factorization without pivoting
that holds one triangular factor, chosen between the band and the compiled sparse
``L D L^T`` of :mod:`kelvinnet.assembly.sparse_ldl` by the memory each takes
(:meth:`DisplacementFactorizer.choose`: the band's ``n (kd + 1)`` numbers against
the sparse factor's size, which its symbolic analysis knows before any numeric
work).  Both solves stream their factor twice and are bound by its size, so the
smaller one is also the faster to apply.  A pivot that is not positive sends the
matrix to SuperLU.  On ``lattice(500, 500)`` the band would take 3.7 GiB and the sparse
factor 0.7 GiB; SuperLU's own symmetric factorization, used here before, held ``L`` and
``U`` in its own storage and again as the extracted ``L`` (BENCHMARKS.md).
The choice and its reason are :attr:`DisplacementFactorizer.reason`, which the solvers
report in ``stats.extra["factorization_choice"]``.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sps
import scipy.sparse.linalg as spla
from scipy.linalg import lapack
from scipy.sparse.csgraph import reverse_cuthill_mckee

from .compiled import band_cholesky

__all__ = ["DisplacementFactorizer", "BandedCholesky", "SparseLDLT", "superlu", "sparse_ldlt",
           "BAND_FILL_LIMIT", "SingularMatrix", "weakest_motion", "MECHANISM_RATIO",
           "band_bytes", "ldl_bytes"]

#: ``|K v| / (max|K| |v|)`` below which the weakest motion ``v`` counts as a mechanism:
#: far below the ``1/n^2`` of the softest well-posed networks (a chain of 10^4 links),
#: far above the round-off of a singular matrix.
MECHANISM_RATIO = 1e-10


class SingularMatrix(RuntimeError):
    """SuperLU found the displacement system exactly singular; ``motion`` is the
    weakest motion of the matrix (:func:`weakest_motion`), for the solver's message."""

    def __init__(self, message: str, motion: np.ndarray, ratio: float) -> None:
        super().__init__(message)
        self.motion, self.ratio = motion, ratio


def weakest_motion(K: sps.spmatrix, iterations: int = 3) -> tuple[float, np.ndarray]:
    """``(ratio, v)``: the motion ``v`` (max-norm 1) that ``K`` resists least, by inverse
    iteration on ``K + delta I`` (``delta = 1e-9 max|K|`` keeps a singular ``K``
    factorizable), and ``ratio = |K v| / max|K|``: about round-off for a mechanism,
    ``lambda_min / lambda_max`` otherwise."""
    K = sps.csc_matrix(K)
    n = K.shape[0]
    scale = float(abs(K).max()) if K.nnz else 0.0
    if n == 0 or scale == 0.0:
        return 0.0, np.ones(n)
    shifted = (K + 1e-9 * scale * sps.identity(n, format="csc")).tocsc()
    try:
        lu = spla.splu(shifted, permc_spec="MMD_AT_PLUS_A")
    except RuntimeError:  # -delta is an eigenvalue: the motion is as weak as delta
        return 1e-9, np.ones(n)
    v = np.random.default_rng(0).standard_normal(n)
    for _ in range(iterations):
        v = lu.solve(v)
        v /= np.max(np.abs(v))
    return float(np.max(np.abs(K @ v)) / scale), v


#: band storage ``n (kd + 1)`` allowed, as a multiple of the matrix's non-zeros
BAND_FILL_LIMIT = 4.0


def superlu(K: sps.csc_matrix):
    """SuperLU of a displacement-system matrix.  Its pattern is symmetric (that of
    ``K_xx``), so a minimum-degree ordering on ``K + K^T`` gives less fill than the
    default COLAMD, and so a faster factorization and faster solves (figures for the
    20 x 20 lattice in docs/developer.md)."""
    return _SuperLU(spla.splu(K, permc_spec="MMD_AT_PLUS_A"))


def sparse_ldlt(K: sps.csc_matrix) -> "SparseLDLT | None":
    """``P^T K P = L D L^T`` by SuperLU in symmetric mode with diagonal pivots (same
    ordering as :func:`superlu`), or ``None`` if a pivot is not positive (``K`` is not
    positive definite) or SuperLU pivoted off the diagonal after all."""
    lu = spla.splu(K, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                   options={"SymmetricMode": True})
    if not np.array_equal(lu.perm_r, lu.perm_c):
        return None
    U = lu.U
    U.sort_indices()
    d = U.data[U.indptr[1:] - 1]  # the diagonal closes each column of U
    if not (np.array_equal(U.indices[U.indptr[1:] - 1], np.arange(K.shape[0]))
            and np.all(d > 0.0)):
        return None
    L = lu.L
    L.sort_indices()
    if not np.array_equal(L.indices[L.indptr[:-1]], np.arange(K.shape[0])):
        return None  # no stored unit diagonal to skip: not the layout the solves assume
    return SparseLDLT(lu, L, d)


class SparseLDLT:
    """``P^T K P = L D L^T`` (``L`` unit lower, CSC with sorted indices and its diagonal
    first in each column; ``d`` the pivots; ``perm`` SuperLU's ``perm_c``), from a
    factorization without pivoting of a positive definite ``K``.  :meth:`solve` is
    SuperLU's own; the embedded IDA driver applies ``L`` and ``d`` itself."""

    kind = "sparse-ldlt"

    def __init__(self, lu, L: sps.csc_matrix, d: np.ndarray) -> None:
        self.lu, self.L, self.d, self.perm = lu, L, d, lu.perm_c
        self.solve = lu.solve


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


def band_bytes(n: int, kd: int) -> int:
    """Bytes of a banded Cholesky of order ``n`` and half-bandwidth ``kd``: the band and
    its permutation."""
    return 8 * n * (kd + 1) + 8 * n


def ldl_bytes(pattern) -> int:
    """Bytes one numeric factorization of ``pattern`` holds with the arrays of the
    analysis it reads (:attr:`SparseLDLPattern.memory`)."""
    return int(pattern.memory)


class DisplacementFactorizer:
    """Factorizes matrices with one fixed symmetric sparsity pattern (CSC ``indices``,
    ``indptr`` of ``n x n``); the ordering and the scatter into band storage are
    computed once here, the sparse ``L D L^T``'s symbolic analysis on first use
    (:attr:`ldl_pattern`).

    Attributes
    ----------
    band : bool
        The band is within :data:`BAND_FILL_LIMIT` times the non-zeros: taken without
        looking further.
    reason : str or None
        Which factorization :meth:`choose` took for a symmetric positive definite
        matrix, and why (``None`` before it was asked).
    """

    def __init__(self, indices: np.ndarray, indptr: np.ndarray, n: int) -> None:
        self.n = n
        self.indices, self.indptr = indices, indptr
        self.reason = None
        self._choice = None
        nnz = int(indptr[-1])
        self.nnz = nnz
        cols = np.repeat(np.arange(n, dtype=np.int32 if n < 2**31 else np.int64),
                         np.diff(indptr))
        rows = np.asarray(indices)
        self.band = self.symmetric_pattern = False
        if n == 0 or nnz == 0:
            return
        # Data index of each entry's transpose, for the symmetry check.
        key = rows.astype(np.int64) * n + cols
        by_key = np.argsort(key)
        tkey = cols.astype(np.int64) * n + rows
        pos = np.minimum(np.searchsorted(key[by_key], tkey), nnz - 1)
        self._transpose = by_key[pos]
        del by_key, pos
        if not np.array_equal(key[self._transpose], tkey):
            return  # not a symmetric pattern
        del key, tkey
        if nnz < 2**31:
            self._transpose = self._transpose.astype(np.int32)
        self.symmetric_pattern = True
        pattern = sps.csr_matrix((np.ones(nnz, dtype=np.int8), (rows, cols)), shape=(n, n))
        perm = reverse_cuthill_mckee(pattern, symmetric_mode=True).astype(np.int64)
        del pattern
        inv = np.empty(n, dtype=np.int64)
        inv[perm] = np.arange(n)
        self.kd = int(np.max(np.abs(inv[rows] - inv[cols])))
        self._perm = perm
        if n * (self.kd + 1) > BAND_FILL_LIMIT * nnz:
            return
        self.band = True
        self._band_scatter()

    def _band_scatter(self) -> None:
        """Where each upper entry of the pattern goes in band storage (RCM order)."""
        rows = np.asarray(self.indices, dtype=np.int64)
        cols = np.repeat(np.arange(self.n, dtype=np.int64), np.diff(self.indptr))
        inv = np.empty(self.n, dtype=np.int64)
        inv[self._perm] = np.arange(self.n)
        pr, pc = inv[rows], inv[cols]
        self._upper = np.flatnonzero(pr <= pc)
        self._flat = pc[self._upper] * (self.kd + 1) + self.kd + pr[self._upper] - pc[self._upper]

    @property
    def ldl_pattern(self):
        """The symbolic analysis of the sparse ``L D L^T`` of this pattern, once
        (:class:`kelvinnet.assembly.sparse_ldl.SparseLDLPattern`; imported here, where
        it is first needed)."""
        from .sparse_ldl import SparseLDLPattern
        if getattr(self, "_ldl_pattern", None) is None:
            self._ldl_pattern = SparseLDLPattern(self.indices, self.indptr, self.n)
        return self._ldl_pattern

    def choose(self) -> str:
        """``"band"`` or ``"sparse"``: the factorization without pivoting of a symmetric
        positive definite matrix of this pattern, by the memory each holds: the band
        where it is within :data:`BAND_FILL_LIMIT` times the non-zeros (no further
        analysis), else the smaller of the band and the sparse ``L D L^T`` (whose
        symbolic analysis knows its size).  Sets :attr:`reason`."""
        if self._choice is not None:
            return self._choice
        if not self.symmetric_pattern:
            raise ValueError("choose: the pattern is not symmetric")
        band = band_bytes(self.n, self.kd)
        if self.band:
            self._choice = "band"
            self.reason = (f"banded Cholesky: its storage n (kd + 1) = {self.n} x "
                           f"{self.kd + 1} is within {BAND_FILL_LIMIT:g}x the matrix's "
                           f"{self.nnz} non-zeros")
            return self._choice
        p = self.ldl_pattern
        sparse = ldl_bytes(p)
        flops = getattr(p, "flops", None)
        cost = "" if flops is None else f", {flops:.3g} flops against the band's {self.n * self.kd**2:.3g}"
        what = (f"the band {band / 2**20:.4g} MiB (n {self.n} x (kd + 1) {self.kd + 1}), the "
                f"sparse L D L^T {sparse / 2**20:.4g} MiB ({p.lnnz} entries of L{cost})")
        if band <= sparse:
            self._choice = "band"
            self._band_scatter()
            self.reason = f"banded Cholesky, the smaller: {what}"
        else:
            self._choice = "sparse"
            self.reason = f"compiled sparse L D L^T, the smaller: {what}"
        return self._choice

    def __call__(self, K: sps.csc_matrix, ldlt: bool = False):
        """An exact factorization of ``K`` (same pattern), with ``.solve`` and ``.kind``;
        ``ldlt``: the factorization without pivoting that :meth:`choose` picks (band or
        compiled sparse ``L D L^T``), else the band only where :attr:`band`; SuperLU
        where neither applies or ``K`` is not positive definite."""
        symmetric = ((self.band or ldlt) and self.symmetric_pattern and self._same_pattern(K)
                     and self._symmetric(K.data))
        if symmetric and self.choose() == "band":
            B = np.zeros(self.n * (self.kd + 1))
            B[self._flat] = K.data[self._upper]
            B = B.reshape(self.n, self.kd + 1)
            if band_cholesky(B, self.kd) == 0:
                return BandedCholesky(B, self._perm)
            # info > 0: not positive definite; SuperLU factors it (or reports singular).
        elif symmetric and ldlt:
            from .sparse_ldl import NotPositiveDefinite
            try:
                return self.ldl_pattern.factorize(K.data)
            except NotPositiveDefinite:  # SuperLU pivots, or reports singular, below
                pass
        try:
            return superlu(K)
        except RuntimeError as exc:  # "Factor is exactly singular"
            ratio, motion = weakest_motion(K)
            raise SingularMatrix(str(exc), motion, ratio) from None

    def _same_pattern(self, K) -> bool:
        if K.shape != (self.n, self.n):
            return False
        return (K.indptr is self.indptr and K.indices is self.indices) or (
            np.array_equal(K.indptr, self.indptr) and np.array_equal(K.indices, self.indices))

    def _symmetric(self, data: np.ndarray) -> bool:
        scale = float(np.max(np.abs(data))) if data.size else 0.0
        return bool(np.max(np.abs(data - data[self._transpose])) <= 1e-12 * scale) if scale else True
