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
"""

from __future__ import annotations

import mmap

import numpy as np

__all__ = ["output_array", "PREFAULT_MIN_BYTES", "release_free_memory", "TRIM_MIN_BYTES"]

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
