"""The embedded IDA driver (compiled callbacks, exact Schur elimination as IDA's linear
solver): its pieces against independent references, and the same integration as the
scikit-sundae driver.  Its accuracy against exact solutions is in
test_exact_references.py (lattice, both factorizations, both controls; device
breakpoints; 13-decade stiff creep)."""

import numpy as np
import pytest
import scipy.sparse as sps
import scipy.sparse.linalg as spla

import kelvinnet as kn
from kelvinnet import sundials
from kelvinnet.solvers.embedded import lu_solve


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


def test_linear_solver_ops_layout_is_read_off_the_library():
    """Each SUNLinearSolver operation has its own slot, in the order of SUNDIALS'
    generic ops struct (the slots themselves depend on the release)."""
    layout = sundials.load().linear_solver_ops_layout()
    order = ["gettype", "getid", "setatimes", "setpreconditioner", "setscalingvectors",
             "setzeroguess", "initialize", "setup", "solve", "numiters", "resnorm",
             "lastflag", "resid", "free"]
    slots = [layout[k] for k in order]
    assert slots == sorted(slots) and len(set(slots)) == len(slots)
    assert layout["gettype"] == 0


@pytest.mark.parametrize("control", ["force", "displacement"])
def test_embedded_driver_takes_the_scikit_sundae_drivers_steps(control):
    """Same method, options, pieces and starting states as the Krylov path, whose
    preconditioner is the same exact inverse: the steps agree (up to 1 %, for round-off
    in the two linear solves flipping an error test) and every field agrees to the
    accuracy asked for."""
    amp = 0.02 if control == "force" else 0.01
    scene = kn.Scene(kn.lattice(12, 12), kn.Prony.paper(), kn.OnOff(amp, 0.0, 40.0),
                     control=control, t_end=80.0)
    t_eval = np.linspace(0.0, 80.0, 161)
    a = kn.solve(scene, rtol=1e-9, t_eval=t_eval, linsolver="embedded")
    b = kn.solve(scene, rtol=1e-9, t_eval=t_eval, linsolver="schur")
    assert a.stats["linsolver"] == "embedded" and b.stats["linsolver"] == "schur"
    print("steps", a.stats["steps"], b.stats["steps"])
    assert abs(a.stats["steps"] - b.stats["steps"]) <= 0.01 * b.stats["steps"]
    for name in ("response", "displacement", "strain", "stress"):
        x, y = getattr(a, name), getattr(b, name)
        assert np.max(np.abs(x - y)) <= 1e-8 * np.max(np.abs(y)), name
