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
On wide ones the band fills far beyond a sparse factor's fill, so
:class:`DisplacementFactorizer` takes the band only where its storage is within
:data:`BAND_FILL_LIMIT` times the matrix's non-zeros, and there only where a cost model
says it is cheaper (:meth:`DisplacementFactorizer.band_or_sparse`: the band's ``n kd^2``
flops against the supernodal sparse Cholesky's, which its symbolic analysis counts);
elsewhere the supernodal sparse Cholesky of :mod:`kelvinnet.assembly.sparse_ldl`
(nested dissection on the node positions).  The fill limit also bounds the band's
memory: on ``lattice(500, 500)`` the band would take 3.7 GiB.  A matrix that is not
positive definite (compression past a limit point) or not symmetric to round-off goes
to SuperLU (with ``ldlt=True`` first its symmetric ``L D L^T``); ``kind`` on the result
says which ran, and the solvers report the choice and its reason in
``stats.extra["factorization_choice"]``.
"""

from __future__ import annotations

import ctypes
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np

from .. import native
from .csr import ascending_within, scipy_sparse
from .ordering import reverse_cuthill_mckee

if TYPE_CHECKING:
    import scipy.sparse as sps

    from .sparse_ldl import SparseLDLPattern

__all__ = ["DisplacementFactorizer", "BandedCholesky", "SparseLDLT", "superlu", "sparse_ldlt",
           "BAND_FILL_LIMIT", "SingularMatrix", "weakest_motion", "MECHANISM_RATIO",
           "BAND_ONLY_FLOPS", "BAND_RATE", "SUPERNODAL_RATE", "band_bytes", "ldl_bytes"]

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
    import scipy.sparse.linalg as spla  # here: the banded path never needs it (import time)

    sps = scipy_sparse()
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


#: A band Cholesky of at most this many flops (``n kd^2``: about 10 ms) is taken without
#: the sparse symbolic analysis, which would cost about as much as it could save.
BAND_ONLY_FLOPS = 1e7
#: Flops per second of the compiled band Cholesky and of the supernodal sparse one on
#: one core, as measured on 2-D lattices from 10 x 10 to 100 x 100 (BENCHMARKS.md):
#: the cost model of :meth:`DisplacementFactorizer.band_or_sparse`.
BAND_RATE, SUPERNODAL_RATE = 0.7e9, 3.0e9


def _compiled_band_cholesky():
    from .compiled import band_cholesky  # here: its module imports numba (import time)
    return band_cholesky


#: :func:`kelvinnet.assembly.compiled.band_cholesky` from its shared library when one is
#: cached (:mod:`kelvinnet.native`), so that a process with its code cached needs no numba.
band_cholesky = native.kernel("band_cholesky", (), "f8[:,:] i8", "i8", _compiled_band_cholesky)


def _compiled_band_solve():
    from .compiled import band_solve
    return band_solve


#: One right-hand side by LAPACK's dpbtrs, called from compiled code: the Krylov paths
#: call it once per preconditioner application, where a ctypes call costs 2-3 times
#: scipy's own wrapper.
band_solve = native.kernel("band_solve", (), "i8 f8[:,:] i8[:] i4[:] u1[:] f8[:] f8[:] f8[:]",
                           "i8", _compiled_band_solve)
_UPLO = np.frombuffer(b"U", dtype=np.uint8).copy()


def superlu(K: sps.csc_matrix):
    """SuperLU of a displacement-system matrix.  Its pattern is symmetric (that of
    ``K_xx``), so a minimum-degree ordering on ``K + K^T`` gives less fill than the
    default COLAMD, and so a faster factorization and faster solves (figures for the
    20 x 20 lattice in docs/developer.md)."""
    import scipy.sparse.linalg as spla  # here: the banded path never needs it (import time)

    return _SuperLU(spla.splu(K, permc_spec="MMD_AT_PLUS_A"))


def sparse_ldlt(K: sps.csc_matrix) -> "SparseLDLT | None":
    """``P^T K P = L D L^T`` by SuperLU in symmetric mode with diagonal pivots (same
    ordering as :func:`superlu`), or ``None`` if a pivot is not positive (``K`` is not
    positive definite) or SuperLU pivoted off the diagonal after all."""
    import scipy.sparse.linalg as spla  # here: the banded path never needs it (import time)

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


_UPPER = ctypes.c_char_p(b"U")


@lru_cache(maxsize=1)
def _dpbtrs_address() -> int:
    return native.lapack_address("dpbtrs")


@lru_cache(maxsize=1)
def _dpbtrs():
    """LAPACK's ``dpbtrs`` (:func:`kelvinnet.native.lapack_address`) as a ctypes function."""
    return ctypes.CFUNCTYPE(None, *([ctypes.c_void_p] * 9))(_dpbtrs_address())


class BandedCholesky:
    """``P K P^T = U^T U`` with ``U`` in band storage (``factor.T`` is LAPACK's upper band
    layout); :meth:`solve` takes a vector or a matrix of right-hand sides (rows are
    unknowns)."""

    kind = "banded-cholesky"

    def __init__(self, factor: np.ndarray, perm: np.ndarray) -> None:
        self._band = np.ascontiguousarray(factor)
        self._factor = self._band.T  # Fortran-ordered for dpbtrs: no copy per solve
        self._perm = np.ascontiguousarray(perm, dtype=np.int64)
        self._x = np.empty(self._perm.size)  # the one-vector solve's scratch
        # dpbtrs' integers (n, kd, nrhs = 1, ldab, ldb, info) for the one-vector solve,
        # made once: it runs once per preconditioner application on the Krylov paths
        self._ints = self._integers(1)

    def _integers(self, nrhs: int) -> np.ndarray:
        kd1, n = self._factor.shape
        return np.array([n, kd1 - 1, nrhs, kd1, n, 0], dtype=np.int32)

    def solve(self, b: np.ndarray) -> np.ndarray:
        # LAPACK's dpbtrs by address (every argument by reference), the routine the
        # compiled callbacks call too: no scipy.linalg to import for it
        b = np.asarray(b, dtype=float)
        if b.ndim == 1:
            out = np.empty(b.size)
            info = band_solve(_dpbtrs_address(), self._band, self._perm, self._ints, _UPLO,
                              np.ascontiguousarray(b), self._x, out)
            if info != 0:
                raise RuntimeError(f"dpbtrs: illegal argument {-int(info)}")
            return out
        x = np.asfortranarray(b[self._perm])
        ints = self._integers(x.shape[1])
        at = ints.ctypes.data
        _dpbtrs()(_UPPER, at, at + 4, at + 8, self._factor.ctypes.data, at + 12,
                  x.ctypes.data, at + 16, at + 20)
        if ints[5] != 0:
            raise RuntimeError(f"dpbtrs: illegal argument {-int(ints[5])}")
        out = np.empty_like(x, order="C")
        out[self._perm] = x
        return out


def band_bytes(n: int, kd: int) -> int:
    """Bytes of a banded Cholesky of order ``n`` and half-bandwidth ``kd``: the band and
    its permutation."""
    return 8 * n * (kd + 1) + 8 * n


def _sparse_ldl():
    # here: the banded path never needs the sparse Cholesky, whose module imports numba
    from . import sparse_ldl
    return sparse_ldl


def ldl_bytes(pattern) -> int:
    """Bytes one numeric factorization of ``pattern`` holds with the arrays of the
    analysis it reads (:attr:`SparseLDLPattern.memory`)."""
    return int(pattern.memory)


class DisplacementFactorizer:
    """Factorizes matrices with one fixed symmetric sparsity pattern (CSC ``indices``,
    ``indptr`` of ``n x n``); the ordering and the scatter into band storage are
    computed once here.  ``coords`` (a position per unknown) lets the sparse Cholesky
    (:attr:`sparse_pattern`) order by nested dissection."""

    def __init__(self, indices: np.ndarray, indptr: np.ndarray, n: int,
                 coords: np.ndarray | None = None) -> None:
        self.n = n
        self.indices, self.indptr = indices, indptr
        self.coords = coords
        self.kd = None
        self._sparse_pattern = self._choice = None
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
        # A symmetric pattern's rows are its columns: with the rows sorted in each
        # column, its CSC arrays are its CSR arrays.
        if ascending_within(rows, indptr):
            perm = reverse_cuthill_mckee(rows, indptr, n)
        else:
            order = np.lexsort((rows, cols))
            perm = reverse_cuthill_mckee(rows[order], indptr, n)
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
    def sparse_pattern(self) -> SparseLDLPattern:
        """The symbolic analysis of the supernodal sparse Cholesky of this pattern
        (:class:`kelvinnet.assembly.sparse_ldl.SparseLDLPattern`), made on first use."""
        if self._sparse_pattern is None:
            self._sparse_pattern = _sparse_ldl().SparseLDLPattern(
                self.indices, self.indptr, self.n, coords=self.coords)
        return self._sparse_pattern

    def band_or_sparse(self) -> tuple[bool, str]:
        """Whether a symmetric positive definite matrix of this pattern, factorized again
        and again, is cheaper in band storage (``True``) than by the supernodal sparse
        Cholesky, and why: the band where its storage is allowed (:data:`BAND_FILL_LIMIT`)
        and either its flops ``n kd^2`` are below :data:`BAND_ONLY_FLOPS` or its time at
        :data:`BAND_RATE` is below the sparse one's (its flops from the symbolic
        analysis, at :data:`SUPERNODAL_RATE`)."""
        if not self.symmetric_pattern:
            return False, "the pattern is not symmetric"
        band_flops = float(self.n) * self.kd * self.kd
        if not self.band:
            return False, (f"band storage n (kd + 1) = {self.n * (self.kd + 1)} is over "
                           f"{BAND_FILL_LIMIT:g} times the non-zeros")
        if band_flops <= BAND_ONLY_FLOPS:
            return True, f"band Cholesky of {band_flops:.3g} flops (kd = {self.kd})"
        sparse = self.sparse_pattern
        tb, ts = band_flops / BAND_RATE, sparse.flops / SUPERNODAL_RATE
        if tb <= ts:
            return True, (f"band Cholesky estimated {tb * 1e3:.3g} ms against the sparse "
                          f"one's {ts * 1e3:.3g} ms")
        return False, (f"sparse Cholesky estimated {ts * 1e3:.3g} ms against the band's "
                       f"{tb * 1e3:.3g} ms (kd = {self.kd})")

    @property
    def sparse_cholesky(self) -> bool:
        """Whether symmetric positive definite matrices of this pattern go to the
        supernodal sparse Cholesky (:meth:`band_or_sparse`'s choice, made once): a
        factorization that costs many solves."""
        if not self.symmetric_pattern:
            return False
        if self._choice is None:
            self._choice = self.band_or_sparse()
        return not self._choice[0]

    def __call__(self, K: sps.csc_matrix, ldlt: bool = False):
        """An exact factorization of ``K`` (same pattern), with ``.solve`` and ``.kind``:
        a symmetric ``K`` by the banded or the supernodal sparse Cholesky, whichever
        :meth:`band_or_sparse` picks; where that finds ``K`` not positive definite, and
        for an unsymmetric ``K``, SuperLU (with ``ldlt``, first its symmetric
        ``L D L^T``: :func:`sparse_ldlt`)."""
        if not self._same_pattern(K):
            return self._unsymmetric(K)
        return self.factorize_data(K.data, ldlt)

    def factorize_data(self, data: np.ndarray, ldlt: bool = False):
        """:meth:`__call__` of the matrix of this pattern with CSC data ``data``: no
        scipy matrix is made unless SuperLU factorizes it."""
        symmetric = self.symmetric_pattern and self._symmetric(data)
        if symmetric and self._choice is None:
            self._choice = self.band_or_sparse()
        if symmetric and self._choice[0]:
            B = np.zeros(self.n * (self.kd + 1))
            B[self._flat] = data[self._upper]
            B = B.reshape(self.n, self.kd + 1)
            if band_cholesky(B, self.kd) == 0:
                return BandedCholesky(B, self._perm)
            # info > 0: not positive definite; SuperLU factors it (or reports singular).
        elif symmetric:
            try:
                return self.sparse_pattern.factorize(np.ascontiguousarray(data, dtype=float))
            except _sparse_ldl().NotPositiveDefinite:
                pass  # SuperLU factors it (or reports singular)
            if ldlt:
                try:
                    out = sparse_ldlt(self.matrix(data))
                except RuntimeError:  # singular without pivoting: SuperLU decides below
                    out = None
                if out is not None:
                    return out
        return self._unsymmetric(self.matrix(data))

    def _unsymmetric(self, K):
        """SuperLU's factorization of ``K``, or :class:`SingularMatrix`."""
        try:
            return superlu(K)
        except RuntimeError as exc:  # "Factor is exactly singular"
            ratio, motion = weakest_motion(K)
            raise SingularMatrix(str(exc), motion, ratio) from None

    def matrix(self, data: np.ndarray) -> sps.csc_matrix:
        """The scipy CSC matrix of this pattern with data ``data``."""
        return scipy_sparse().csc_matrix((data, self.indices, self.indptr), shape=(self.n, self.n))

    def _same_pattern(self, K) -> bool:
        if K.shape != (self.n, self.n):
            return False
        return (K.indptr is self.indptr and K.indices is self.indices) or (
            np.array_equal(K.indptr, self.indptr) and np.array_equal(K.indices, self.indices))

    def _symmetric(self, data: np.ndarray) -> bool:
        scale = float(np.max(np.abs(data))) if data.size else 0.0
        return bool(np.max(np.abs(data - data[self._transpose])) <= 1e-12 * scale) if scale else True
