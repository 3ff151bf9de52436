"""Output arrays: the prefaulted mapping behaves as an ordinary numpy array."""

import mmap
import os
import pickle
import subprocess
import sys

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


_FAULTS = r"""
import resource
import numpy as np
from kelvinnet.assembly import memory  # sets glibc's thresholds, unless told not to
def result():  # a small scene's outputs: five arrays of 2.4 MB, each written
    out = [np.empty(300_000) for _ in range(5)]
    for a in out:
        a[:] = 1.0
    return out
kept = result()
for _ in range(3):
    kept = result()  # made while the last one is alive, which is then freed
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(6):
    kept = result()
print(memory.malloc_tuned, resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


def _glibc() -> bool:
    import platform
    return sys.platform.startswith("linux") and platform.libc_ver()[0] == "glibc"


@pytest.mark.skipif(not _glibc(), reason="glibc's malloc thresholds")
@pytest.mark.parametrize("tuned", [True, False])
def test_results_made_one_after_another_take_warm_memory(tuned):
    """A scene solved over and over, the last result alive while the next is made: with
    the thresholds set, each result's arrays come warm from the heap the one before
    freed; under glibc's adaptive rule (``KELVINNET_MALLOPT=0``) the heap's free top
    goes back to the kernel and the pages fault in again (about 7000 in six results
    here)."""
    env = dict(os.environ)
    env[memory.MALLOPT_ENV] = "1" if tuned else "0"
    out = subprocess.run([sys.executable, "-c", _FAULTS], env=env, capture_output=True,
                         text=True, check=True).stdout.split()
    assert out[0] == str(tuned)
    faults = int(out[1])
    if tuned:
        assert faults < 100
    else:
        assert faults > 2000
