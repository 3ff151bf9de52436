"""Compiled code as shared libraries (:mod:`kelvinnet.native`): the same results as
numba's own code, bit for bit; a process whose libraries exist loads them without
compiling (and, on the paper's green scene, without importing numba); numba's code
where no library can be made, with the reason; an exception in compiled code raised
in Python, not lost."""

import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from kelvinnet import native
from kelvinnet.solvers.sundials import embedded

SRC = Path(__file__).resolve().parent.parent / "src"

CHILD = textwrap.dedent(r"""
    import json, sys
    sys.path.insert(0, sys.argv[1])
    import kelvinnet as kn
    scenes = {
        "green": kn.Scene(kn.lattice(5, 5), kn.Prony.paper(), kn.OnOff(0.02, 0.0, 4.0),
                          strain="green", t_end=8.0),
        "linear": kn.Scene(kn.lattice(5, 5), kn.Prony.paper(), kn.OnOff(0.02, 0.0, 4.0),
                           t_end=8.0),
        "cosine": kn.Scene(kn.lattice(4, 4), kn.Prony.paper(), kn.Cosine(0.01, 1.0),
                           strain="green", t_end=3.0),
        "lattice3d": kn.Scene(kn.lattice3d(3, 3, 3), kn.Prony.paper(), kn.Step(0.01),
                              strain="green", t_end=2.0),
    }
    out = {}
    for name in sys.argv[2].split(","):
        sol = kn.solve(scenes[name], rtol=1e-7)
        out[name] = {"steps": int(sol.stats.steps),
                     "linsolver": sol.stats.extra["linsolver"],
                     "compiled": sol.stats.extra.get("compiled_code"),
                     "response": [float(v).hex() for v in sol.response],
                     "strain": [float(v).hex() for v in sol.strain[-1]]}
    out["numba imported"] = "numba" in sys.modules
    out["scipy.sparse imported"] = "scipy.sparse" in sys.modules
    print(json.dumps(out))
""")


def _child(scenes: str, cache: Path, **env) -> dict:
    run = subprocess.run([sys.executable, "-c", CHILD, str(SRC), scenes], capture_output=True,
                         text=True, env=dict(os.environ, KELVINNET_CACHE_DIR=str(cache), **env))
    assert run.returncode == 0, run.stderr[-3000:]
    return json.loads(run.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def cache(tmp_path_factory) -> Path:
    """One cache for this module's processes (numba's code and the libraries)."""
    return tmp_path_factory.mktemp("native-cache")


def test_libraries_give_numbas_results_bit_for_bit_and_a_warm_process_imports_no_numba(cache):
    """The first process compiles with numba and writes the libraries; a second loads
    them; a third runs numba's own code (``KELVINNET_NATIVE=0``).  Every scene takes
    the same steps with the same response and fields to the last bit, on the band
    (2-D) and the supernodal Cholesky (3-D), affine and Green links, and a load the
    callbacks evaluate by their own cfunc (a cosine)."""
    names = "green,linear,cosine,lattice3d"
    first = _child(names, cache)
    second = _child(names, cache)
    numba_only = _child(names, cache, KELVINNET_NATIVE="0")
    for name in names.split(","):
        assert first[name]["linsolver"] == "embedded", name
        assert first[name]["compiled"] == "native" == second[name]["compiled"], name
        assert numba_only[name]["compiled"] == "numba (KELVINNET_NATIVE=0)", name
        for key in ("steps", "response", "strain"):
            assert first[name][key] == second[name][key] == numba_only[name][key], (name, key)
    green = _child("green", cache)
    assert green["green"]["compiled"] == "native" and green["numba imported"] is False
    # nor scipy.sparse, on the band's path (the banded assembly's matrices are numpy's)
    assert green["green"]["linsolver"] == "embedded" and green["scipy.sparse imported"] is False


def test_a_process_without_a_c_compiler_runs_numbas_code_and_says_why(cache):
    """No compiler (``KELVINNET_CC`` names none), and no library for this scene yet
    (the module's cache copied without its libraries, so numba's own cache spares the
    compile): numba's code, numba's result, and the reason in the stats."""
    fresh = cache.parent / "no-cc-cache"
    shutil.copytree(cache, fresh, ignore=shutil.ignore_patterns("native"), dirs_exist_ok=True)
    first = _child("linear", fresh, KELVINNET_NATIVE="0")
    run = _child("linear", fresh, KELVINNET_CC="/nonexistent/cc")
    assert run["linear"]["compiled"].startswith("numba (OSError: no C compiler")
    assert run["linear"]["response"] == first["linear"]["response"]
    assert not list((fresh / "native").glob("*.so")) if (fresh / "native").exists() else True


def _kernel(kind, spec, returns, fn_source):
    def build():
        import numba
        ns = {"__name__": "test_native_kernels"}
        exec(fn_source, ns)
        return numba.njit(ns["f"])
    return native.kernel(kind, (fn_source,), spec, returns, build)


def test_a_kernel_takes_arrays_and_numbers_and_returns_its_value():
    """Every argument kind through the block: 1-D and 2-D arrays (written in place),
    integers and floats; an integer and a float result."""
    k = _kernel("test_axpy", "f8[:,:] f8[:] i8 f8", "f8", textwrap.dedent("""
        def f(A, x, j, a):
            s = 0.0
            for i in range(x.shape[0]):
                A[j, i] += a * x[i]
                s += A[j, i]
            return s
    """))
    A, x = np.arange(6.0).reshape(2, 3), np.array([1.0, 2.0, 3.0])
    got = k(A, x, 1, 0.5)
    assert np.array_equal(A, [[0.0, 1.0, 2.0], [3.5, 5.0, 6.5]]) and got == 15.0
    n = _kernel("test_count", "i8[:] i8", "i8", "def f(v, t):\n    return (v > t).sum()\n")
    assert n(np.array([1, 5, 7, 2], dtype=np.int64), 3) == 2


def test_a_kernel_refuses_arrays_it_would_not_write_into():
    """A wrong dtype, a view that is not contiguous, a wrong dimension or count: a
    TypeError naming the kernel, never a copy the kernel would write into instead."""
    k = _kernel("test_fill", "f8[:]", "none", "def f(v):\n    v[:] = 1.0\n")
    v = np.zeros(6)
    k(v)
    assert np.array_equal(v, np.ones(6))
    for bad in (np.zeros(6, dtype=np.float32), np.zeros(12)[::2], np.zeros((2, 3))):
        with pytest.raises(TypeError, match="test_fill"):
            k(bad)
    with pytest.raises(TypeError, match="test_fill"):
        k(v, v)


@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
def test_an_exception_in_compiled_code_is_raised_in_python():
    """Integer division by zero raises ZeroDivisionError in numba's code; through a
    library it is a NativeKernelError (when the library exists; else numba's own),
    after the message numba's cfunc wrapper prints as an unraisable exception."""
    k = _kernel("test_divide", "i8 i8", "i8", "def f(a, b):\n    return a // b\n")
    assert k(7, 2) == 3
    with pytest.raises((native.NativeKernelError, ZeroDivisionError)):
        k(1, 0)
    if k.origin == "native":
        with pytest.raises(native.NativeKernelError, match="test_divide"):
            k(1, 0)
    assert k(9, 3) == 3  # and it still works afterwards


def test_an_existing_library_is_loaded_without_building():
    """A second request in a fresh memo (as a new process has) finds the library by its
    key and never calls ``build``; another key does."""
    def build():
        from kelvinnet.solvers.sundials import callbacks as cb
        return cb._trivial("zero")

    first = native.cfunc("trivial", ("zero",), build)
    if first.origin != "native":
        pytest.skip(f"no shared libraries here: {native.unavailable()}")
    memo = dict(native._MEMO)
    try:
        native._MEMO.clear()

        def refuse():
            raise AssertionError("build called although the library exists")

        again = native.cfunc("trivial", ("zero",), refuse)
        assert again.origin == "native"
        with pytest.raises(AssertionError, match="build called"):
            native.cfunc("trivial", ("zero", "another key"), refuse)
    finally:
        native._MEMO.clear()
        native._MEMO.update(memo)


def test_the_drivers_name_for_the_supernodal_kind_is_the_factorizations():
    from kelvinnet.assembly.sparse_ldl import SparseLDLPattern

    assert embedded.SUPERNODAL == SparseLDLPattern.kind


def test_the_entry_module_shadows_no_slot_of_the_parameter_block():
    """The driver reads the slots through ``entry`` (re-exported from ``layout``): a
    name of its own with a slot's name would silently move a slot."""
    import ast

    from kelvinnet.solvers.sundials import entry, layout

    tree = ast.parse(Path(entry.__file__).read_text())
    own = {t.id for n in ast.walk(tree) if isinstance(n, ast.Assign)
           for target in n.targets for t in ast.walk(target) if isinstance(t, ast.Name)}
    own |= {n.name for n in ast.walk(tree) if isinstance(n, ast.FunctionDef)}
    assert not own & set(layout.__all__)
    assert all(getattr(entry, name) is getattr(layout, name) for name in layout.__all__)


@pytest.mark.parametrize("nrhs", [None, 3])
def test_the_band_solve_calls_lapacks_dpbtrs_by_address(nrhs):
    """BandedCholesky.solve calls scipy's dpbtrs through its address (no scipy.linalg
    import): the same numbers as scipy's own wrapper of it, to the bit, for one and
    several right-hand sides, and the solution of the dense system."""
    from scipy.linalg import lapack

    from kelvinnet.assembly.factor import BandedCholesky

    rng = np.random.default_rng(7)
    n, kd = 40, 5
    A = np.zeros((n, n))
    for k in range(1, kd + 1):
        v = rng.standard_normal(n - k)
        A += np.diag(v, k) + np.diag(v, -k)
    A += np.diag(np.abs(A).sum(axis=1) + 1.0)
    ab = np.zeros((kd + 1, n))
    for j in range(n):
        for i in range(max(0, j - kd), j + 1):
            ab[kd + i - j, j] = A[i, j]
    c, info = lapack.dpbtrf(ab, lower=0)
    assert info == 0
    perm = rng.permutation(n)
    chol = BandedCholesky(np.ascontiguousarray(c.T), perm)
    b = rng.standard_normal(n if nrhs is None else (n, nrhs))
    got = chol.solve(b)
    x, info = lapack.dpbtrs(c, b[perm], lower=0)
    ref = np.empty_like(x)
    ref[perm] = x
    assert info == 0 and np.array_equal(got, ref)
    inv = np.argsort(perm)
    K = A[np.ix_(inv, inv)]  # the system whose permuted band was factorized
    assert np.allclose(K @ got, b, rtol=0, atol=1e-12)
    # A several-vector solve leaves the one-vector solve's integers saying one vector:
    # with four, dpbtrs would read and write past its scratch vector, and the first
    # column, the only one returned, would still be right.
    v = rng.standard_normal(n)
    chol.solve(rng.standard_normal((n, 4)))
    assert chol._ints[2] == 1
    assert np.allclose(K @ chol.solve(v), v, rtol=0, atol=1e-12)
    assert np.allclose(K @ chol.solve(b), b, rtol=0, atol=1e-12)


def test_a_kernel_takes_native_order_however_spelled_and_refuses_the_other():
    """An array numpy made from a ctypes buffer exports its format as ``'<d'`` (the
    driver's views of SUNDIALS' vectors are such arrays): the same float64; an array
    in the other byte order is refused."""
    import ctypes

    k = _kernel("test_double", "f8[:]", "none",
                "def f(v):\n    for i in range(v.shape[0]):\n        v[i] = 2.0 * v[i]\n")
    v = np.ctypeslib.as_array((ctypes.c_double * 4)(1.0, 2.0, 3.0, 4.0))
    assert memoryview(v).format in ("<d", "d")
    k(v)
    assert np.array_equal(v, [2.0, 4.0, 6.0, 8.0]) and k.origin == "native"
    other = ">" if sys.byteorder == "little" else "<"
    with pytest.raises(TypeError, match="test_double"):
        k(np.zeros(4, dtype=f"{other}f8"))


def test_a_kernel_that_allocates_runs_numbas_code_and_says_why(monkeypatch):
    """A library has none of numba's runtime: one whose code allocates (an array
    temporary) does not load, and numba's own code runs instead, with the reason."""
    monkeypatch.setattr(native, "_REASON", [])
    k = _kernel("test_alloc", "f8[:]", "none", "def f(v):\n    v[:] = 2.0 * v\n")
    v = np.arange(4.0)
    k(v)
    assert np.array_equal(v, [0.0, 2.0, 4.0, 6.0]) and k.origin == "numba"
    assert "does not load" in native.unavailable() and "NRT_" in native.unavailable()
    # a later process (this one without its memo) runs numba's code without making the
    # library again, for the same reason
    monkeypatch.setattr(native, "_REASON", [])
    monkeypatch.setattr(native, "_MEMO", {})

    def rebuilt(*args):
        raise AssertionError("the library was made again")
    monkeypatch.setattr(native, "_write_library", rebuilt)
    again = _kernel("test_alloc", "f8[:]", "none", "def f(v):\n    v[:] = 2.0 * v\n")
    again(v)
    assert np.array_equal(v, [0.0, 4.0, 8.0, 12.0]) and again.origin == "numba"
    assert "does not load" in native.unavailable() and "NRT_" in native.unavailable()
