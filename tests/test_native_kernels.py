"""The assembly's compiled kernels from their shared libraries (:mod:`kelvinnet.native`)
against numba's njit functions called directly, bit for bit.

The two run the same optimized code of the same LLVM module, so every output array and
every return value must be equal to the bit; what this checks is the way in (the
arguments packed into one block and unpacked by the trampoline, each in its declared
type), on 2-D and 3-D lattices and both strain measures.  Also: a library's kernel
refuses an argument of the wrong type or layout, and ``KELVINNET_NATIVE=0`` gives
numba's code and the same numbers.
"""

import shutil

import numpy as np
import pytest

import kelvinnet as kn
from kelvinnet import native
from kelvinnet.assembly import Assembly, factor
from kelvinnet.solvers import schur
from kelvinnet.symbolic.loops import (FIELDS_SPEC, RESIDUAL_SPEC, _fields_source,
                                      fields_kernel, fields_loop, fields_scratch,
                                      residual_kernel, residual_loop, residual_source)

pytestmark = pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler to link")

SPEC = kn.Prony([0.5, 5.0], gamma0=0.4, gammas=[0.35, 0.25])


def _asm(dim, strain):
    net = kn.lattice(4, 3) if dim == 2 else kn.lattice3d(3, 2, 2)
    return Assembly(kn.Scene(net, SPEC, kn.Step(0.05), strain=strain, energy=kn.Fung(b=6.0),
                             t_end=1.0))


def _state(asm, rng):
    y = 0.05 * rng.standard_normal(asm.n_y)
    yp = rng.standard_normal(asm.n_y)
    return asm.displacements(y, 0.03), y, yp


def _both(kern, njit, outputs, *inputs):
    """Call the kernel and the njit function on the same inputs, each on its own copy
    of ``outputs`` (``(position, array)`` pairs); both results and both copies."""
    def call(fn):
        outs = {i: v.copy() for i, v in outputs}
        args = list(inputs)
        for i in sorted(outs):
            args.insert(i, outs[i])
        return fn(*args), outs
    got, want = call(kern), call(njit)
    assert kern.origin == "native", native.unavailable()
    return got, want


def _equal(got, want):
    assert got[0] == want[0]
    for i in want[1]:
        assert np.array_equal(got[1][i], want[1][i]), f"output argument {i}"


@pytest.mark.parametrize("zero", [True, False])
@pytest.mark.parametrize("strain", ["linear", "green"])
@pytest.mark.parametrize("dim", [2, 3])
def test_residual_kernel_is_the_njit_loop_bit_for_bit(dim, strain, zero):
    asm = _asm(dim, strain)
    ex = asm.kernels.expressions
    u, y, yp = _state(asm, np.random.default_rng(3))
    # zero=False adds to out[:nf]: start from numbers that are not zero
    out = np.random.default_rng(4).standard_normal(asm.n_y)
    got, want = _both(residual_kernel(ex, dim, zero), residual_loop(ex, dim, zero), [(10, out)],
                      u, y, yp, asm.a, asm.b, asm._D, asm.taus, asm.gammas, asm.y_of_dof,
                      asm.n_free)
    _equal(got, want)
    assert not np.array_equal(got[1][10], out)  # the loop wrote


@pytest.mark.parametrize("strain", ["linear", "green"])
@pytest.mark.parametrize("dim", [2, 3])
def test_fields_kernel_is_the_njit_loop_bit_for_bit(dim, strain):
    asm = _asm(dim, strain)
    ex = asm.kernels.expressions
    rng = np.random.default_rng(5)
    n_t, nl = 4, asm.n_links
    U = np.stack([_state(asm, rng)[0] for _ in range(n_t)])
    S = 0.1 * rng.standard_normal((n_t, nl))
    weights = rng.standard_normal((dim, nl))
    weights[:, rng.random(nl) < 0.5] = 0.0  # links with no reaction weight too
    C, react = fields_scratch(ex, dim, nl)
    nan = np.full((n_t, nl), np.nan)  # every entry written: none left NaN
    reactions = np.zeros((n_t, asm.held_dofs.size))
    outs = [(7, nan), (8, nan), (9, np.full(n_t, np.nan)), (10, reactions), (11, C),
            (12, react)]
    got, want = _both(fields_kernel(ex, dim), fields_loop(ex, dim), outs,
                      U, S, asm.a, asm.b, asm._D, weights, asm._held_row)
    _equal(got, want)
    assert all(np.all(np.isfinite(got[1][i])) for i in (7, 8, 9))
    assert np.all(got[1][9] != 0.0)
    assert np.all(np.any(got[1][10] != 0.0, axis=0))  # a force at every held dof


def _spd_band(n, kd, rng):
    """A random symmetric band matrix, diagonally dominant, in the kernel's storage
    (``B[j, kd + i - j] = A[i, j]``)."""
    B = np.zeros((n, kd + 1))
    B[:, :kd] = rng.standard_normal((n, kd))
    for j in range(n):
        B[j, : max(0, kd - j)] = 0.0  # outside the matrix
    off = np.abs(B[:, :kd]).sum(axis=1)  # row j's entries left of the diagonal
    for j in range(n):  # ... and right of it: column j's below
        for i in range(j + 1, min(n, j + kd + 1)):
            off[j] += abs(B[i, kd + j - i])
    B[:, kd] = off + 1.0 + rng.random(n)
    return B


@pytest.mark.parametrize("positive", [True, False])
def test_band_cholesky_kernel_is_the_njit_function_bit_for_bit(positive):
    from kelvinnet.assembly.compiled import band_cholesky

    n, kd = 61, 9
    B = _spd_band(n, kd, np.random.default_rng(6))
    if not positive:
        B[37, kd] = -1.0
    got, want = _both(factor.band_cholesky, band_cholesky, [(0, B)], kd)
    _equal(got, want)
    assert got[0] == (0 if positive else 38)


@pytest.mark.parametrize("dim", [2, 3])
def test_schur_kernels_are_the_njit_functions_bit_for_bit(dim):
    from kelvinnet.assembly import compiled

    asm = _asm(dim, "green")
    rng = np.random.default_rng(7)
    nf, N, nl = asm.n_free, asm.N, asm.n_links
    r = rng.standard_normal(asm.n_y)
    inv_dq, g_inv_dq = rng.random(N), rng.random(N)
    f_dS, sig_dd = rng.standard_normal((dim, nl)), rng.standard_normal((dim, nl))
    got, want = _both(schur.schur_reduce, compiled.schur_reduce,
                      [(9, np.zeros(asm.n_q)), (10, np.zeros(nf))],
                      r, nf, N, inv_dq, f_dS, asm.a, asm.b, dim, asm.y_of_dof)
    _equal(got, want)
    w, z_x = got[1][9], rng.standard_normal(nf)
    got, want = _both(schur.schur_expand, compiled.schur_expand, [(10, np.zeros(asm.n_y))],
                      z_x, nf, N, g_inv_dq, sig_dd, asm.a, asm.b, dim, asm.y_of_dof, w)
    _equal(got, want)


def test_a_library_kernel_refuses_a_wrong_type_or_layout():
    asm = _asm(2, "green")
    kern = residual_kernel(asm.kernels.expressions, 2)
    u, y, yp = _state(asm, np.random.default_rng(8))
    args = [u, y, yp, asm.a, asm.b, asm._D, asm.taus, asm.gammas, asm.y_of_dof, asm.n_free,
            np.empty(asm.n_y)]
    kern(*args)
    assert kern.origin == "native"
    wrong = list(args)
    wrong[3] = asm.a.astype(np.int32)
    with pytest.raises(TypeError, match="residual_loop.*argument 3"):
        kern(*wrong)
    wrong = list(args)
    wrong[10] = np.empty(2 * asm.n_y)[::2]  # an output the kernel would not write back
    with pytest.raises(TypeError, match="residual_loop.*argument 10"):
        kern(*wrong)
    with pytest.raises(TypeError, match="residual_loop"):
        kern(*args[:-1])


def test_native_off_gives_numbas_code_and_the_same_numbers(monkeypatch):
    asm = _asm(2, "green")
    ex = asm.kernels.expressions
    u, y, yp = _state(asm, np.random.default_rng(9))
    args = (u, y, yp, asm.a, asm.b, asm._D, asm.taus, asm.gammas, asm.y_of_dof, asm.n_free)
    U, S = np.stack([u, 2.0 * u]), 0.1 * np.ones((2, asm.n_links))
    fargs = (U, S, asm.a, asm.b, asm._D, asm._reaction_weights, asm._held_row)

    def run(residual, fields):
        out = np.empty(asm.n_y)
        residual(*args, out)
        outs = [np.empty((2, asm.n_links)), np.empty((2, asm.n_links)), np.empty(2),
                np.zeros((2, asm.held_dofs.size))]
        fields(*fargs, *outs, *fields_scratch(ex, 2, asm.n_links))
        return [out, *outs]

    on = (residual_kernel(ex, 2), fields_kernel(ex, 2))
    want = run(*on)
    assert [k.origin for k in on] == ["native", "native"]
    monkeypatch.setenv(native.NATIVE_ENV, "0")
    monkeypatch.setattr(native, "_MEMO", {})  # this process's libraries, not asked again
    off = (native.kernel("residual_loop", (residual_source(ex, 2),), RESIDUAL_SPEC, "none",
                         lambda: residual_loop(ex, 2)),
           native.kernel("fields_loop", (_fields_source(ex, 2),), FIELDS_SPEC, "none",
                         lambda: fields_loop(ex, 2)))
    got = run(*off)
    assert [k.origin for k in off] == ["numba", "numba"]
    assert native.unavailable() == f"{native.NATIVE_ENV}=0"
    assert all(np.array_equal(g, w) for g, w in zip(got, want))
    assert np.all(want[3] != 0.0)  # the reaction, from links with weights


_WARM = r"""
import json, sys
import numpy as np
import kelvinnet as kn
from kelvinnet.assembly import Assembly, factor
from kelvinnet.solvers import schur
asm = Assembly(kn.Scene(kn.lattice(4, 3), kn.Prony([0.5, 5.0], gamma0=0.4, gammas=[0.35, 0.25]),
                        kn.Step(0.05), strain="green", t_end=1.0))
after_import = "numba" in sys.modules
y = np.full(asm.n_y, 0.01)
out = np.empty(asm.n_y)
asm.residual(y, y, 0.02, out)
fields = asm.fields(np.stack([y, 2.0 * y]), np.array([0.02, 0.04]))
B = np.zeros((5, 2))
B[:, 1] = 2.0
B[1:, 0] = 0.5
info = factor.band_cholesky(B, 1)
nf, N = asm.n_free, asm.N
schur.schur_reduce(y, nf, N, np.ones(N), np.ones((2, asm.n_links)), asm.a, asm.b, 2,
                   asm.y_of_dof, np.empty(asm.n_q), np.empty(nf))
schur.schur_expand(y[:nf].copy(), nf, N, np.ones(N), np.ones((2, asm.n_links)), asm.a, asm.b,
                   2, asm.y_of_dof, np.zeros(asm.n_q), np.empty(asm.n_y))
print(json.dumps({"after import": after_import, "numba": "numba" in sys.modules,
                  "info": int(info), "out": out.tolist(), "strain": fields["strain"].tolist(),
                  "origins": [asm._residual_loop.origin, asm._fields_loop.origin,
                              factor.band_cholesky.origin, schur.schur_reduce.origin,
                              schur.schur_expand.origin]}))
"""


def _run(code):
    import json
    import subprocess
    import sys

    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr[-2000:]
    return json.loads(run.stdout.strip().splitlines()[-1])


def test_a_process_with_the_libraries_cached_runs_the_kernels_without_numba():
    """The first process may compile (numba) and writes the libraries; the next, with
    the same cache, imports the assembly and the Schur passes, evaluates the residual,
    the fields, a band Cholesky and both passes from the libraries, and never imports
    numba; the numbers are the first process's."""
    first = _run(_WARM)
    second = _run(_WARM)
    assert first["after import"] is False  # importing the modules never needs numba
    assert second["origins"] == ["native"] * 5
    assert second["numba"] is False
    assert second["info"] == 0
    for key in ("out", "strain"):
        assert second[key] == first[key]
