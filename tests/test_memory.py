"""Output arrays: the prefaulted mapping behaves as an ordinary numpy array."""

import mmap
import pickle

import numpy as np
import pytest

from kelvinnet.assembly import memory


@pytest.mark.parametrize("threshold", [0, 1 << 40], ids=["mapped", "ordinary"])
def test_output_array_is_a_plain_zeroed_writable_array(monkeypatch, threshold):
    monkeypatch.setattr(memory, "PREFAULT_MIN_BYTES", threshold)
    a = memory.output_array((7, 5))
    assert a.shape == (7, 5) and a.dtype == np.float64
    assert a.flags.c_contiguous and a.flags.writeable
    assert not a.any()
    a[3, 2] = 1.5
    b = pickle.loads(pickle.dumps(a))
    assert b[3, 2] == 1.5 and b.sum() == 1.5
    view = a.reshape(35)[10:]  # a view keeps the mapping alive after its parent goes
    del a
    view[:] = 2.0
    assert view.sum() == 50.0


@pytest.mark.skipif(not hasattr(mmap, "MAP_POPULATE"), reason="no MAP_POPULATE here")
def test_large_arrays_are_mappings_small_ones_are_not():
    big = memory.output_array((memory.PREFAULT_MIN_BYTES // 8,))
    small = memory.output_array((memory.PREFAULT_MIN_BYTES // 8 - 1,))
    assert big.base is not None and small.base is None
