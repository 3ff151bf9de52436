"""The reverse Cuthill-McKee ordering of a symmetric pattern.

The banded Cholesky (:mod:`kelvinnet.assembly.factor`) orders the displacement system
by reverse Cuthill-McKee, :func:`scipy.sparse.csgraph.reverse_cuthill_mckee`.  Importing
``scipy.sparse.csgraph`` imports ``scipy.sparse.linalg`` with it (some 45 modules, about
35 ms of CPU in a fresh process), which nothing else on the banded path needs.  On
small patterns (:data:`PYTHON_MAX_NONZEROS`) :func:`reverse_cuthill_mckee` runs the
same algorithm in plain Python instead, in a few milliseconds: the nodes in
``numpy.argsort`` order of their degree as seeds, one breadth-first search per
component, each node's unvisited neighbours in the pattern's order, stably sorted by
degree, the whole order reversed.  It gives scipy's permutation, which a test checks on
many patterns, so the size decides only how long the ordering takes, never what it is.
"""

from __future__ import annotations

import numpy as np

__all__ = ["reverse_cuthill_mckee", "PYTHON_MAX_NONZEROS"]

#: patterns with at most this many stored entries are ordered in Python (1-1.5 ms per
#: 10^4 entries, under the import it saves up to this size); larger ones by scipy
PYTHON_MAX_NONZEROS = 100_000


def reverse_cuthill_mckee(indices: np.ndarray, indptr: np.ndarray, n: int) -> np.ndarray:
    """The reverse Cuthill-McKee order (``int64``, length ``n``) of the symmetric
    ``n x n`` pattern in CSR (or CSC) arrays ``indices``, ``indptr`` (as
    ``scipy.sparse.csgraph.reverse_cuthill_mckee(A, symmetric_mode=True)``)."""
    indices = np.ascontiguousarray(indices)
    indptr = np.ascontiguousarray(indptr)
    if indices.size > PYTHON_MAX_NONZEROS:
        import scipy.sparse as sps
        from scipy.sparse.csgraph import reverse_cuthill_mckee as scipy_rcm

        A = sps.csr_matrix((np.ones(indices.size, dtype=np.int8), indices, indptr),
                           shape=(n, n))
        return scipy_rcm(A, symmetric_mode=True).astype(np.int64)
    return _python_rcm(indices, indptr, n)


def _python_rcm(indices: np.ndarray, indptr: np.ndarray, n: int) -> np.ndarray:
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    rows = np.repeat(np.arange(n, dtype=indices.dtype), np.diff(indptr))
    # A node's degree counts its diagonal entry twice (scipy's convention), in the
    # indices' own integer type: argsort's order among equal degrees is then scipy's.
    degree = np.diff(indptr).astype(indices.dtype)
    degree[rows[indices == rows]] += 1  # a repeated index adds once
    seeds = np.argsort(degree).tolist()
    ind, ptr, deg = indices.tolist(), indptr.tolist(), degree.tolist()
    visited = [False] * n
    order: list[int] = []
    for seed in seeds:
        if visited[seed]:
            continue
        visited[seed] = True
        order.append(seed)
        start, end = len(order) - 1, len(order)
        while start < end:
            for ii in range(start, end):
                i = order[ii]
                new = []
                for j in ind[ptr[i]: ptr[i + 1]]:
                    if not visited[j]:
                        visited[j] = True
                        new.append(j)
                new.sort(key=deg.__getitem__)  # stable: scipy's insertion sort
                order.extend(new)
            start, end = end, len(order)
        if len(order) == n:
            break
    return np.asarray(order[::-1], dtype=np.int64)
