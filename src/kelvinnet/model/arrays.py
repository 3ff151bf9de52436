"""Array helpers shared by the model and the assembly."""

from __future__ import annotations

import numpy as np

__all__ = ["unique_sorted"]


def unique_sorted(values: np.ndarray) -> np.ndarray:
    """``np.unique(values)`` for integers: the sorted distinct values.  numpy 2.4's own
    imports ``numpy.ma`` on its first call, a noticeable part of a small scene's first
    solve in a fresh process (docs/developer.md)."""
    v = np.sort(np.ravel(values))
    if v.size == 0:
        return v
    keep = np.empty(v.size, dtype=bool)
    keep[0] = True
    np.not_equal(v[1:], v[:-1], out=keep[1:])
    return v[keep]
