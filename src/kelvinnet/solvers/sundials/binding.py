"""The SUNDIALS C API that scikit-sundae's wheel ships, bound with ctypes.

scikit-sundae calls Python for every residual, preconditioner solve and Jacobian
product, and keeps SUNDIALS' fused vector operations off.  The embedded driver
(:mod:`kelvinnet.solvers.embedded`) instead hands IDA compiled C callbacks and a
linear solver of its own, so nothing between two outputs runs Python.  It needs the
same shared libraries scikit-sundae uses (``scikit_sundae.libs`` next to the
package), and no compiler or headers: the few struct fields touched are found at run
time (:func:`linear_solver_ops_layout`) rather than assumed from a header version.

Everything here is a thin declaration; :func:`load` says why, when the libraries are
not usable, instead of failing on first use.
"""

from __future__ import annotations

import ctypes as C
import glob
import importlib.util
import os
from functools import lru_cache

__all__ = ["load", "Sundials", "SundialsUnavailable", "IDA_ONE_STEP", "IDA_TSTOP_RETURN",
           "IDA_TOO_MUCH_WORK",
           "PREC_LEFT", "MATRIX_EMBEDDED"]

IDA_ONE_STEP = 2  # IDASolve's itask: return after one internal step
IDA_TSTOP_RETURN = 1  # IDASolve's flag: the stop time was reached
IDA_TOO_MUCH_WORK = -1  # IDASolve's flag: too many steps without reaching tout
PREC_LEFT = 1  # SUN_PREC_LEFT
MATRIX_EMBEDDED = 3  # SUNLinearSolver_Type SUNLINEARSOLVER_MATRIX_EMBEDDED

# The SUNLinearSolver operations, in the order of SUNDIALS' generic ops struct, each
# with the symbol that implements it in the SPGMR module: the layout is read off a
# real SPGMR object by matching these addresses (see linear_solver_ops_layout).
_SPGMR_OPS = {
    "gettype": "SUNLinSolGetType_SPGMR",
    "getid": "SUNLinSolGetID_SPGMR",
    "setatimes": "SUNLinSolSetATimes_SPGMR",
    "setpreconditioner": "SUNLinSolSetPreconditioner_SPGMR",
    "setscalingvectors": "SUNLinSolSetScalingVectors_SPGMR",
    "setzeroguess": "SUNLinSolSetZeroGuess_SPGMR",
    "initialize": "SUNLinSolInitialize_SPGMR",
    "setup": "SUNLinSolSetup_SPGMR",
    "solve": "SUNLinSolSolve_SPGMR",
    "numiters": "SUNLinSolNumIters_SPGMR",
    "resnorm": "SUNLinSolResNorm_SPGMR",
    "lastflag": "SUNLinSolLastFlag_SPGMR",
    "resid": "SUNLinSolResid_SPGMR",
    "free": "SUNLinSolFree_SPGMR",
}


class SundialsUnavailable(RuntimeError):
    """The bundled SUNDIALS libraries cannot be used from here (the message says why)."""


def _library_dir() -> str:
    spec = importlib.util.find_spec("sksundae")
    if spec is None or not spec.submodule_search_locations:
        raise SundialsUnavailable("scikit-sundae is not installed")
    pkg = list(spec.submodule_search_locations)[0]
    for cand in (os.path.join(os.path.dirname(pkg), "scikit_sundae.libs"),
                 os.path.join(pkg, ".dylibs")):
        if os.path.isdir(cand):
            return cand
    raise SundialsUnavailable("no bundled SUNDIALS libraries next to scikit-sundae "
                              "(looked for scikit_sundae.libs and sksundae/.dylibs)")


def _find(libdir: str, stem: str) -> str:
    hits = sorted(glob.glob(os.path.join(libdir, f"lib{stem}-*.so*"))
                  + glob.glob(os.path.join(libdir, f"lib{stem}*.dylib")))
    if not hits:
        raise SundialsUnavailable(f"lib{stem} not found in {libdir}")
    return hits[0]


class Sundials:
    """The loaded libraries and the declared functions (``sunindextype`` is the
    wheel's, a C ``int``; ``sunrealtype`` is ``double``)."""

    def __init__(self, libdir: str) -> None:
        importlib.import_module("sksundae")  # loads the same libraries first, with their deps

        mode = getattr(os, "RTLD_GLOBAL", 0)
        self.core = C.CDLL(_find(libdir, "sundials_core"), mode=mode)
        self.nvec = C.CDLL(_find(libdir, "sundials_nvecserial"), mode=mode)
        self.ida = C.CDLL(_find(libdir, "sundials_ida"), mode=mode)
        self.spgmr = C.CDLL(_find(libdir, "sundials_sunlinsolspgmr"), mode=mode)
        vp, i, d, li = C.c_void_p, C.c_int, C.c_double, C.c_long
        pvp, pd, pli = C.POINTER(C.c_void_p), C.POINTER(C.c_double), C.POINTER(C.c_long)
        self._declare(self.core, {
            "SUNContext_Create": (i, [i, pvp]),
            "SUNContext_Free": (i, [pvp]),
            "SUNContext_ClearErrHandlers": (i, [vp]),
            "SUNLinSolNewEmpty": (vp, [vp]),
            "SUNLinSolFreeEmpty": (None, [vp]),
            "N_VDestroy": (None, [vp]),
            "N_VGetArrayPointer": (vp, [vp]),
        })
        self._declare(self.nvec, {
            "N_VNew_Serial": (vp, [i, vp]),
            "N_VEnableFusedOps_Serial": (i, [vp, i]),
        })
        self._declare(self.spgmr, {
            "SUNLinSol_SPGMR": (vp, [vp, i, i, vp]),
            "SUNLinSolFree_SPGMR": (i, [vp]),
        })
        self._declare(self.ida, {
            "IDACreate": (vp, [vp]),
            "IDAInit": (i, [vp, vp, d, vp, vp]),
            "IDAReInit": (i, [vp, d, vp, vp]),
            "IDASVtolerances": (i, [vp, d, vp]),
            "IDASetUserData": (i, [vp, vp]),
            "IDASetLinearSolver": (i, [vp, vp, vp]),
            "IDASetPreconditioner": (i, [vp, vp, vp]),
            "IDAGetNumPrecEvals": (i, [vp, pli]),
            "IDAGetNumLinIters": (i, [vp, pli]),
            "IDAGetNumLinResEvals": (i, [vp, pli]),
            "IDASetId": (i, [vp, vp]),
            "IDASetInitStep": (i, [vp, d]),
            "IDASetStopTime": (i, [vp, d]),
            "IDASolve": (i, [vp, d, pd, vp, vp, i]),
            "IDAGetCurrentTime": (i, [vp, pd]),
            "IDAGetCurrentCj": (i, [vp, pd]),
            "IDAGetNumSteps": (i, [vp, pli]),
            "IDAGetNumResEvals": (i, [vp, pli]),
            "IDAGetNumNonlinSolvIters": (i, [vp, pli]),
            "IDAGetNumNonlinSolvConvFails": (i, [vp, pli]),
            "IDAGetNumErrTestFails": (i, [vp, pli]),
            "IDAGetReturnFlagName": (C.c_char_p, [li]),
            "IDAFree": (None, [pvp]),
        })

    @staticmethod
    def _declare(lib, table) -> None:
        for name, (restype, argtypes) in table.items():
            fn = getattr(lib, name)
            fn.restype, fn.argtypes = restype, argtypes

    def address(self, lib, name: str) -> int:
        return C.cast(getattr(lib, name), C.c_void_p).value

    @lru_cache(maxsize=1)
    def linear_solver_ops_layout(self) -> dict[str, int]:
        """Slot of each operation in the generic SUNLinearSolver ops struct, and the
        slot of the ops pointer in the solver struct (``"ops_slot"``).

        Read off a real SPGMR solver: its ops table holds the addresses of the
        ``*_SPGMR`` symbols, so each operation's slot is where its symbol's address
        sits.  The struct gained fields between SUNDIALS releases (``setzeroguess``,
        ``setoptions``); matching addresses keeps this independent of the version."""
        ctx = C.c_void_p()
        if self.core.SUNContext_Create(0, C.byref(ctx)) != 0:
            raise SundialsUnavailable("SUNContext_Create failed")
        try:
            v = self.nvec.N_VNew_Serial(4, ctx)
            ls = self.spgmr.SUNLinSol_SPGMR(v, 0, 5, ctx)
            try:
                # The struct is {content, ops, sunctx} in most releases; 7.9 has one
                # more pointer before ops.  Its ops are the table that starts with gettype.
                fields = C.cast(ls, C.POINTER(C.c_void_p))
                gettype = self.address(self.spgmr, _SPGMR_OPS["gettype"])
                layout = {}
                for slot in range(4):
                    if fields[slot] and C.cast(fields[slot], C.POINTER(C.c_void_p))[0] == gettype:
                        layout["ops_slot"] = slot
                        break
                else:
                    raise SundialsUnavailable("cannot find the SUNLinearSolver ops pointer")
                table = C.cast(fields[layout["ops_slot"]], C.POINTER(C.c_void_p))
                slots = [table[k] for k in range(len(_SPGMR_OPS) + 4)]
                for op, symbol in _SPGMR_OPS.items():
                    addr = self.address(self.spgmr, symbol)
                    if slots.count(addr) != 1:
                        raise SundialsUnavailable(
                            f"cannot place SUNLinearSolver op {op!r} in this SUNDIALS build")
                    layout[op] = slots.index(addr)
                return layout
            finally:
                self.spgmr.SUNLinSolFree_SPGMR(ls)
                self.core.N_VDestroy(v)
        finally:
            self.core.SUNContext_Free(C.byref(ctx))


@lru_cache(maxsize=1)
def load() -> Sundials:
    """The bundled SUNDIALS, loaded once; :class:`SundialsUnavailable` says why not."""
    try:
        lib = Sundials(_library_dir())
        lib.linear_solver_ops_layout()
        return lib
    except (OSError, AttributeError) as exc:
        raise SundialsUnavailable(f"bundled SUNDIALS not usable: {exc}") from None
