"""Large output arrays, mapped and faulted in by the kernel in one call.

A solve writes what it keeps at every output time, and then the fields, into arrays
of ``n_t x n_links`` doubles, each over 32 MB on the large lattices.  Arrays that
large are always fresh mappings in glibc (smaller ones may be recycled from its heap),
and every 4 kB page of fresh memory faults on its first write.  What a fault costs
depends on the machine: on some virtual machines (nested virtualization, or a host
that reclaims freed memory soon after it is freed) a first write to fresh memory is
slow enough that page faults dominate a large solve, while with ``MAP_POPULATE`` the
kernel faults a whole mapping in with one call, for a small part of that cost.  The
measurements behind this, and the machine they come from, are in docs/developer.md
("Performance notes").

So arrays of :data:`PREFAULT_MIN_BYTES` or more are anonymous private mappings with
``MAP_POPULATE``, and smaller ones ordinary numpy arrays, which glibc recycles from
its heap without faults.  Either way the caller gets a writable, zero-filled, C-ordered
float64 array that owns its memory (the mapping is released with the last view of
it); only the speed differs.  Where ``MAP_POPULATE`` does not exist (not Linux) every
array is an ordinary one.

The smaller arrays come warm from the heap only while glibc keeps them there.  Its
adaptive rule takes an allocation from the heap once one of its size has been freed,
but hands the heap's free top back to the kernel as soon as that exceeds twice the
largest such size: a scene solved over and over with the last result alive (``sol =
kn.solve(...)`` in a loop) frees all of a result's arrays at once, and every other
solve then faulted its outputs in afresh (docs/developer.md has the numbers).  So
when it is first imported this module sets glibc's two thresholds to the largest
values its own rule reaches (:data:`MMAP_THRESHOLD`, :data:`TRIM_THRESHOLD`), for the
process; with ``KELVINNET_MALLOPT=0`` in the environment it leaves them alone.
"""

from __future__ import annotations

import mmap
import os

import numpy as np

__all__ = ["output_array", "PREFAULT_MIN_BYTES", "release_free_memory", "TRIM_MIN_BYTES",
           "MMAP_THRESHOLD", "TRIM_THRESHOLD", "MALLOPT_ENV", "malloc_tuned"]

#: arrays from this size up are mapped with ``MAP_POPULATE``.  Below it, a repeated
#: solve's arrays come warm from glibc's heap, and mapping and populating them afresh
#: would cost more than reusing that warm memory (docs/developer.md): the 20 x 20
#: lattice's outputs (a few MB each) stay ordinary arrays.
PREFAULT_MIN_BYTES = 8 << 20

_POPULATE = getattr(mmap, "MAP_POPULATE", None)


def output_array(shape: tuple[int, ...], zero: bool = True) -> np.ndarray:
    """A zero-filled C-ordered float64 array of ``shape``, prefaulted when large;
    ``zero=False``: for a caller that writes every element, a small one is not filled
    (``np.empty``: glibc's recycled heap memory would be cleared for nothing)."""
    shape = tuple(int(s) for s in shape)
    nbytes = 8 * int(np.prod(shape, dtype=np.int64))
    if _POPULATE is None or nbytes < PREFAULT_MIN_BYTES:
        return np.zeros(shape) if zero else np.empty(shape)
    # Anonymous mappings are zero-filled by the kernel.
    buf = mmap.mmap(-1, nbytes, flags=mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS | _POPULATE)
    return np.frombuffer(buf, dtype=np.float64).reshape(shape)


def _malloc_trim():
    try:
        import ctypes
        return ctypes.CDLL("libc.so.6").malloc_trim
    except (OSError, AttributeError):  # not glibc
        return None


_TRIM = _malloc_trim()

#: glibc's ``M_MMAP_THRESHOLD``: allocations below it come from the heap (its adaptive
#: rule's ceiling, ``DEFAULT_MMAP_THRESHOLD_MAX`` on 64-bit machines)
MMAP_THRESHOLD = 32 << 20
#: glibc's ``M_TRIM_THRESHOLD``: free memory at the heap's top kept up to this (twice
#: the above, as the adaptive rule sets it)
TRIM_THRESHOLD = 64 << 20
#: ``KELVINNET_MALLOPT=0``: leave glibc's thresholds as they are
MALLOPT_ENV = "KELVINNET_MALLOPT"


def _tune_malloc() -> bool:
    """Set :data:`MMAP_THRESHOLD` and :data:`TRIM_THRESHOLD` (glibc's ``mallopt``);
    ``False`` where that is not glibc or :data:`MALLOPT_ENV` is ``0``.  Setting either
    one ends glibc's adaptive rule, so both are set."""
    if os.environ.get(MALLOPT_ENV, "1") == "0":
        return False
    try:
        import ctypes
        mallopt = ctypes.CDLL("libc.so.6").mallopt
    except (OSError, AttributeError):  # not glibc
        return False
    m_trim_threshold, m_mmap_threshold = -1, -3  # <malloc.h>
    return bool(mallopt(m_mmap_threshold, MMAP_THRESHOLD)
                and mallopt(m_trim_threshold, TRIM_THRESHOLD))


#: whether this process runs with the thresholds above
malloc_tuned = _tune_malloc()


#: set-ups that free less than this leave it in glibc's heap.  A few MB there cost
#: nothing, while handing them back costs the trim itself (a walk over the whole heap)
#: and then a fault on every page that later allocations take again, such as a small
#: scene's output arrays when it is solved repeatedly.
TRIM_MIN_BYTES = 32 << 20


def release_free_memory(freed_bytes: int | None = None) -> None:
    """Hand the allocator's free heap pages back to the kernel (glibc's
    ``malloc_trim(0)``; nothing elsewhere) when the caller's set-up freed about
    ``freed_bytes`` of temporaries, :data:`TRIM_MIN_BYTES` or more (``None``: always).
    A large set-up frees many temporaries of a few MB, which glibc keeps in its heap
    below live allocations, so they stay resident through the integration: on
    ``lattice(500, 500)`` several hundred MB.  Called once after the set-up; costs a
    few milliseconds."""
    if _TRIM is not None and (freed_bytes is None or freed_bytes >= TRIM_MIN_BYTES):
        _TRIM(0)
