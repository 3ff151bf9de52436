"""The embedded IDA driver (compiled callbacks; the Schur elimination as IDA's linear
solver or GMRES's preconditioner): its pieces against independent references, and the
same integration as the scikit-sundae driver.  Its accuracy against exact solutions is in
test_exact_references.py (lattice, both factorizations, both controls; device
breakpoints; 13-decade stiff creep)."""

import numpy as np
import pytest
import scipy.sparse as sps
import scipy.sparse.linalg as spla

import kelvinnet as kn
from kelvinnet.solvers.sundials import binding as sundials
from kelvinnet.assembly.factor import sparse_ldlt
from kelvinnet.solvers.sundials.callbacks import ldl_solve, lu_solve


def test_compiled_lu_solve_matches_superlu():
    """The triangular solves on SuperLU's factors against SuperLU's own solve, on a
    nonsymmetric matrix that makes SuperLU pivot rows (perm_r is not the identity)."""
    rng = np.random.default_rng(3)
    n = 300
    A = (sps.random(n, n, density=0.02, random_state=4) + sps.diags(rng.uniform(0.1, 1, n))).tocsc()
    lu = spla.splu(A, permc_spec="MMD_AT_PLUS_A")
    assert not np.array_equal(lu.perm_r, np.arange(n))
    L, U = lu.L.tocsc(), lu.U.tocsc()
    L.sort_indices()
    U.sort_indices()
    i64 = lambda a: np.asarray(a, dtype=np.int64)
    b = rng.standard_normal(n)
    out = np.empty(n)
    lu_solve(i64(L.indptr), i64(L.indices), L.data, i64(U.indptr), i64(U.indices), U.data,
             i64(lu.perm_r), i64(lu.perm_c), b, np.empty(n), out)
    ref = lu.solve(b)
    assert np.max(np.abs(out - ref)) <= 1e-12 * np.max(np.abs(ref))
    assert np.max(np.abs(A @ out - b)) <= 1e-10


def invoke_setup_and_solve(ida, cj, rv, zv):
    """The embedded driver's setup at ``(ida.y, cj)`` then its solve of ``rv`` into
    ``zv``, called as IDA calls them (the direct solve as of its setup: the ``cj`` it
    would follow afterwards is IDA's, and there is no IDA run here)."""
    import ctypes as C

    from kelvinnet.solvers.sundials import callbacks

    _, setup, solve, _ = ida._callbacks
    ud = C.c_void_p(ida.P.ctypes.data)
    if ida.linear_solver == "gmres":
        assert setup.ctypes(0.0, ida.yy, ida.yp, ida.yp, cj, ud) == 0
        assert solve.ctypes(0.0, ida.yy, ida.yp, ida.yp, rv, zv, cj, 0.0, ud) == 0
        return
    assert setup.ctypes(0.0, cj, ida.yy, ida.yp, ida.yp, None, ud, None, None, None) == 0
    follow = int(ida.P[callbacks._CJFIT])
    ida.P[callbacks._CJFIT] = 0
    try:
        assert solve.ctypes(C.c_void_p(ida.ls), None, zv, rv, 0.0) == 0
    finally:
        ida.P[callbacks._CJFIT] = follow


def assert_inverts_the_newton_matrix(ida, asm, lib, amp, rng):
    """At ``cj`` = 0.01, 3 and 400 and a random state (displacements, internal variables
    and velocities scaled by ``amp``): the setup callback, then the solve of a random
    right-hand side, against the CSC Newton matrix ``dR/dy + cj dR/dy'`` that the Python
    assembly builds independently (:meth:`Assembly.jacobian`)."""
    from kelvinnet.solvers.sundials import callbacks

    n_v = asm.n_y - asm.n_free - asm.n_q
    rv, zv = (lib.nvec.N_VNew_Serial(asm.n_y, ida.ctx) for _ in range(2))
    try:
        for cj in (0.01, 3.0, 400.0):
            y = np.concatenate([0.3 * amp * rng.standard_normal(asm.n_free),
                                0.01 * amp * rng.standard_normal(asm.n_q),
                                amp * rng.standard_normal(n_v)])
            ida.y[:] = y
            ida.floats[callbacks._C0], ida.floats[callbacks._C1] = amp, 0.0
            r = rng.standard_normal(asm.n_y)
            ida._view(rv)[:] = r
            invoke_setup_and_solve(ida, cj, rv, zv)
            z = ida._view(zv).copy()
            J = asm.jacobian(y, cj, amp)
            assert np.max(np.abs(J @ z - r)) <= 1e-10 * np.max(np.abs(r)), cj
    finally:
        lib.core.N_VDestroy(rv)
        lib.core.N_VDestroy(zv)


def test_compiled_ldl_solve_matches_a_dense_solve():
    """The two passes over L of the sparse LDL^T against a dense solve, on a symmetric
    positive definite matrix whose ordering is not the identity."""
    rng = np.random.default_rng(5)
    n = 300
    R = sps.random(n, n, density=0.02, random_state=6)
    A = (R + R.T + 12 * sps.identity(n)).tocsc()
    A.sort_indices()
    fac = sparse_ldlt(A)
    assert fac is not None and not np.array_equal(fac.perm, np.arange(n))
    b = rng.standard_normal(n)
    out = np.empty(n)
    ldl_solve(fac.L.indptr, fac.L.indices, fac.L.data, fac.d,
              np.asarray(fac.perm, dtype=np.int64), b, np.empty(n), out)
    ref = np.linalg.solve(A.toarray(), b)
    assert np.max(np.abs(out - ref)) <= 1e-12 * np.max(np.abs(ref))


def test_binding_reads_exactly_the_declared_linear_solver_struct():
    """The declared SUNLinearSolver structs are SUNDIALS 7.9.0's (16 operations; content,
    python, ops, sunctx) and a real SPGMR solver's operations sit where they declare
    them; the library's release and index size are the ones scikit-sundae reports."""
    import ctypes as C
    from sksundae import _cy_common

    lib = sundials.load()
    assert C.sizeof(sundials.SUNLinearSolverOps) == 16 * C.sizeof(C.c_void_p)
    assert C.sizeof(sundials.SUNLinearSolverStruct) == 4 * C.sizeof(C.c_void_p)
    assert ".".join(map(str, lib.version)) == _cy_common.SUNDIALS_VERSION
    assert lib.index_t is {"int": C.c_int32, "long int": C.c_int64}[_cy_common.SUNDIALS_INT_TYPE]
    ctx = C.c_void_p()
    assert lib.core.SUNContext_Create(0, C.byref(ctx)) == 0
    v = lib.nvec.N_VNew_Serial(3, ctx)
    ls = lib.spgmr.SUNLinSol_SPGMR(v, 0, 5, ctx)
    try:
        s = lib.linear_solver(ls)
        assert s.sunctx == ctx.value and s.python is None
        assert s.ops.contents.solve == lib.address(lib.spgmr, "SUNLinSolSolve_SPGMR")
        assert s.ops.contents.free == lib.address(lib.spgmr, "SUNLinSolFree_SPGMR")
        assert s.ops.contents.setoptions is not None  # 7.5.0's addition, present
    finally:
        lib.spgmr.SUNLinSolFree_SPGMR(ls)
        lib.core.N_VDestroy(v)
        lib.core.SUNContext_Free(C.byref(ctx))


def test_binding_refuses_a_release_it_does_not_declare(monkeypatch):
    """A SUNDIALS release other than the declared one (or one scikit-sundae does not
    report) makes the binding unavailable, with the reason, before any struct is read."""
    sundials.load.cache_clear()
    monkeypatch.setattr(sundials, "SUPPORTED_VERSION", (7, 5, 0))
    try:
        with pytest.raises(sundials.SundialsUnavailable, match="7.9.0.*7.5.0 only"):
            sundials.load()
    finally:
        sundials.load.cache_clear()
    monkeypatch.undo()
    monkeypatch.setattr(sundials, "_scikit_sundae_config", lambda: ("7.9.0", "long int"))
    try:
        with pytest.raises(sundials.SundialsUnavailable, match="32-bit but scikit-sundae"):
            sundials.load()
    finally:
        sundials.load.cache_clear()


@pytest.mark.parametrize("strain, energy", [("linear", "quadratic"), ("green", "quadratic"),
                                            ("green", "fung")])
@pytest.mark.parametrize("control", ["force", "displacement"])
def test_embedded_driver_takes_the_scikit_sundae_drivers_steps(monkeypatch, control, strain,
                                                               energy):
    """Same method, options, pieces and starting states as the Krylov path, with the
    same block elimination (exact for affine links; GMRES's preconditioner otherwise,
    the embedded driver's "gmres" solve): the steps agree (up to 1 %, for round-off in
    the linear solves flipping an error test) and every field agrees to the accuracy
    asked for."""
    from kelvinnet.solvers.sundials import embedded

    monkeypatch.setattr(embedded, "NONAFFINE_SOLVER", "gmres")
    amp = 0.02 if control == "force" else 0.01
    scene = kn.Scene(kn.lattice(12, 12), kn.Prony.paper(), kn.OnOff(amp, 0.0, 40.0),
                     control=control, strain=strain, energy=energy, t_end=80.0)
    t_eval = np.linspace(0.0, 80.0, 161)
    a = kn.solve(scene, rtol=1e-9, t_eval=t_eval, linsolver="embedded")
    b = kn.solve(scene, rtol=1e-9, t_eval=t_eval, linsolver="schur")
    assert a.stats.extra["linsolver"] == "embedded" and b.stats.extra["linsolver"] == "schur"
    print("steps", a.stats.steps, b.stats.steps)
    assert abs(a.stats.steps - b.stats.steps) <= 0.01 * b.stats.steps
    for name in ("response", "displacement", "strain", "stress"):
        x, y = getattr(a, name), getattr(b, name)
        assert np.max(np.abs(x - y)) <= 1e-8 * np.max(np.abs(y)), name


@pytest.mark.parametrize("strain, energy", [("linear", "fung"), ("green", "quadratic"),
                                            ("stretch", "fung")])
@pytest.mark.parametrize("control", ["force", "displacement"])
def test_compiled_link_derivatives_match_the_numpy_kernels(strain, energy, control):
    """The printed derivative loop the setup callback uses, against the lambdified
    kernels (which test_jacobian.py checks against finite differences)."""
    from kelvinnet.assembly import Assembly
    from kelvinnet.symbolic.loops import jacobian_loop

    scene = kn.Scene(kn.lattice(4, 3), kn.Prony.paper(), kn.Step(0.05), strain=strain,
                     energy=energy, control=control, t_end=1.0)
    asm = Assembly(scene)
    rng = np.random.default_rng(5)
    nl, dim = asm.n_links, asm.dim
    for _ in range(3):
        y, value = 0.05 * rng.standard_normal(asm.n_y), float(0.05 * rng.standard_normal())
        got = np.empty((dim, dim, nl)), np.empty((dim, nl)), np.empty((dim, nl))
        jacobian_loop(asm.kernels.expressions, dim)(asm.displacements(y, value), y, asm.a,
                                                    asm.b, asm._D, asm.n_free, asm.N, *got)
        for g, ref in zip(got, asm.split_link_jacobian(asm.link_jacobian(y, value))):
            assert np.max(np.abs(g - ref)) <= 1e-14 * max(1.0, np.max(np.abs(ref)))


@pytest.mark.parametrize("nonaffine", ["direct", "gmres"])
@pytest.mark.parametrize("strain", ["green", "stretch"])
@pytest.mark.parametrize("control", ["force", "displacement"])
def test_setup_and_solve_callbacks_invert_the_newton_matrix(strain, control, nonaffine):
    """Non-affine links: after the setup callback at ``(y, cj)`` (IDA's Jacobian
    callback for the direct solve, GMRES's preconditioner setup otherwise) the solve
    callback applies the inverse of the CSC Newton matrix ``dR/dy + cj dR/dy'`` at that
    state, exactly (the Schur complement assembled in band storage by the callback,
    against the sparse Jacobian assembled independently of it)."""
    from kelvinnet.assembly import Assembly
    from kelvinnet.solvers.sundials import embedded
    from kelvinnet.solvers.schur import SchurPreconditioner

    amp = 0.02 if control == "force" else 0.01
    scene = kn.Scene(kn.lattice(6, 5), kn.Prony.paper(), kn.Step(amp), strain=strain,
                     control=control, t_end=1.0)
    asm = Assembly(scene)
    rng = np.random.default_rng(8)
    lib = sundials.load()
    with embedded.EmbeddedIDA(asm, SchurPreconditioner(asm), 1e-8,
                              np.full(asm.n_y, 1e-10), nonaffine=nonaffine) as ida:
        assert ida.linear_solver == nonaffine
        assert_inverts_the_newton_matrix(ida, asm, lib, amp, rng)
