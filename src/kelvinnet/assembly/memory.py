"""Large output arrays, mapped and faulted in by the kernel in one call.

A solve writes what it keeps at every output time, and then the fields, into arrays
of ``n_t x n_links`` doubles: 95 MB each on the 100 x 100 lattice at 401 outputs, about
400 MB per solve in all.  Arrays over 32 MB are always fresh mappings in glibc (smaller
ones may be recycled from its heap), and every 4 kB page of fresh memory faults on its
first write.  What a fault costs depends on the machine.  On the one these figures
come from (a Firecracker VM under nested virtualization, which also hands freed memory
back to its host about two seconds after it is freed), a first write to fresh memory
ran at 80 MB/s: 320 MB took 4.4 s, and about two thirds of an 8 s solve of the
100 x 100 lattice was page faults (2.7 s with this module).  The same 320 MB mapped
with ``MAP_POPULATE`` (the kernel faults it all in, in one call) took 0.11 s to map
and 0.05 s to write.  Other machines were not measured.

So arrays of :data:`PREFAULT_MIN_BYTES` or more are anonymous private mappings with
``MAP_POPULATE``, and smaller ones ordinary numpy arrays, which glibc recycles from
its heap without faults.  Either way the caller gets a writable, zero-filled, C-ordered
float64 array that owns its memory (the mapping is released with the last view of
it); only the speed differs.  Where ``MAP_POPULATE`` does not exist (not Linux) every
array is an ordinary one.
"""

from __future__ import annotations

import mmap

import numpy as np

__all__ = ["output_array", "PREFAULT_MIN_BYTES"]

#: arrays from this size up are mapped with ``MAP_POPULATE``.  Below it, a repeated
#: solve's arrays come warm from glibc's heap, and mapping them would cost more (64 MB:
#: 32 ms mapped and written, against 17 ms for warm memory and 0.7 s for cold): the
#: 20 x 20 lattice's outputs (2-4 MB each) stay ordinary arrays.
PREFAULT_MIN_BYTES = 8 << 20

_POPULATE = getattr(mmap, "MAP_POPULATE", None)


def output_array(shape: tuple[int, ...]) -> np.ndarray:
    """A zero-filled C-ordered float64 array of ``shape``, prefaulted when large."""
    shape = tuple(int(s) for s in shape)
    nbytes = 8 * int(np.prod(shape, dtype=np.int64))
    if _POPULATE is None or nbytes < PREFAULT_MIN_BYTES:
        return np.zeros(shape)
    # Anonymous mappings are zero-filled by the kernel.
    buf = mmap.mmap(-1, nbytes, flags=mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS | _POPULATE)
    return np.frombuffer(buf, dtype=np.float64).reshape(shape)
