"""The embedded driver's compiled entry points, by address, without importing numba
when they are cached.

Each function here names one entry point of :mod:`.callbacks` (the same name and
arguments) and returns a :class:`kelvinnet.native.Compiled` (``.address``), or for
the output loop Python calls a :class:`kelvinnet.native.Kernel`: from its shared
library where one was written before (:mod:`kelvinnet.native`), else compiled by
numba, which :mod:`.callbacks` imports.  The key of a law's callbacks is the printed
source of its loops (from :func:`kelvinnet.cache.derived`, without sympy), which with
the package's numba sources decides the printed callback.  The parameter block's
slots are re-exported from :mod:`.layout`, so the driver needs this module only.
"""

from __future__ import annotations

import ctypes

from ... import native
from ...symbolic.loops import jacobian_source, residual_source
from .layout import *  # noqa: F401,F403  (the driver reads the slots from here)
from .layout import __all__ as _slots
from .layout import _TRIVIAL

__all__ = ["residual_callback", "setup_callback", "block_residual_callback",
           "block_setup_callback", "solve_callback", "linear_solver_ops", "output_loop_for",
           "compile_output_loop", "combination_for", "norm_for", "other_load_address",
           *_slots]


# The C prototypes of the callbacks (SUNDIALS' IDAResFn, IDALsPrecSetupFn, IDALsJacFn,
# IDALsPrecSolveFn and SUNLinSolSolveFn), for their ``.ctypes``.
_VP, _DBL, _I32 = ctypes.c_void_p, ctypes.c_double, ctypes.c_int32
_RESIDUAL = ctypes.CFUNCTYPE(_I32, _DBL, _VP, _VP, _VP, _VP)
_PSETUP = ctypes.CFUNCTYPE(_I32, _DBL, _VP, _VP, _VP, _DBL, _VP)
_JAC = ctypes.CFUNCTYPE(_I32, _DBL, _DBL, *([_VP] * 8))
_PSOLVE = ctypes.CFUNCTYPE(_I32, _DBL, _VP, _VP, _VP, _VP, _VP, _DBL, _DBL, _VP)
_SOLVE = ctypes.CFUNCTYPE(_I32, _VP, _VP, _VP, _VP, _DBL)


def _cb():
    from . import callbacks  # numba: only where an entry point is not cached

    return callbacks


def residual_callback(expressions, dim: int, inertia: bool = True) -> native.Compiled:
    """:func:`.callbacks.residual_callback`."""
    key = (residual_source(expressions, dim), dim, bool(inertia))
    return native.cfunc("residual", key,
                        lambda: _cb().residual_callback(expressions, dim, inertia), _RESIDUAL)


def setup_callback(expressions, dim: int, direct: bool = True, kind: int = 0
                   ) -> native.Compiled:
    """:func:`.callbacks.setup_callback`."""
    key = (jacobian_source(expressions, dim), dim, bool(direct), int(kind))
    return native.cfunc("setup", key,
                        lambda: _cb().setup_callback(expressions, dim, direct, kind),
                        _JAC if direct else _PSETUP)


def block_residual_callback(expressions: tuple, dim: int, inertia: bool = True
                            ) -> native.Compiled:
    """:func:`.callbacks.block_residual_callback`."""
    key = (tuple(residual_source(ex, dim, False) for ex in expressions), dim, bool(inertia))
    return native.cfunc("block_residual", key,
                        lambda: _cb().block_residual_callback(expressions, dim, inertia),
                        _RESIDUAL)


def block_setup_callback(expressions: tuple, dim: int, kind: int = 0) -> native.Compiled:
    """:func:`.callbacks.block_setup_callback`."""
    key = (tuple(jacobian_source(ex, dim) for ex in expressions), dim, int(kind))
    return native.cfunc("block_setup", key,
                        lambda: _cb().block_setup_callback(expressions, dim, kind), _PSETUP)


def solve_callback(mode: str, kind: int, blocks: bool) -> native.Compiled:
    """:func:`.callbacks.solve_callback`."""
    if mode not in ("exact", "direct", "lagged", "gmres"):
        raise ValueError(f"mode: one of 'exact', 'direct', 'lagged', 'gmres', not {mode!r}")
    return native.cfunc("solve", (mode, int(kind), bool(blocks)),
                        lambda: _cb().solve_callback(mode, kind, blocks),
                        _PSOLVE if mode == "gmres" else _SOLVE)


def linear_solver_ops(mode: str, kind: int, blocks: bool) -> dict:
    """The SUNLinearSolver operations of the embedded driver's own linear solver
    (``"exact"``, ``"direct"`` or ``"lagged"``; under ``"gmres"`` SUNDIALS' GMRES is the
    solver), by name, with :func:`solve_callback` as the solve; the rest stay NULL.

    ``"exact"`` (affine links): a matrix-embedded solver, its solve and no-ops where
    IDA would otherwise do vector work (a scaling-vector setter is present, so IDA does
    not compute a weight norm for the tolerance at every solve).

    ``"direct"``, ``"lagged"``: IDA's matrix-based interface, so that IDA itself decides
    when to refactorize (``cj`` out of 0.6 ... 1.67 times its value at the last setup,
    a Newton failure with a stale matrix) and scales each solution by ``2/(1 + cj/cj_old)``
    for the change in ``cj`` since, as for its own direct solvers; a matrix-embedded
    solver gets neither (IDA never calls its setup).  The work of the setup is done by
    the Jacobian callback (:func:`setup_callback`), which IDA calls right before this
    solver's (empty) setup with the state and ``cj``; the solve applies the elimination."""
    if mode not in _TRIVIAL:
        raise ValueError(f"mode: 'exact', 'direct' or 'lagged' (GMRES is SUNDIALS'), "
                         f"not {mode!r}")
    ops = {op: native.cfunc("trivial", (name,), lambda name=name: _cb()._trivial(name))
           for op, name in _TRIVIAL[mode].items()}
    return {**ops, "solve": solve_callback(mode, kind, blocks)}


def combination_for(index_t) -> native.Compiled:
    """:func:`.callbacks.combination_for`."""
    return native.cfunc("combination", (ctypes.sizeof(index_t),),
                        lambda: _cb().combination_for(index_t))


def norm_for(index_t) -> native.Compiled:
    """:func:`.callbacks.norm_for`."""
    return native.cfunc("norm", (ctypes.sizeof(index_t),), lambda: _cb().norm_for(index_t))


def other_load_address() -> int:
    """The address of :func:`.callbacks.other_load`, for ``P[_FN_LOAD]``: asked for by
    the driver only for a scene whose loads need it."""
    return native.cfunc("other_load", (), lambda: _cb().other_load_cfunc()).address


#: The output loop's arguments (:func:`.callbacks.output_loop_for`): the parameter
#: block, IDA's memory, the output times, the three vectors, the response and field
#: sinks and their index arrays, the velocities', the targets, IDA's time, the state.
_OUTPUT_LOOP_SPEC = ("i8[:] i8 f8[:] i8 i8 i8 f8[:,:] f8[:,:] i8[:] i8[:] f8[:,:] f8[:,:] "
                     "i8[:] i8[:] i8[:] f8[:,:] i8[:] i8[:] f8[:] i8[:]")
_OUTPUT_LOOPS: dict = {}


def output_loop_for(blocks: bool) -> native.Kernel:
    """:func:`.callbacks.output_loop_for`, called from Python."""
    blocks = bool(blocks)
    if blocks not in _OUTPUT_LOOPS:
        _OUTPUT_LOOPS[blocks] = native.kernel(
            "output_loop", (blocks,), _OUTPUT_LOOP_SPEC, "i8",
            lambda: _cb().output_loop_for(blocks))
    return _OUTPUT_LOOPS[blocks]


def compile_output_loop(blocks: bool = False) -> None:
    """Compile or load the output loop before a solve rather than at its first piece
    (numba's own code, where it runs, for the argument types the driver passes)."""
    loop = output_loop_for(blocks)
    loop.prepare()
    if loop.origin == "numba":
        _cb().compile_output_loop(blocks)
