"""kelvinnet.model.arrays against numpy."""

import numpy as np
import pytest

from kelvinnet.model.arrays import unique_sorted


@pytest.mark.parametrize("size,high", [(0, 1), (1, 5), (50, 5), (1000, 10**12), (7, 1)])
def test_unique_sorted_is_numpys_unique(size, high):
    v = np.random.default_rng(size).integers(-high, high, size=size)
    got = unique_sorted(v)
    assert got.dtype == v.dtype and np.array_equal(got, np.unique(v))
    assert np.array_equal(unique_sorted(v.reshape(-1, 1)), np.unique(v))
