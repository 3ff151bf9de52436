"""Sparse matrices held as numpy arrays, with the few operations the banded path needs:
building from triplets, row selection, and products with vectors and matrices.

The banded path uses them so that a process with its compiled code cached imports no
``scipy.sparse``, whose import took as long as the rest of a small scene's first solve
(docs/developer.md, "The first solve and the compile technology").  The
formats are scipy's canonical ones (rows in order, columns sorted within each row,
no duplicates), so ``to_scipy`` shares the arrays, and the products add in scipy's
order, which gives the same bits (``tests/test_csr.py`` checks both against scipy).
A product with a vector takes about twice scipy's time (``np.bincount``: a compiled
loop was no faster through its call, and each compiled kernel costs a compile in an
empty cache's first solve); one with a matrix is a compiled loop
(:func:`kelvinnet.assembly.compiled.csr_matmat`), which needs no temporary of entries
x columns.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import native

__all__ = ["CSR", "CSC", "scipy_sparse", "ascending_within"]


def scipy_sparse():
    """``scipy.sparse``, imported where a scipy matrix is asked for: the banded path
    never asks (import time)."""
    import scipy.sparse
    return scipy.sparse


#: Matrices of up to this many entries keep the row (CSR) or column (CSC) of every entry
#: and their indices as ``intp`` for their products; larger ones, whose products are
#: rare (once per solve), make them for each product instead of holding 16 bytes per
#: entry.
KEEP_ENTRY_INDEX = 2**20


def _vector_product(A, out_index: np.ndarray, in_index: np.ndarray, x: np.ndarray,
                    n_out: int) -> np.ndarray:
    """``A @ x`` for a vector ``x``: entry ``e`` adds ``data[e] x[in_index[e]]`` to
    ``out[out_index[e]]``.  np.bincount adds its weights in their order into zeros, so
    each output entry is summed in storage order from zero, as scipy's ``csr_matvec``
    and ``csc_matvec`` do (the same bits).  One temporary of the entries' size."""
    w = x.take(in_index)
    w *= A.data
    # (np.bincount of no entries gives integers, whatever its weights)
    return np.bincount(out_index, weights=w, minlength=n_out).astype(float, copy=False)


def _build_matmat():
    from .compiled import csr_matmat  # here: its module imports numba (import time)
    return csr_matmat


#: :func:`kelvinnet.assembly.compiled.csr_matmat` by index type: with a matrix, the
#: weights of np.bincount would be a temporary of entries x columns, fresh memory at
#: every call, whose pages are slow to fault in (docs/developer.md, "Page faults")
_MATMAT = {np.dtype(t): native.kernel(f"csr_matmat_{t}", (),
                                      f"f8[:] {t}[:] {t}[:] f8[:,:] f8[:,:]", "none",
                                      _build_matmat) for t in ("i4", "i8")}


def _entry_index(A) -> tuple[np.ndarray, np.ndarray]:
    """``(pointer, indices)``: the row (CSR) or column (CSC) of every stored entry, and
    ``indices``, both as ``intp`` (what np.take and np.bincount would convert them to at
    every call); kept on ``A`` when small."""
    kept = A.__dict__.get("_entry_index")
    if kept is not None:
        return kept
    index = (np.repeat(np.arange(A.indptr.size - 1, dtype=np.intp), np.diff(A.indptr)),
             A.indices.astype(np.intp))
    if A.indices.size <= KEEP_ENTRY_INDEX:
        object.__setattr__(A, "_entry_index", index)  # a cache: A's value is unchanged
    return index


def ascending_within(indices: np.ndarray, indptr: np.ndarray) -> bool:
    """Whether ``indices`` strictly ascend within each segment ``indptr[k]:indptr[k + 1]``
    (each row of a CSR, each column of a CSC): sorted, and no index twice."""
    if indices.size < 2:
        return True
    rising = indices[1:] > indices[:-1]
    starts = indptr[1:-1]
    rising[starts[(starts > 0) & (starts < indices.size)] - 1] = True  # a segment's first
    return bool(rising.all())


@dataclass(frozen=True, eq=False)
class _Compressed:
    """``data``, ``indices`` and ``indptr`` of an ``shape[0] x shape[1]`` matrix,
    compressed along axis :attr:`_AXIS` (0: rows, CSR; 1: columns, CSC); checked on
    construction: ``float64`` data, ``int32`` or ``int64`` indices and pointers alike,
    one pointer per row (CSR) or column (CSC) and one."""

    data: np.ndarray
    indices: np.ndarray
    indptr: np.ndarray
    shape: tuple[int, int]

    _AXIS = 0
    _SCIPY = "csr_matrix"

    def __post_init__(self) -> None:
        index = self.indices.dtype
        if index not in (np.int32, np.int64) or self.indptr.dtype != index:
            raise ValueError(f"indices and indptr: both int32 or both int64, not "
                             f"{self.indices.dtype} and {self.indptr.dtype}")
        if self.data.dtype != np.float64:
            raise ValueError(f"data: float64, not {self.data.dtype}")
        n_pointers = self.shape[self._AXIS]
        if self.indptr.shape != (n_pointers + 1,):
            raise ValueError(f"indptr: {n_pointers + 1} pointers for shape {self.shape}, "
                             f"not {self.indptr.shape}")

    def to_scipy(self):
        """The same matrix as a scipy sparse matrix of this format (sharing the arrays)."""
        return getattr(scipy_sparse(), self._SCIPY)((self.data, self.indices, self.indptr),
                                                    shape=self.shape)


@dataclass(frozen=True, eq=False)
class CSR(_Compressed):
    """An ``shape[0] x shape[1]`` matrix in canonical CSR form: ``data``, ``indices``
    (sorted within each row, no duplicates) and ``indptr``."""

    @classmethod
    def from_triplets(cls, rows: np.ndarray, cols: np.ndarray, values: np.ndarray,
                      shape: tuple[int, int], index_dtype=np.int32) -> CSR:
        """The matrix with ``values[k]`` at ``(rows[k], cols[k])``.  The positions must
        be distinct: the callers' triplets are (a sum of duplicates would depend on
        their order, which scipy and this code need not share)."""
        n_rows, n_cols = shape
        rows, cols = np.asarray(rows), np.asarray(cols)
        # (the fewest temporaries of the triplets' size: lattice(500, 500) has 12 million)
        order = np.argsort(rows.astype(np.int64) * n_cols + cols)
        indices = cols[order].astype(index_dtype)
        indptr = np.zeros(n_rows + 1, dtype=index_dtype)
        np.cumsum(np.bincount(rows, minlength=n_rows), out=indptr[1:])
        # sorted within each row: a repeated position is a column not above its left
        # neighbour's in the same row
        if not ascending_within(indices, indptr):
            raise ValueError("CSR.from_triplets: repeated positions")
        return cls(np.asarray(values, dtype=float)[order], indices, indptr, (n_rows, n_cols))

    @property
    def nnz(self) -> int:
        return int(self.indptr[-1])

    def take_rows(self, rows: np.ndarray) -> CSR:
        """The matrix of the rows ``rows`` (in that order)."""
        rows = np.asarray(rows, dtype=np.int64)
        start = self.indptr[rows].astype(np.int64)
        counts = self.indptr[rows + 1] - start
        indptr = np.zeros(rows.size + 1, dtype=self.indptr.dtype)
        np.cumsum(counts, out=indptr[1:])
        # entry e of the result: its row's start in self, plus its place within the row
        take = np.arange(int(indptr[-1])) + np.repeat(start - indptr[:-1], counts)
        return CSR(self.data[take], self.indices[take], indptr, (rows.size, self.shape[1]))

    def __matmul__(self, x: np.ndarray) -> np.ndarray:
        """``A @ x`` for a vector or a matrix ``x`` (``shape[1]`` rows)."""
        x = np.asarray(x, dtype=float)
        if x.ndim not in (1, 2) or x.shape[0] != self.shape[1]:
            raise ValueError(f"CSR @ x: x has shape {x.shape}, the matrix {self.shape}")
        if x.ndim == 1:
            rows, cols = _entry_index(self)
            return _vector_product(self, rows, cols, x, self.shape[0])
        out = np.empty((self.shape[0], x.shape[1]))
        _MATMAT[self.indices.dtype](self.data, self.indices, self.indptr,
                                    np.ascontiguousarray(x), out)
        return out


@dataclass(frozen=True, eq=False)
class CSC(_Compressed):
    """An ``n x m`` matrix in CSC form (``indices`` the rows of each column's
    entries), for its products with vectors."""

    _AXIS = 1
    _SCIPY = "csc_matrix"

    def __matmul__(self, x: np.ndarray) -> np.ndarray:
        """``A @ x`` for a vector ``x``."""
        x = np.asarray(x, dtype=float)
        if x.shape != (self.shape[1],):
            raise ValueError(f"CSC @ x: x has shape {x.shape}, the matrix {self.shape}")
        cols, rows = _entry_index(self)
        return _vector_product(self, rows, cols, x, self.shape[0])
