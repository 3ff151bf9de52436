"""The embedded driver's own fused vector operation against SUNDIALS' serial one: bit for
bit on every branch, and the same IDA run with either."""

import ctypes as C

import numpy as np
import pytest

import kelvinnet as kn
from kelvinnet.solvers.sundials import binding

try:
    LIB = binding.load()
except binding.SundialsUnavailable as exc:  # pragma: no cover - the wheel ships it
    pytest.skip(f"bundled SUNDIALS unavailable: {exc}", allow_module_level=True)

from kelvinnet.solvers.sundials import callbacks as cb  # noqa: E402

_FN = C.CFUNCTYPE(C.c_int, C.c_int, C.POINTER(C.c_double), C.POINTER(C.c_void_p), C.c_void_p)
SUNDIALS_COMBINATION = _FN(LIB.address(LIB.nvec, "N_VLinearCombination_Serial"))
OURS = _FN(cb.combination_for(LIB.index_t).address)


@pytest.fixture(scope="module")
def ctx():
    c = C.c_void_p()
    assert LIB.core.SUNContext_Create(0, C.byref(c)) == 0
    yield c
    LIB.core.SUNContext_Free(C.byref(c))


def _vectors(ctx, n, k, rng):
    vs = [LIB.nvec.N_VNew_Serial(n, ctx) for _ in range(k)]
    for v in vs:
        _data(v, n)[:] = rng.standard_normal(n) * 10.0 ** rng.integers(-3, 4)
    return vs


def _data(v, n):
    ptr = LIB.core.N_VGetArrayPointer(v)
    return np.ctypeslib.as_array(C.cast(ptr, C.POINTER(C.c_double)), (n,))


COEFFICIENTS = [(1.0,), (-1.0,), (0.3,), (1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (1.0, 0.7),
                (0.7, 1.0), (-1.0, 0.7), (0.7, -1.0), (0.7, 0.7), (0.7, -0.7), (-1.0, -1.0),
                (0.7, 0.2), (1.0, 0.5, -0.25), (0.5, 0.25, 0.125),
                (1.0, -1.3, 0.4, 2.0, -0.1, 0.9), (0.9, -1.3, 0.4, 2.0, -0.1, 0.9)]


@pytest.mark.parametrize("n", [3, cb.COMBINE_BLOCK, 2 * cb.COMBINE_BLOCK + 77])
@pytest.mark.parametrize("coefficients", COEFFICIENTS)
@pytest.mark.parametrize("alias", [None, 0, "last"])
def test_combination_is_sundials_bit_for_bit(ctx, n, coefficients, alias):
    k = len(coefficients)
    results = []
    for fn in (SUNDIALS_COMBINATION, OURS):
        vs = _vectors(ctx, n, k + 1, np.random.default_rng(len(coefficients) + n))
        X, z = vs[:k], vs[k]
        if alias is not None:  # z is one of the inputs
            z = X[0 if alias == 0 else k - 1]
        c = (C.c_double * k)(*coefficients)
        ptrs = (C.c_void_p * k)(*X)
        assert fn(k, c, ptrs, z) == 0
        results.append(_data(z, n).copy())
        for v in vs:
            LIB.core.N_VDestroy(v)
    np.testing.assert_array_equal(results[1], results[0])


@pytest.mark.parametrize("strain", ["linear", "green"])
def test_the_driver_installs_it_and_takes_the_same_run(monkeypatch, strain):
    """With the compiled combination and with SUNDIALS' own (the norm SUNDIALS' on
    both): the same steps and the same response, bit for bit."""
    from kelvinnet.solvers.sundials import embedded
    monkeypatch.setattr(embedded, "COMPILED_NORM", False)
    scene = kn.Scene(kn.lattice(6, 6), kn.Prony.paper(), kn.OnOff(0.02, 0.0, 40.0),
                     strain=strain, t_end=80.0)
    t = np.linspace(0.0, 80.0, 161)
    ours = kn.solve(scene, rtol=1e-8, t_eval=t, linsolver="embedded")
    seen = []
    real = embedded.EmbeddedIDA._create_sundials_objects

    def spy(self, *args):
        real(self, *args)
        seen.append(self.vector_ops)

    monkeypatch.setattr(embedded.EmbeddedIDA, "_create_sundials_objects", spy)
    kn.solve(scene, rtol=1e-8, t_eval=t, linsolver="embedded")
    assert seen == ["compiled-combination"]
    monkeypatch.setattr(type(LIB), "replace_vector_op", lambda *a: False)
    theirs = kn.solve(scene, rtol=1e-8, t_eval=t, linsolver="embedded")
    assert seen[-1] == "sundials"
    assert ours.stats.steps == theirs.stats.steps
    assert ours.stats.residual_evals == theirs.stats.residual_evals
    np.testing.assert_array_equal(ours.response, theirs.response)
    np.testing.assert_array_equal(ours.strain, theirs.strain)


@pytest.mark.parametrize("n", [1, 7, 8, 9, 1000, 7486])
def test_weighted_rms_is_the_norm_to_rounding(ctx, n):
    """The compiled error norm against SUNDIALS' and against an exactly rounded sum
    (math.fsum): the same number to a few ulps."""
    import math

    fn = C.CFUNCTYPE(C.c_double, C.c_void_p, C.c_void_p)
    theirs = fn(LIB.address(LIB.nvec, "N_VWrmsNorm_Serial"))
    ours = fn(cb.norm_for(LIB.index_t).address)
    x, w = _vectors(ctx, n, 2, np.random.default_rng(n))
    xd, wd = _data(x, n), _data(w, n)
    exact = math.sqrt(math.fsum((xd * wd) ** 2) / n)
    for value in (ours(x, w), theirs(x, w)):
        assert value == pytest.approx(exact, rel=8 * n ** 0.5 * 2.2e-16 + 4e-16)
    for v in (x, w):
        LIB.core.N_VDestroy(v)


def test_the_compiled_norm_keeps_the_affine_steps(monkeypatch):
    """Linear strain, the compiled norm on and off: the same steps and residuals, the
    response equal to rounding."""
    from kelvinnet.solvers.sundials import embedded
    scene = kn.Scene(kn.lattice(6, 6), kn.Prony.paper(), kn.OnOff(0.02, 0.0, 40.0),
                     t_end=80.0)
    t = np.linspace(0.0, 80.0, 161)
    runs, seen = [], []
    real = embedded.EmbeddedIDA._create_sundials_objects

    def spy(self, *args):
        real(self, *args)
        seen.append(self.vector_ops)

    monkeypatch.setattr(embedded.EmbeddedIDA, "_create_sundials_objects", spy)
    for on in (True, False):
        monkeypatch.setattr(embedded, "COMPILED_NORM", on)
        runs.append(kn.solve(scene, rtol=1e-8, t_eval=t, linsolver="embedded"))
    assert seen == ["compiled-combination+norm", "compiled-combination"]
    assert [r.stats.extra["vector_ops"] for r in runs] == seen
    a, b = runs
    assert a.stats.steps == b.stats.steps and a.stats.residual_evals == b.stats.residual_evals
    np.testing.assert_allclose(a.response, b.response, rtol=0,
                               atol=1e-13 * np.max(np.abs(b.response)))
