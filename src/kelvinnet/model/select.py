"""Node selectors: which nodes a constraint or a load applies to.

A *selector* is one of

- a sequence of node identifiers in the input's own numbering (mesh point indices,
  the ``id`` column of a node table, the labels of a networkx graph);
- a boolean mask with one entry per node;
- a callable of the reference positions, shape ``(n_nodes, dim)``, returning such a
  mask (:func:`box` and :func:`plane` make the common ones);
- a string: a tag of the input (a mesh's point set, cell set or physical group, a
  boolean column of a node table, a boolean node attribute of a graph).

Whatever the form, a selection that picks no node is an error that names the selector.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from .checks import check_finite

__all__ = ["box", "plane", "Box", "Plane", "resolve"]


def _tolerance(tol: float | None, X: np.ndarray) -> float:
    """``tol``, or a billionth of the bounding box (coordinates read from text files
    are rarely exact: 0.30000000000000004 should count as 0.3)."""
    if tol is not None:
        return tol
    extent = float(np.max(np.ptp(X, axis=0))) if X.size else 0.0
    return 1e-9 * (extent or 1.0)


@dataclass(frozen=True)
class Box:
    """Nodes with ``lo - tol <= X <= hi + tol`` in every coordinate (see :func:`box`)."""

    lo: tuple[float, ...]
    hi: tuple[float, ...]
    tol: float | None = None

    def __call__(self, X: np.ndarray) -> np.ndarray:
        X = np.asarray(X, dtype=float)
        if len(self.lo) != X.shape[1]:
            raise ValueError(f"{self!r} has {len(self.lo)} coordinates but the nodes have "
                             f"{X.shape[1]}")
        tol = _tolerance(self.tol, X)
        return np.all((X >= np.array(self.lo) - tol) & (X <= np.array(self.hi) + tol), axis=1)


@dataclass(frozen=True)
class Plane:
    """Nodes with ``|X[:, axis] - value| <= tol`` (see :func:`plane`)."""

    axis: int
    value: float
    tol: float | None = None

    def __call__(self, X: np.ndarray) -> np.ndarray:
        X = np.asarray(X, dtype=float)
        if not 0 <= self.axis < X.shape[1]:
            raise ValueError(f"{self!r}: axis must lie in 0..{X.shape[1] - 1}")
        return np.abs(X[:, self.axis] - self.value) <= _tolerance(self.tol, X)


def box(lo, hi, tol: float | None = None) -> Box:
    """Select the nodes inside the axis-aligned box ``[lo, hi]`` (boundary included).

    Parameters
    ----------
    lo, hi : array_like, shape (dim,)
        Corners, ``lo <= hi``; use ``-numpy.inf`` / ``numpy.inf`` for an open side.
    tol : float, optional
        Slack on every side; default a billionth of the network's extent.
    """
    lo_a = np.array(lo, dtype=float).reshape(-1)
    hi_a = np.array(hi, dtype=float).reshape(-1)
    if lo_a.shape != hi_a.shape or lo_a.size == 0:
        raise ValueError(f"box: lo and hi must have the same length, got {lo!r} and {hi!r}")
    if np.any(np.isnan(lo_a)) or np.any(np.isnan(hi_a)) or np.any(lo_a > hi_a):
        raise ValueError(f"box: need lo <= hi in every coordinate, got {lo!r} and {hi!r}")
    if tol is not None and check_finite("tol", tol) < 0:
        raise ValueError(f"box: tol must be >= 0, got {tol!r}")
    return Box(tuple(lo_a.tolist()), tuple(hi_a.tolist()), tol)


def plane(axis: int, value: float, tol: float | None = None) -> Plane:
    """Select the nodes on the plane ``X[axis] = value`` (a line in 2-D, a point in 1-D).

    Parameters
    ----------
    axis : int
        Coordinate index: 0 for x, 1 for y, 2 for z.
    value : float
    tol : float, optional
        Distance counted as on the plane; default a billionth of the network's extent.
    """
    if isinstance(axis, bool) or not isinstance(axis, (int, np.integer)) or axis < 0:
        raise ValueError(f"plane: axis must be 0, 1 or 2, got {axis!r}")
    value = check_finite("value", value)
    if tol is not None and check_finite("tol", tol) < 0:
        raise ValueError(f"plane: tol must be >= 0, got {tol!r}")
    return Plane(int(axis), value, tol)


def resolve(selector, X: np.ndarray, *, what: str, source: str,
            ids: np.ndarray | None = None,
            tag: Callable[[str], np.ndarray] | None = None) -> np.ndarray:
    """Node indices (``0 .. n_nodes-1``, sorted) picked by ``selector``.

    Parameters
    ----------
    selector
        See the module docstring.
    X : ndarray, shape (n_nodes, dim)
        Reference positions.
    what : str
        The parameter being resolved (``"fixed"``, ``"loaded"``), for messages.
    source : str
        The input (a file name, ``"graph"``), for messages.
    ids : ndarray, optional
        The input's node identifiers, one per node; default ``0 .. n_nodes-1``.
    tag : callable, optional
        ``tag(name)`` returns the boolean mask of a named tag (raising ``ValueError``
        with the names available); ``None``: the input has no tags.
    """
    n = X.shape[0]
    where = f"{what} (in {source})"
    if isinstance(selector, str):
        if tag is None:
            raise ValueError(f"{where}: {selector!r} is a tag name, but this input has no tags")
        mask = np.asarray(tag(selector), dtype=bool)
    elif callable(selector):
        mask = np.asarray(selector(X))
        if mask.shape != (n,) or mask.dtype != bool:
            raise ValueError(f"{where}: the selector {selector!r} must return a boolean mask "
                             f"of shape ({n},), got {mask.dtype} of shape {mask.shape}")
    else:
        arr = np.asarray(selector)
        if arr.dtype == bool:
            if arr.shape != (n,):
                raise ValueError(f"{where}: a boolean mask needs one entry per node ({n}), "
                                 f"got shape {arr.shape}")
            mask = arr
        else:
            mask = _mask_of_ids(selector, n, ids, where)
    picked = np.flatnonzero(mask)
    if picked.size == 0:
        raise ValueError(f"{where}: the selector {selector!r} selects no node")
    return picked


def _mask_of_ids(selector, n: int, ids: np.ndarray | None, where: str) -> np.ndarray:
    if ids is None:
        arr = np.atleast_1d(np.asarray(selector))
        if arr.ndim != 1 or not (np.issubdtype(arr.dtype, np.integer) or arr.size == 0):
            raise ValueError(f"{where}: node indices must be integers, got {selector!r}")
        arr = arr.astype(np.int64)
        bad = arr[(arr < 0) | (arr >= n)]
        if bad.size:
            raise ValueError(f"{where}: node indices {bad.tolist()} lie outside 0..{n - 1}")
        mask = np.zeros(n, dtype=bool)
        mask[arr] = True
        return mask
    wanted = list(selector) if isinstance(selector, (list, tuple, set, frozenset, np.ndarray)) \
        else [selector]
    index = {key: i for i, key in enumerate(ids.tolist())}
    missing = [w for w in wanted if _key(w) not in index]
    if missing:
        raise ValueError(f"{where}: no node is called {missing[:5]}")
    mask = np.zeros(n, dtype=bool)
    mask[[index[_key(w)] for w in wanted]] = True
    return mask


def _key(w):
    """Hashable, numpy-free form of an identifier (``np.int64(3)`` finds ``3``)."""
    if isinstance(w, np.generic):
        return w.item()
    if isinstance(w, np.ndarray):
        return tuple(w.tolist())
    return w

