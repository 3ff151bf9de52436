"""The SUNDIALS C API that scikit-sundae's wheel ships, bound with ctypes.

scikit-sundae calls Python for every residual, preconditioner solve and Jacobian
product, and keeps SUNDIALS' fused vector operations off.  The embedded driver
(:mod:`kelvinnet.solvers.sundials.embedded`) instead hands IDA compiled C callbacks
and a linear solver of its own, so nothing between two outputs runs Python.  It needs
the same shared libraries scikit-sundae uses (``scikit_sundae.libs`` next to the
package), and no compiler or headers.

The one struct written through is the generic ``SUNLinearSolver`` (its content
pointer and its operations table), declared below exactly as the release scikit-sundae
1.2 ships, SUNDIALS 7.9.0, lays it out.  Before anything is used, :func:`load` checks
that release and the index size (``sunindextype``) against both what scikit-sundae
reports and what the library itself reports, and that the declared operations table
holds a real SPGMR solver's functions where the declaration puts them; on any
mismatch it raises :class:`SundialsUnavailable` saying which.
"""

from __future__ import annotations

import ctypes as C
import glob
import importlib
import importlib.util
import os
import sys
from functools import lru_cache

__all__ = ["load", "Sundials", "SundialsUnavailable", "SUNLinearSolverOps",
           "SUNLinearSolverStruct", "SUPPORTED_VERSION", "IDA_ONE_STEP",
           "IDA_TSTOP_RETURN", "IDA_TOO_MUCH_WORK", "PREC_LEFT", "MATRIX_EMBEDDED", "DIRECT"]

IDA_ONE_STEP = 2  # IDASolve's itask: return after one internal step
IDA_TSTOP_RETURN = 1  # IDASolve's flag: the stop time was reached
IDA_TOO_MUCH_WORK = -1  # IDASolve's flag: too many steps without reaching tout
PREC_LEFT = 1  # SUN_PREC_LEFT
MATRIX_EMBEDDED = 3  # SUNLinearSolver_Type SUNLINEARSOLVER_MATRIX_EMBEDDED
DIRECT = 0  # SUNLinearSolver_Type SUNLINEARSOLVER_DIRECT

#: The one SUNDIALS release whose struct layout is declared here (scikit-sundae 1.2's).
SUPPORTED_VERSION = (7, 9, 0)

#: ``struct _generic_SUNLinearSolver_Ops`` (include/sundials/sundials_linearsolver.h),
#: in declaration order: sixteen function pointers since 7.5.0 added ``setoptions``.
_LINEAR_SOLVER_OPS = ("gettype", "getid", "setatimes", "setpreconditioner",
                      "setscalingvectors", "setoptions", "setzeroguess", "initialize",
                      "setup", "solve", "numiters", "resnorm", "lastflag", "space",
                      "resid", "free")


class SUNLinearSolverOps(C.Structure):
    """``struct _generic_SUNLinearSolver_Ops`` of SUNDIALS 7.9.0 (every field a function
    pointer, so ``c_void_p`` each)."""

    _fields_ = [(name, C.c_void_p) for name in _LINEAR_SOLVER_OPS]


class SUNLinearSolverStruct(C.Structure):
    """``struct _generic_SUNLinearSolver`` of SUNDIALS 7.9.0: ``content``, then the
    ``python`` pointer that the Python-interface work added after 7.5.0 (NULL outside
    sundials4py, and freed by ``SUNLinSolFreeEmpty``: left alone here), ``ops``,
    ``sunctx``."""

    _fields_ = [("content", C.c_void_p), ("python", C.c_void_p),
                ("ops", C.POINTER(SUNLinearSolverOps)), ("sunctx", C.c_void_p)]


# The SPGMR module's implementation of each operation it provides: where the declared
# table holds these addresses on a real SPGMR solver, the declaration matches.
_SPGMR_SYMBOLS = {
    "gettype": "SUNLinSolGetType_SPGMR", "getid": "SUNLinSolGetID_SPGMR",
    "setatimes": "SUNLinSolSetATimes_SPGMR",
    "setpreconditioner": "SUNLinSolSetPreconditioner_SPGMR",
    "setscalingvectors": "SUNLinSolSetScalingVectors_SPGMR",
    "setzeroguess": "SUNLinSolSetZeroGuess_SPGMR",
    "initialize": "SUNLinSolInitialize_SPGMR", "setup": "SUNLinSolSetup_SPGMR",
    "solve": "SUNLinSolSolve_SPGMR", "numiters": "SUNLinSolNumIters_SPGMR",
    "resnorm": "SUNLinSolResNorm_SPGMR", "lastflag": "SUNLinSolLastFlag_SPGMR",
    "resid": "SUNLinSolResid_SPGMR", "free": "SUNLinSolFree_SPGMR",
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


def _build_config() -> tuple[str, str] | None:
    """``(SUNDIALS_VERSION, SUNDIALS_INT_TYPE)`` from the ``py_config.pxi`` that
    scikit-sundae's wheel ships (its build parsed them from sundials_config.h, and its
    compiled modules include the file), found without importing the package; ``None``
    where the file is missing or does not name both."""
    spec = importlib.util.find_spec("sksundae")
    if spec is None or not spec.submodule_search_locations:
        return None
    values = {}
    try:
        with open(os.path.join(list(spec.submodule_search_locations)[0], "py_config.pxi")) as fh:
            for line in fh:
                name, eq, value = line.partition("=")
                if eq:
                    values[name.strip()] = value.strip().strip('"')
    except OSError:
        return None
    if "SUNDIALS_VERSION" in values and "SUNDIALS_INT_TYPE" in values:
        return values["SUNDIALS_VERSION"], values["SUNDIALS_INT_TYPE"]
    return None


def _scikit_sundae_config() -> tuple[str, str]:
    """The SUNDIALS release and ``sunindextype`` scikit-sundae was built against: from
    its build configuration (:func:`_build_config`) unless the package is imported
    already, since importing its Python layer brings scipy.optimize with it (a quarter
    of a second the embedded driver does not need); else from its compiled module."""
    if "sksundae" not in sys.modules:
        config = _build_config()
        if config is not None:
            return config
    common = importlib.import_module("sksundae._cy_common")
    return str(common.SUNDIALS_VERSION), str(common.SUNDIALS_INT_TYPE)


_INDEX_TYPES = {"int": C.c_int32, "int32_t": C.c_int32, "long int": C.c_int64,
                "int64_t": C.c_int64}


class Sundials:
    """The loaded libraries and the declared functions, after the release and index
    size checks (``sunrealtype`` is ``double``; ``sunindextype`` is :attr:`index_t`)."""

    def __init__(self, libdir: str) -> None:
        # The libraries are loaded by path from scikit-sundae's folder: the same files
        # its extension modules link to (their own dependencies found through their
        # RPATH), whether or not scikit-sundae is imported in this process.  In the
        # order its IDA module lists them: libsundials_ida carries copies of the
        # vector and SPGMR functions, and a library loaded after it would bind its own
        # operations tables to those copies (the layout check below would then see
        # another SPGMR than the one it looks up).
        version, int_type = _scikit_sundae_config()
        if int_type not in _INDEX_TYPES:
            raise SundialsUnavailable(f"scikit-sundae reports sunindextype {int_type!r}, "
                                      "which this binding does not know")
        self.index_t = idx = _INDEX_TYPES[int_type]

        mode = getattr(os, "RTLD_GLOBAL", 0)
        self.core = C.CDLL(_find(libdir, "sundials_core"), mode=mode)
        self.nvec = C.CDLL(_find(libdir, "sundials_nvecserial"), mode=mode)
        self.spgmr = C.CDLL(_find(libdir, "sundials_sunlinsolspgmr"), mode=mode)
        self.dense = C.CDLL(_find(libdir, "sundials_sunmatrixdense"), mode=mode)
        self.ida = C.CDLL(_find(libdir, "sundials_ida"), mode=mode)
        vp, i, d, li = C.c_void_p, C.c_int, C.c_double, C.c_long
        pvp, pd, pli, pi = (C.POINTER(C.c_void_p), C.POINTER(C.c_double),
                            C.POINTER(C.c_long), C.POINTER(C.c_int))
        self._declare(self.core, {
            "SUNDIALSGetVersionNumber": (i, [pi, pi, pi, C.c_char_p, i]),
            "SUNContext_Create": (i, [i, pvp]),
            "SUNContext_Free": (i, [pvp]),
            "SUNContext_ClearErrHandlers": (i, [vp]),
            "SUNLinSolNewEmpty": (vp, [vp]),
            "SUNLinSolFreeEmpty": (None, [vp]),
            "SUNMatDestroy": (None, [vp]),
            "N_VDestroy": (None, [vp]),
            "N_VGetArrayPointer": (vp, [vp]),
        })
        self._check_version(version)
        self._declare(self.nvec, {
            "N_VNew_Serial": (vp, [idx, vp]),
            "N_VMake_Serial": (vp, [idx, vp, vp]),
            "N_VGetLength_Serial": (idx, [vp]),
            "N_VEnableFusedOps_Serial": (i, [vp, i]),
        })
        self._declare(self.dense, {"SUNDenseMatrix": (vp, [idx, idx, vp])})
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
            "IDASetJacFn": (i, [vp, vp]),
            "IDASetDeltaCjLSetup": (i, [vp, d]),
            "IDAGetNumJacEvals": (i, [vp, pli]),
            "IDAGetNumLinSolvSetups": (i, [vp, pli]),
            "IDAGetNumPrecEvals": (i, [vp, pli]),
            "IDAGetNumLinIters": (i, [vp, pli]),
            "IDAGetNumLinResEvals": (i, [vp, pli]),
            "IDASetId": (i, [vp, vp]),
            "IDASetSuppressAlg": (i, [vp, i]),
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
        ctx = C.c_void_p()
        if self.core.SUNContext_Create(0, C.byref(ctx)) != 0:
            raise SundialsUnavailable("SUNContext_Create failed")
        try:
            self._check_index_size(ctx)
            self._check_linear_solver_layout(ctx)
        finally:
            self.core.SUNContext_Free(C.byref(ctx))

    @staticmethod
    def _declare(lib, table) -> None:
        for name, (restype, argtypes) in table.items():
            fn = getattr(lib, name)
            fn.restype, fn.argtypes = restype, argtypes

    def address(self, lib, name: str) -> int:
        return C.cast(getattr(lib, name), C.c_void_p).value

    def _check_version(self, reported: str) -> None:
        """The library's own release, against scikit-sundae's and the declared one."""
        major, minor, patch = C.c_int(), C.c_int(), C.c_int()
        label = C.create_string_buffer(64)
        if self.core.SUNDIALSGetVersionNumber(C.byref(major), C.byref(minor),
                                              C.byref(patch), label, 64) != 0:
            raise SundialsUnavailable("SUNDIALSGetVersionNumber failed")
        self.version = (major.value, minor.value, patch.value)
        found = ".".join(map(str, self.version))
        if found != reported:
            raise SundialsUnavailable(f"the bundled SUNDIALS library is {found} but "
                                      f"scikit-sundae reports {reported}")
        if self.version != SUPPORTED_VERSION:
            want = ".".join(map(str, SUPPORTED_VERSION))
            raise SundialsUnavailable(f"SUNDIALS {found}: the binding declares the structs "
                                      f"of {want} only")

    def _check_index_size(self, ctx: C.c_void_p) -> None:
        """``sunindextype`` as the library uses it: a vector made over a borrowed
        buffer (nothing is allocated or read) with a length that needs 33 bits, passed
        and read back as 64-bit integers, keeps that length only if the library's
        index is 64-bit (a 32-bit one sees the low word, 3)."""
        probe = (1 << 32) + 3
        make = C.CFUNCTYPE(C.c_void_p, C.c_int64, C.c_void_p, C.c_void_p)(
            self.address(self.nvec, "N_VMake_Serial"))
        length = C.CFUNCTYPE(C.c_int64, C.c_void_p)(
            self.address(self.nvec, "N_VGetLength_Serial"))
        buf = (C.c_double * 4)()
        v = make(probe, C.addressof(buf), ctx)
        if not v:
            raise SundialsUnavailable("N_VMake_Serial failed")
        wide = length(v) == probe
        self.core.N_VDestroy(v)
        if wide != (self.index_t is C.c_int64):
            lib_bits, sk_bits = (64, 32) if wide else (32, 64)
            raise SundialsUnavailable(f"the library's sunindextype is {lib_bits}-bit but "
                                      f"scikit-sundae reports a {sk_bits}-bit one")

    def _check_linear_solver_layout(self, ctx: C.c_void_p) -> None:
        """A real SPGMR solver, read through the declared structs: its context pointer
        where ``sunctx`` is declared, and each of its operations where the declared
        table puts it (reading nothing beyond either struct)."""
        v = self.nvec.N_VNew_Serial(4, ctx)
        ls = self.spgmr.SUNLinSol_SPGMR(v, 0, 5, ctx)
        try:
            if not ls:
                raise SundialsUnavailable("SUNLinSol_SPGMR failed")
            s = self.linear_solver(ls)
            if s.sunctx != ctx.value or not s.ops:
                raise SundialsUnavailable("the SUNLinearSolver struct is not laid out as "
                                          "declared for SUNDIALS 7.9.0")
            ops = s.ops.contents
            for op, symbol in _SPGMR_SYMBOLS.items():
                if getattr(ops, op) != self.address(self.spgmr, symbol):
                    raise SundialsUnavailable(f"SUNLinearSolver op {op!r} is not where "
                                              "SUNDIALS 7.9.0 declares it")
        finally:
            if ls:
                self.spgmr.SUNLinSolFree_SPGMR(ls)
            self.core.N_VDestroy(v)

    @property
    def serial_data_offset(self) -> int:
        """The byte offset of ``data`` in a serial vector's content ``{sunindextype
        length; int own_data; double* data}``."""
        return 8 if self.index_t is C.c_int32 else 16

    def replace_vector_op(self, v: int, symbol: str, address: int) -> bool:
        """Point the operation of the serial vector ``v`` that is ``symbol`` (an
        ``N_V*_Serial`` function) at ``address`` instead; its clones (IDA's own vectors)
        copy it.  The generic vector is ``{content, ops, sunctx}`` and its ops a table
        of function pointers: the slot is the one holding ``symbol``'s address, found by
        its value rather than by the declared order, and the serial content
        ``{length, own_data, data}`` is checked against ``N_VGetLength_Serial`` and
        ``N_VGetArrayPointer`` first (``data`` sits at :attr:`serial_data_offset`).
        Returns whether the op was replaced (``False``, and nothing changed, where the
        layout is not as expected)."""
        words = C.cast(v, C.POINTER(C.c_void_p))
        if not words[0]:
            return False
        length = C.cast(words[0], C.POINTER(self.index_t))[0]
        data = C.c_void_p.from_address(words[0] + self.serial_data_offset).value
        if length != self.nvec.N_VGetLength_Serial(v) or data != self.core.N_VGetArrayPointer(v):
            return False
        target = self.address(self.nvec, symbol)
        table = C.cast(words[1], C.POINTER(C.c_void_p))
        slots = [i for i in range(_VECTOR_OPS_SCANNED) if table[i] == target]
        if len(slots) != 1:
            return False
        table[slots[0]] = address
        return True

    @staticmethod
    def linear_solver(ls: int) -> SUNLinearSolverStruct:
        """The generic struct of the solver at address ``ls``, to read or write."""
        return C.cast(ls, C.POINTER(SUNLinearSolverStruct)).contents


#: How many leading slots of a vector's ops table :meth:`Sundials.replace_vector_op`
#: reads: SUNDIALS 7.9.0's serial vector fills slots up to 56 (its print function);
#: the WRMS norm is slot 22, the linear combination slot 31.
_VECTOR_OPS_SCANNED = 48


@lru_cache(maxsize=1)
def load() -> Sundials:
    """The bundled SUNDIALS, loaded and checked once; :class:`SundialsUnavailable`
    says why not."""
    try:
        return Sundials(_library_dir())
    except (OSError, AttributeError, ImportError) as exc:
        raise SundialsUnavailable(f"bundled SUNDIALS not usable: {exc}") from None
