"""Compiled code kept as shared libraries, so that a process whose code is cached loads
it without numba.

numba compiles kelvinnet's callbacks and kernels, and its disk cache spares a fresh
process the compile but not numba itself: importing it and setting up its CPU target
cost more than the whole solve of a small scene (``benchmarks/compile_floor.py``).  So
each compiled entry point is also written out once as a shared library, from the very
LLVM module numba built (the same optimized code, emitted position-independent and
linked by the system's C compiler), under :func:`kelvinnet.cache.cache_dir`; a later
process finds it by a key computed without numba and opens it with :mod:`ctypes`.

A library's key covers what its code depends on: the caller's key (which kernel, its
compile-time constants, the printed source of a link law), every kelvinnet source that
uses numba (:func:`kelvinnet.cache._compiled_sources_stamp`), numba's, llvmlite's and
numpy's releases and numba's settings (``NUMBA_*``), the Python ABI and this machine's
CPU (the code uses its instruction set).

Where no library can be made (no C compiler, a link that fails, or
``KELVINNET_NATIVE=0``) numba's own compiled code is used as before, and
:func:`unavailable` says why; results are the same either way (the same machine code
from the same module, which the tests check bit for bit).

Two kinds of entry points:

- :func:`cfunc`: a numba ``cfunc`` SUNDIALS calls by address;
- :func:`kernel`: an ``njit`` function Python calls, through a cfunc that takes its
  arguments from one int64 block (arrays as address and shape), which the C side of
  the library (``native_shim.c``) fills from the Python arguments.

What this takes from numba beyond its public API: a cfunc's linked LLVM module
(``cfunc._library._final_module``, the module ``inspect_llvm()`` prints) and, for a
cfunc numba loaded from its own cache, ``_compile_uncached()`` to build it again.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass, replace
from functools import lru_cache
from importlib.util import find_spec
from pathlib import Path
from typing import Callable

import numpy as np

from .cache import _compiled_sources_stamp, _root

__all__ = ["cfunc", "kernel", "unavailable", "capsule_address", "lapack_address", "voidptr",
           "Compiled", "Kernel", "NativeKernelError"]

#: The environment variable that turns the shared libraries off (``0``).
NATIVE_ENV = "KELVINNET_NATIVE"
#: The C compiler that links them (default: ``cc``).
CC_ENV = "KELVINNET_CC"
#: Every library's exported entry point, whatever numba named the function.
ENTRY = "kelvinnet_entry"


class NativeKernelError(RuntimeError):
    """Compiled code raised an exception (as numba's would, for example a division by
    zero in integer arithmetic)."""


#: The C side of every library (``native_shim.c``, beside this file): what numba's
#: code calls besides the Python C API, and the kernels' call from Python.
_SHIM = (Path(__file__).resolve().parent / "native_shim.c").read_text()


@dataclass(frozen=True)
class Compiled:
    """A compiled entry point: its ``address``, and ``origin``, ``"native"`` (a shared
    library) or ``"numba"``; ``keep`` holds what must stay alive while it may be
    called (the library, or numba's cfunc)."""

    address: int
    origin: str
    keep: object
    #: its C prototype (a :func:`ctypes.CFUNCTYPE`), where the caller gave one
    prototype: object = None

    @property
    def ctypes(self):
        """The entry point as a ctypes function (as numba's ``cfunc.ctypes``), for
        calling it from Python in tests and diagnostics."""
        if self.prototype is None:
            raise TypeError("this entry point was requested without its C prototype")
        return self.prototype(self.address)


@lru_cache(maxsize=1)
def _machine() -> str:
    """This machine's instruction set as the compiled code depends on it: the CPU's
    model and flags (Linux), else what :mod:`platform` says."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as fh:
            lines = [ln for ln in fh.read().split("\n\n")[0].splitlines()
                     if ln.split(":")[0].strip() in ("vendor_id", "model name", "flags",
                                                     "Features", "CPU part")]
        if lines:
            return platform.machine() + "\n" + "\n".join(lines)
    except OSError:
        pass
    return f"{platform.machine()} {platform.processor()}"


def _release(package: str) -> str:
    """A package's release, from its version file, found and not imported."""
    spec = find_spec(package)
    if spec is None or not spec.submodule_search_locations:
        return "?"
    path = Path(list(spec.submodule_search_locations)[0]) / "_version.py"
    return path.read_text() if path.exists() else "?"


@lru_cache(maxsize=1)
def _stamp() -> str:
    """Everything a library depends on besides its own key."""
    numba_env = sorted((k, v) for k, v in os.environ.items() if k.startswith("NUMBA_"))
    parts = (_compiled_sources_stamp(), _release("numba"), _release("llvmlite"),
             np.__version__, repr(numba_env), sys.version, sys.platform, _machine(), _SHIM)
    return hashlib.sha256("\0".join(parts).encode()).hexdigest()


def _path(kind: str, key: tuple) -> Path:
    digest = hashlib.sha256(f"{kind}\0{key!r}\0{_stamp()}".encode()).hexdigest()[:32]
    return _root() / "native" / f"{kind}-{digest}.so"


_REASON: list[str] = []  # why a library could not be made, the first time


def unavailable() -> str | None:
    """Why numba's own code is used rather than shared libraries (``None`` when every
    entry point this process asked for came from one)."""
    if os.environ.get(NATIVE_ENV, "1") == "0":
        return f"{NATIVE_ENV}=0"
    return _REASON[0] if _REASON else None


def _load(path: Path) -> tuple[ctypes.CDLL, int]:
    """The library at ``path`` and its entry point's address (an :class:`OSError` if
    it does not load: a symbol it needs, say)."""
    lib = ctypes.CDLL(str(path))
    return lib, ctypes.cast(getattr(lib, ENTRY), ctypes.c_void_p).value


def _try_load(path: Path) -> tuple[ctypes.CDLL, int] | None:
    try:
        return _load(path) if path.exists() else None
    except (OSError, AttributeError):
        return None  # made again


@lru_cache(maxsize=1)
def _target_machine():
    import llvmlite.binding as llvm

    llvm.initialize_native_target()
    llvm.initialize_native_asmprinter()
    target = llvm.Target.from_default_triple()
    # numba's own settings (numba.core.codegen), but position-independent code, which
    # a shared library needs
    from numba.core import config
    return target.create_target_machine(
        cpu=config.CPU_NAME or llvm.get_host_cpu_name(),
        features=config.CPU_FEATURES or llvm.get_host_cpu_features().flatten(),
        opt=config.OPT if isinstance(config.OPT, int) else 3, reloc="pic",
        codemodel="default")


def _module(cf):
    """A copy of the LLVM module numba built for the cfunc ``cf``, and its entry
    point's name: compiled again when numba loaded ``cf`` from its disk cache (the
    cache holds machine code only)."""
    if cf.cache_hits:
        cres = cf._compile_uncached()
        return cres.library._final_module.clone(), cres.fndesc.llvm_cfunc_wrapper_name
    return cf._library._final_module.clone(), cf.native_name


def _shim_object(cc: str, folder: Path) -> Path:
    """:data:`_SHIM` compiled once (position-independent), for every library's link."""
    digest = hashlib.sha256((_SHIM + cc + _machine()).encode()).hexdigest()[:16]
    path = folder / f"shim-{digest}.o"
    if not path.exists():
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=folder) as tmp:
            (Path(tmp) / "shim.c").write_text(_SHIM)
            _run([cc, "-c", "-fPIC", "-O2", "-o", "shim.o", "shim.c"], tmp)
            os.replace(Path(tmp) / "shim.o", path)
    return path


def _run(command: list[str], cwd: str) -> None:
    run = subprocess.run(command, cwd=cwd, capture_output=True, text=True)
    if run.returncode != 0:
        raise OSError(f"{command[0]} failed to build a compiled kernel's library: "
                      f"{run.stderr.strip()[:400]}")


def _write_library(path: Path, cf, cc: str) -> None:
    """``cf``'s module as a shared library at ``path``: its entry point renamed
    :data:`ENTRY`, everything else local to the library, and the library's own
    references bound to itself (``-Bsymbolic``: never to a same-named symbol another
    library in the process exports)."""
    module, name = _module(cf)
    entry = module.get_function(name)
    for fn in module.functions:
        if not fn.is_declaration and fn.name != entry.name:
            fn.linkage = "internal"
    for gv in module.global_variables:
        if not gv.is_declaration:
            gv.linkage = "internal"
    entry.name = ENTRY
    obj = _target_machine().emit_object(module)
    shim = _shim_object(cc, path.parent)
    with tempfile.TemporaryDirectory(dir=path.parent) as tmp:
        (Path(tmp) / "entry.o").write_bytes(obj)
        _run([cc, "-shared", "-Wl,-Bsymbolic", "-o", "lib.so", "entry.o", str(shim)], tmp)
        # renamed into place: a concurrent process never opens half a library
        os.replace(Path(tmp) / "lib.so", path)


_NO_COMPILER: list[str] = []


def _compiler() -> str:
    """The C compiler that links the libraries; an :class:`OSError` without one (then
    asked once per process: every later library would fail the same way)."""
    if _NO_COMPILER:
        raise OSError(_NO_COMPILER[0])
    cc = os.environ.get(CC_ENV) or "cc"
    if shutil.which(cc) is None:
        _NO_COMPILER.append(f"no C compiler {cc!r} on the PATH (set {CC_ENV})")
        raise OSError(_NO_COMPILER[0])
    return cc


def cfunc(kind: str, key: tuple, build: Callable[[], object], prototype=None) -> Compiled:
    """The entry point ``build()`` compiles (a numba ``cfunc``), from its shared library
    when one exists for ``(kind, key)``; else compiled by numba and, where it can be,
    written as that library for the next process.  ``key`` (its ``repr``) must name
    everything the code depends on that :func:`_stamp` does not cover; ``prototype``
    (a :func:`ctypes.CFUNCTYPE`) gives the result its ``.ctypes``."""
    return _cached(kind, key, build, prototype)


_MEMO: dict[tuple, Compiled] = {}


def _make_library(path: Path, cf, kind: str) -> tuple[ctypes.CDLL, int]:
    """``cf``'s library written at ``path`` and loaded (as :func:`_load`), or an
    :class:`OSError`.  A library that is made but does not load (its code needs numba's
    runtime: an allocation) would not load the next time either, so a marker beside it
    says so, and later processes run numba's code without making it again; a missing
    compiler or a failed link leaves none (the machine may have a compiler next
    time)."""
    failed = path.with_suffix(".failed")
    if failed.exists():
        raise OSError(failed.read_text())
    _write_library(path, cf, _compiler())
    try:
        return _load(path)
    except OSError as exc:
        message = f"the library for {kind} does not load: {exc}"
        try:
            failed.write_text(message)
        except OSError:
            pass  # a read-only cache: this process's reason all the same
        raise OSError(message) from exc


def _cached(kind: str, key: tuple, build: Callable[[], object], prototype=None) -> Compiled:
    memo = (kind, key)
    hit = _MEMO.get(memo)
    if hit is not None:
        return hit
    found = None
    if os.environ.get(NATIVE_ENV, "1") != "0":
        path = _path(kind, key)
        found = _try_load(path)
    if found is not None:
        out = Compiled(found[1], "native", found[0])
    else:
        cf = build()
        if os.environ.get(NATIVE_ENV, "1") != "0":
            try:
                found = _make_library(path, cf, kind)
            except Exception as exc:  # no compiler, a failed link: numba's code it is
                if not _REASON:
                    _REASON.append(f"OSError: {exc}" if isinstance(exc, OSError)
                                   else f"{type(exc).__name__}: {exc}")
        out = (Compiled(found[1], "native", found[0]) if found is not None
               else Compiled(cf.address, "numba", cf))
    out = replace(out, prototype=prototype)
    _MEMO[memo] = out
    return out


def capsule_address(module, name: str) -> int:
    """The address of the C function ``name`` a Cython module exports (its
    ``__pyx_capi__``: scipy's ``cython_blas`` and ``cython_lapack``)."""
    capsule = module.__pyx_capi__[name]
    get = ctypes.pythonapi.PyCapsule_GetPointer
    get.restype, get.argtypes = ctypes.c_void_p, [ctypes.py_object, ctypes.c_char_p]
    cname = ctypes.pythonapi.PyCapsule_GetName
    cname.restype, cname.argtypes = ctypes.c_char_p, [ctypes.py_object]
    return get(capsule, cname(capsule))


@lru_cache(maxsize=None)
def lapack_address(name: str) -> int:
    """The address of scipy's LAPACK routine ``name`` (``"dpbtrs"``): from the OpenBLAS
    that scipy's wheel bundles (its symbols are named ``scipy_<name>_``), opened by
    path so that a process needs no ``scipy.linalg`` (a tenth of a second to import);
    where that library or symbol is not there, from ``scipy.linalg.cython_lapack``,
    which calls the same routine."""
    spec = find_spec("scipy")
    if spec is not None and spec.submodule_search_locations:
        libs = Path(list(spec.submodule_search_locations)[0]).parent / "scipy.libs"
        for path in sorted(libs.glob("libscipy_openblas*.so*")):
            try:
                fn = getattr(ctypes.CDLL(str(path)), f"scipy_{name}_")
            except (OSError, AttributeError):
                continue
            return ctypes.cast(fn, ctypes.c_void_p).value
    from scipy.linalg import cython_lapack

    return capsule_address(cython_lapack, name)


# -- kernels Python calls ----------------------------------------------------------------
_DTYPES = {"f8": np.float64, "i8": np.int64, "i4": np.int32, "u1": np.uint8,
           "b1": np.bool_}


def _parse(spec: str) -> list[tuple[str, int]]:
    """``"f8[:,:] i8 f8"``: each argument's dtype and dimension (0 for a scalar)."""
    out = []
    for item in spec.split():
        dtype, _, dims = item.partition("[")
        if dtype not in _DTYPES:
            raise ValueError(f"spec: unknown dtype {dtype!r} in {spec!r}")
        out.append((dtype, dims.count(":") if dims else 0))
    return out


def _trampoline_source(args: list[tuple[str, int]], returns: str) -> str:
    """A cfunc taking ``args`` from one int64 block (an array as its address then its
    shape; an integer as itself; a float by its bits) and returning ``fn``'s result."""
    lines = ["def make(fn, numba, np, types, voidptr):",
             "    @numba.cfunc(types.{}(types.voidptr), nopython=True)".format(
                 "float64" if returns == "f8" else "int64"),
             "    def entry(blk):",
             f"        B = numba.carray(blk, ({_block_size(args)},), np.int64)",
             f"        F = numba.carray(blk, ({_block_size(args)},), np.float64)"]
    names, slot = [], 0
    for i, (dtype, ndim) in enumerate(args):
        if ndim:
            shape = ", ".join(f"B[{slot + 1 + d}]" for d in range(ndim))
            lines.append(f"        a{i} = numba.carray(voidptr(B[{slot}]), ({shape},), "
                         f"np.{np.dtype(_DTYPES[dtype]).name})")
            slot += 1 + ndim
        else:
            block = "F" if dtype == "f8" else "B"  # a float by its bits
            lines.append(f"        a{i} = {block}[{slot}]")
            slot += 1
        names.append(f"a{i}")
    call = f"fn({', '.join(names)})"
    lines += ([f"        {call}", "        return 0"] if returns == "none"
              else [f"        return {call}"])
    lines.append("    return entry")
    return "\n".join(lines) + "\n"


@lru_cache(maxsize=1)
def voidptr():
    """A numba intrinsic: an integer address as a ``void*`` (imports numba; one object
    for every module whose compiled code takes arrays by address)."""
    from numba import types
    from numba.core import cgutils
    from numba.extending import intrinsic

    @intrinsic
    def voidptr(typingctx, addr):
        if not isinstance(addr, types.Integer):
            return None

        def codegen(context, builder, signature, args):
            return builder.inttoptr(args[0], cgutils.voidptr_t)

        return types.voidptr(addr), codegen

    return voidptr


def _block_size(args) -> int:
    return max(1, sum(1 + ndim if ndim else 1 for _, ndim in args))


class Kernel:
    """A compiled function Python calls with numpy arrays and numbers, as declared by
    its ``spec`` (every array C-contiguous, of the declared dtype and dimension:
    anything else is a :class:`TypeError`, never a copy the kernel would write into)."""

    def __init__(self, kind: str, key: tuple, spec: str, returns: str,
                 build: Callable[[], object]):
        self._args = _parse(spec)
        self._returns = returns
        self._n = _block_size(self._args)
        if len(self._args) > 32 or self._n > 64:  # kelvinnet_call's fixed arrays
            raise ValueError(f"spec: at most 32 arguments in 64 slots, not {spec!r}")
        self._lib = None
        self._fn = None
        self._njit = None
        self.origin = None
        self._kind, self._key, self._build = kind, key, build

    def prepare(self) -> None:
        """Load (or compile) the kernel now rather than at its first call."""
        if self.origin is not None:
            return
        if os.environ.get(NATIVE_ENV, "1") == "0":
            self._njit, self.origin = self._build(), "numba"
            return
        src = _trampoline_source(self._args, self._returns)

        def build():
            import numba
            from numba import types

            ns: dict = {"__name__": f"kelvinnet.native.{self._kind}"}
            exec(compile(src, f"<kelvinnet kernel {self._kind}>", "exec"), ns)
            self._njit = self._build()
            return ns["make"](self._njit, numba, np, types, voidptr())

        compiled = cfunc(self._kind, (self._key, src), build)
        if compiled.origin == "native":
            self._lib = compiled.keep
            # the same library again, as one whose functions hold the GIL; its
            # kelvinnet_function makes the builtin function that calls the kernel
            make = ctypes.PyDLL(self._lib._name, handle=self._lib._handle).kelvinnet_function
            make.argtypes, make.restype = (ctypes.py_object,), ctypes.py_object
            spec = "".join({"f8": "d", "i8": "l", "i4": "i", "u1": "B", "b1": "?"}[dtype]
                           + str(ndim) for dtype, ndim in self._args)
            self._fn = make((spec.encode(), self._kind.encode(),
                             {"none": 0, "i8": 1, "f8": 2}[self._returns]))
        else:
            self._njit = self._njit if self._njit is not None else self._build()
        self.origin = compiled.origin

    def __call__(self, *values):
        if self._fn is None:
            self.prepare()
            if self._fn is None:
                return self._njit(*values)
        try:
            return self._fn(*values)
        except TypeError:  # an argument's type or layout (kn_call's check)
            raise
        except Exception as exc:  # what the compiled code raised
            raise NativeKernelError(f"the compiled kernel {self._kind} raised an exception: "
                                    f"{exc}") from exc


def kernel(kind: str, key: tuple, spec: str, returns: str,
           build: Callable[[], object]) -> Kernel:
    """A :class:`Kernel` for the njit function ``build()`` returns, called with the
    arguments ``spec`` declares (``"f8[:,:] i8"``) and returning ``returns`` (``"i8"``,
    ``"f8"`` or ``"none"``); ``(kind, key)`` as for :func:`cfunc`.  Nothing is compiled
    or loaded before its first call."""
    if returns not in ("i8", "f8", "none"):
        raise ValueError(f"returns: 'i8', 'f8' or 'none', not {returns!r}")
    return Kernel(kind, key, spec, returns, build)
