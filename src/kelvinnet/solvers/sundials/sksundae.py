"""scikit-sundae's IDA as the Python-callback paths use it, with two of its hazards
taken care of.

**Freeing a SuperLU_MT solver that never factorized.**  ``SUNLinSolFree_SuperLUMT``
(SUNDIALS 7.x) finalizes and destroys its ``L``, ``U`` and permuted-matrix structures
whether or not ``SUNLinSolSetup_SuperLUMT`` ever filled them; they are allocated
uninitialized, so freeing a solver whose first factorization never happened frees
garbage pointers (``double free or corruption``, ``free(): invalid pointer``, a
segmentation fault at the next allocation or at garbage collection).  That is what
happened after any IDASolve that failed before its first linear-solver setup, such as
``IDA_TOO_MUCH_ACC`` at ``t = 0`` for ``rtol`` below the unit roundoff, or
``IDA_ILL_INPUT``; it reproduces in scikit-sundae alone with ``linsolver="sparse"``.
So :class:`SafeIDA` tracks whether the sparse solver has factorized (IDA's Jacobian
count, one per setup), and a solver that has not is never freed: its Python object is
given an extra reference when this wrapper is dropped (a small, deliberate leak, only
on that failure; :func:`kelvinnet.solve` refuses the one input known to cause it,
``rtol`` below :data:`kelvinnet.model.checks.MIN_RTOL`, up front).

**SUNDIALS' error text on stdout.**  scikit-sundae's error handler ``print``s
``[IDASolve, Error: -22] ...`` to ``sys.stdout``, which corrupts machine-readable
output (``kelvinnet run ... --json``).  :class:`SafeIDA` routes the solving thread's
``sys.stdout`` writes into a buffer during each call (other threads write through)
and appends what SUNDIALS said to a failed result's ``message``, so the cause still
reaches the :class:`~kelvinnet.errors.SolverError`.
"""

from __future__ import annotations

import ctypes
import io
import sys
import threading
from contextlib import contextmanager

import sksundae as sun

__all__ = ["SafeIDA", "captured_stdout"]


class _ThreadRouter(io.TextIOBase):
    """Stands for ``sys.stdout``: writes from a capturing thread go to its buffer,
    every other write (and attribute) to the stream it replaced."""

    def __init__(self, real) -> None:
        self.real = real
        self.buffers: dict[int, io.StringIO] = {}

    def write(self, s: str) -> int:
        buf = self.buffers.get(threading.get_ident())
        if buf is not None:
            return buf.write(s)
        return self.real.write(s) if self.real is not None else len(s)

    def flush(self) -> None:
        if self.real is not None:
            self.real.flush()

    def __getattr__(self, name):
        return getattr(self.real, name)


_router_lock = threading.Lock()


@contextmanager
def captured_stdout():
    """This thread's ``sys.stdout`` writes, into the yielded buffer, for the block."""
    buf = io.StringIO()
    me = threading.get_ident()
    with _router_lock:
        router = sys.stdout
        if not isinstance(router, _ThreadRouter):
            router = sys.stdout = _ThreadRouter(sys.stdout)
        router.buffers[me] = buf
    try:
        yield buf
    finally:
        with _router_lock:
            router.buffers.pop(me, None)
            if not router.buffers and sys.stdout is router:
                sys.stdout = router.real


def _sundials_text(captured: str) -> str:
    return " ".join(" ".join(line.split()) for line in captured.splitlines() if line.strip())


class SafeIDA:
    """``sksundae.ida.IDA(resfn, **options)`` with the same ``solve``, ``init_step``
    and ``step``; see the module docstring for what it adds."""

    def __init__(self, resfn, **options) -> None:
        self._solver = sun.ida.IDA(resfn, **options)
        self._factorized = options.get("linsolver") != "sparse"

    def solve(self, tspan, y0, yp0):
        return self._call(self._solver.solve, tspan, y0, yp0)

    def init_step(self, t0, y0, yp0):
        return self._call(self._solver.init_step, t0, y0, yp0)

    def step(self, t, **kwargs):
        return self._call(self._solver.step, t, **kwargs)

    def _call(self, fn, *args, **kwargs):
        with captured_stdout() as out:
            r = fn(*args, **kwargs)
        if getattr(r, "njev", 0) > 0:
            self._factorized = True
        said = _sundials_text(out.getvalue())
        if said and not r.success:
            r.message = f"{r.message} (SUNDIALS: {said})"
        return r

    def __del__(self) -> None:
        solver = getattr(self, "_solver", None)
        if solver is not None and not getattr(self, "_factorized", True):
            # Never deallocated, not even at interpreter exit (see the module docstring).
            ctypes.pythonapi.Py_IncRef(ctypes.py_object(solver))
