"""A sparse ``L D L^T`` of the displacement system for repeated numeric refactorization:
the symbolic analysis (fill-reducing ordering, elimination tree, pattern of ``L``) once
in Python, the numeric factorization and the solves as compiled (numba) loops that a
SUNDIALS callback can call with no Python in between.

The numeric phase is the up-looking algorithm of T. A. Davis's LDL package (ACM TOMS
31(4), 2005; also "Direct Methods for Sparse Linear Systems", SIAM 2006, ch. 4): row
``k`` of ``L`` is the sparse triangular solve ``L[:k,:k] D l_k = A[:k, k]``, whose
non-zero pattern is the reach of ``A[:k, k]`` in the elimination tree.  No pivoting:
the displacement system is symmetric, and positive definite while the network is
stable.  A pivot ``d_k <= 0`` (or not finite) stops the factorization and is
reported, so a caller can fall back to a pivoting solver (a limit point: the matrix
is then indefinite, or singular).

The ordering is SuperLU's minimum degree on ``A + A^T`` (``MMD_AT_PLUS_A``, the one
:func:`kelvinnet.assembly.factor.superlu` uses), taken from one SuperLU factorization
of a diagonally dominant matrix with the displacement system's pattern: minimum degree
depends on the pattern only.
"""

from __future__ import annotations

import numba
import numpy as np
import scipy.sparse as sps
import scipy.sparse.linalg as spla

from ..cache import install

install()  # numba caches these under the user's cache directory (kelvinnet.cache)

__all__ = ["SparseLDLPattern", "ldl_numeric", "ldl_solve_strict", "ldl_symbolic"]


@numba.njit(cache=True)
def ldl_symbolic(n, Ap, Ai, parent, lnz, flag):
    """Elimination tree ``parent`` (-1 at a root) and the column counts ``lnz`` of the
    strictly lower ``L`` of the matrix whose upper triangle (diagonal included) is the
    CSC ``Ap, Ai``; ``flag`` is workspace of ``n``."""
    for k in range(n):
        parent[k] = -1
        flag[k] = k
        lnz[k] = 0
        for p in range(Ap[k], Ap[k + 1]):
            i = Ai[p]
            while i < k and flag[i] != k:  # walk up the tree from i to the root of row k
                if parent[i] == -1:
                    parent[i] = k
                lnz[i] += 1
                flag[i] = k
                i = parent[i]


@numba.njit(cache=True)
def ldl_numeric(n, Ap, Ai, Ax, Lp, parent, lnz, Li, Lx, D, Y, pattern, flag):
    """``A = L D L^T`` (``L`` unit lower, stored strictly lower in CSC ``Lp, Li, Lx``
    with sorted row indices; ``Lp`` from :func:`ldl_symbolic`'s counts), ``A`` given by
    its upper triangle ``Ap, Ai, Ax`` (CSC, diagonal included).  ``lnz``, ``Y``,
    ``pattern`` and ``flag`` are workspace of ``n``.  Returns 0, or ``k + 1`` for the
    first pivot ``D[k]`` that is not positive (``A`` is not positive definite)."""
    Y[:] = 0.0  # each row's scatter clears what it touched; this clears a caller's use
    for k in range(n):
        # Y = A[:k+1, k] scattered; the pattern of row k of L, in topological order.
        Y[k] = 0.0
        top = n
        flag[k] = k
        lnz[k] = 0
        for p in range(Ap[k], Ap[k + 1]):
            i = Ai[p]
            Y[i] += Ax[p]
            length = 0
            while flag[i] != k:
                pattern[length] = i
                length += 1
                flag[i] = k
                i = parent[i]
            while length > 0:
                top -= 1
                length -= 1
                pattern[top] = pattern[length]
        d = Y[k]
        Y[k] = 0.0
        for t in range(top, n):
            i = pattern[t]
            yi = Y[i]
            Y[i] = 0.0
            p2 = Lp[i] + lnz[i]
            for p in range(Lp[i], p2):
                Y[Li[p]] -= Lx[p] * yi
            lki = yi / D[i]
            d -= lki * yi
            Li[p2] = k
            Lx[p2] = lki
            lnz[i] += 1
        D[k] = d
        if not d > 0.0:  # also NaN
            return k + 1
    return 0


@numba.njit(cache=True)
def ldl_solve_strict(Lp, Li, Lx, D, perm, b, work, out):
    """``out = A^-1 b`` from ``A[perm][:, perm] = L D L^T`` (``L`` strictly lower CSC,
    :func:`ldl_numeric`): forward by columns, backward by dot products with the same
    columns (``L^T``).  ``out`` may be ``b``."""
    n = b.shape[0]
    for i in range(n):
        work[i] = b[perm[i]]
    for j in range(n):
        yj = work[j]
        for p in range(Lp[j], Lp[j + 1]):
            work[Li[p]] -= Lx[p] * yj
    for j in range(n - 1, -1, -1):
        s = work[j] / D[j]
        for p in range(Lp[j], Lp[j + 1]):
            s -= Lx[p] * work[Li[p]]
        work[j] = s
    for i in range(n):
        out[perm[i]] = work[i]


def _minimum_degree(indices: np.ndarray, indptr: np.ndarray, n: int) -> np.ndarray:
    """SuperLU's minimum-degree column order on ``A + A^T`` for this pattern."""
    ones = sps.csc_matrix((np.full(len(indices), -1.0), indices, indptr), shape=(n, n))
    pattern = (abs(ones) + abs(ones.T)).tocsc()
    pattern.data[:] = -1.0
    degree = np.asarray(abs(pattern).sum(axis=0)).ravel()
    A = (pattern + sps.diags(degree + 1.0)).tocsc()  # diagonally dominant: no pivoting
    lu = spla.splu(A, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                   options={"SymmetricMode": True})
    # perm_c[i] is the position of unknown i; the order is its inverse
    return np.argsort(lu.perm_c).astype(np.int64)


class SparseLDLPattern:
    """The symbolic analysis of ``P^T A P = L D L^T`` for one symmetric CSC pattern
    (``indices``, ``indptr`` of ``n x n``): the ordering, the permuted upper triangle's
    pattern, where each of the pattern's entries goes in it, the elimination tree and
    the pattern sizes of ``L``.  :meth:`factorize` runs the compiled numeric phase on
    one matrix of the pattern (the embedded driver calls that phase itself).

    Attributes
    ----------
    perm : ndarray of int64
        ``perm[k]``: the original unknown eliminated ``k``-th.
    Ap, Ai : ndarray of int64
        The CSC pattern of the upper triangle of ``A[perm][:, perm]``.
    upper, flat : ndarray of int64
        Data indices of the entries of the original pattern in the upper triangle of
        the permuted matrix (``upper``), and their positions in its data (``flat``).
    parent, Lp : ndarray of int64
        The elimination tree and the column pointers of the strictly lower ``L``.
    """

    kind = "compiled-ldlt"

    def __init__(self, indices: np.ndarray, indptr: np.ndarray, n: int) -> None:
        self.n = n
        rows = np.asarray(indices, dtype=np.int64)
        cols = np.repeat(np.arange(n, dtype=np.int64), np.diff(indptr))
        self.perm = _minimum_degree(indices, indptr, n)
        inv = np.empty(n, dtype=np.int64)
        inv[self.perm] = np.arange(n)
        pr, pc = inv[rows], inv[cols]
        self.upper = np.flatnonzero(pr <= pc).astype(np.int64)
        r, c = pr[self.upper], pc[self.upper]
        order = np.lexsort((r, c))  # by column, rows sorted within
        self.flat = np.empty(order.size, dtype=np.int64)
        self.flat[order] = np.arange(order.size)
        self.Ai = np.ascontiguousarray(r[order])
        self.Ap = np.searchsorted(c[order], np.arange(n + 1)).astype(np.int64)
        self.parent = np.empty(n, dtype=np.int64)
        lnz = np.empty(n, dtype=np.int64)
        ldl_symbolic(n, self.Ap, self.Ai, self.parent, lnz, np.empty(n, dtype=np.int64))
        self.Lp = np.zeros(n + 1, dtype=np.int64)
        np.cumsum(lnz, out=self.Lp[1:])

    @property
    def lnnz(self) -> int:
        """Non-zeros of the strictly lower ``L``."""
        return int(self.Lp[-1])

    @property
    def flops(self) -> float:
        """Floating-point operations of one numeric factorization (``sum c_j^2`` over the
        column counts ``c_j`` of ``L``, diagonal included)."""
        return float(np.sum((np.diff(self.Lp) + 1.0) ** 2))

    @property
    def memory(self) -> int:
        """Bytes one numeric factorization holds (``L``'s row indices and values, the
        pivots) with the arrays of this analysis that it reads (``Lp``, ``parent``,
        ``perm``, ``Ap``, ``Ai``)."""
        return 16 * self.lnnz + 8 * self.n + sum(
            a.nbytes for a in (self.Lp, self.parent, self.perm, self.Ap, self.Ai))

    def factorize(self, data: np.ndarray) -> "SparseLDL":
        """``L D L^T`` of the matrix with this pattern and CSC ``data``; raises
        :class:`NotPositiveDefinite` with the failing elimination step otherwise."""
        n = self.n
        Ax = np.empty(self.upper.size)
        Ax[self.flat] = data[self.upper]
        Li, Lx = np.empty(self.lnnz, dtype=np.int64), np.empty(self.lnnz)
        D = np.empty(n)
        info = ldl_numeric(n, self.Ap, self.Ai, Ax, self.Lp, self.parent,
                           np.empty(n, dtype=np.int64), Li, Lx, D, np.zeros(n),
                           np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64))
        if info:
            raise NotPositiveDefinite(info - 1)
        return SparseLDL(self, Li, Lx, D)


class NotPositiveDefinite(ArithmeticError):
    """A pivot of the ``L D L^T`` was not positive, at elimination step ``step``."""

    def __init__(self, step: int) -> None:
        super().__init__(f"pivot {step} of the L D L^T is not positive")
        self.step = step


class SparseLDL:
    """One numeric factorization from :meth:`SparseLDLPattern.factorize`."""

    kind = "compiled-ldlt"

    def __init__(self, pattern: SparseLDLPattern, Li: np.ndarray, Lx: np.ndarray,
                 D: np.ndarray) -> None:
        self.pattern, self.Li, self.Lx, self.D = pattern, Li, Lx, D

    def solve(self, b: np.ndarray) -> np.ndarray:
        b = np.ascontiguousarray(b, dtype=float)
        out = np.empty_like(b)
        ldl_solve_strict(self.pattern.Lp, self.Li, self.Lx, self.D, self.pattern.perm, b,
                         np.empty_like(b), out)
        return out
