"""Displacement-system factorizations (kelvinnet.assembly.factor) against dense LAPACK solves."""

import numpy as np
import pytest
import scipy.sparse as sps

import kelvinnet as kn
from kelvinnet.assembly import Assembly
from kelvinnet.assembly.factor import DisplacementFactorizer

SPEC = kn.Prony([0.7, 9.0], gamma0=0.2, gammas=[0.4, 0.4])


def lattice_tangent(nx, ny, strain="linear"):
    asm = Assembly(kn.Scene(kn.lattice(nx, ny), SPEC, kn.Step(0.05), strain=strain, t_end=1.0))
    y = np.zeros(asm.n_y)
    y[: asm.n_free] = 0.01 * np.random.default_rng(2).standard_normal(asm.n_free)
    return asm, asm.displacement_matrix(asm.link_jacobian(y, 0.05))


@pytest.mark.parametrize("strain", ["linear", "green"])
def test_banded_cholesky_solves_like_a_dense_solve(strain):
    asm, K = lattice_tangent(8, 5, strain)
    lu = asm.factorize(K)
    assert lu.kind == "banded-cholesky"
    A = K.toarray()
    rng = np.random.default_rng(0)
    b = rng.standard_normal(A.shape[0])
    B = rng.standard_normal((A.shape[0], 3))
    cond = np.linalg.cond(A)
    for rhs in (b, B):
        x = lu.solve(rhs)
        assert x.shape == rhs.shape
        exact = np.linalg.solve(A, rhs)
        assert np.max(np.abs(x - exact)) <= 1e-14 * cond * np.max(np.abs(exact))


def test_not_positive_definite_goes_to_superlu():
    asm, K = lattice_tangent(6, 4)
    shift = 2.0 * np.max(np.abs(K.data))
    K2 = K.copy()
    # An indefinite matrix with the same pattern: subtract a multiple of the identity.
    diag = np.flatnonzero(np.repeat(np.arange(K.shape[0]), np.diff(K.indptr)) == K.indices)
    K2.data[diag] -= 0.5 * shift
    assert np.min(np.linalg.eigvalsh(K2.toarray())) < 0 < np.max(np.linalg.eigvalsh(K2.toarray()))
    lu = asm.factorize(K2)
    assert lu.kind == "superlu"
    b = np.arange(K.shape[0], dtype=float)
    np.testing.assert_allclose(K2 @ lu.solve(b), b, rtol=0, atol=1e-9 * np.max(np.abs(b)))


def test_unsymmetric_values_go_to_superlu():
    asm, K = lattice_tangent(6, 4)
    K2 = K.copy()
    off = np.flatnonzero(np.repeat(np.arange(K.shape[0]), np.diff(K.indptr)) != K.indices)
    K2.data[off[0]] *= 1.5
    lu = asm.factorize(K2)
    assert lu.kind == "superlu"
    b = np.ones(K.shape[0])
    np.testing.assert_allclose(K2 @ lu.solve(b), b, rtol=0, atol=1e-9)


def test_wide_band_uses_superlu():
    """A pattern whose band after RCM is far wider than its non-zeros (a random sparse
    symmetric matrix) is not stored as a band."""
    rng = np.random.default_rng(4)
    n = 300
    R = sps.random(n, n, density=0.01, random_state=rng)
    A = (R + R.T + 10 * sps.identity(n)).tocsc()
    A.sort_indices()
    f = DisplacementFactorizer(A.indices, A.indptr, n)
    assert not f.band
    lu = f(A)
    assert lu.kind == "superlu"
    b = rng.standard_normal(n)
    np.testing.assert_allclose(A @ lu.solve(b), b, rtol=0, atol=1e-10)


def test_wide_band_spd_takes_the_smaller_factorization_when_asked():
    """The random symmetric matrix above, made positive definite: with ``ldlt=True`` the
    factorization without pivoting that holds less memory, the band (``n (kd + 1)``
    numbers, kd after reverse Cuthill-McKee) or the compiled sparse L D L^T (its fill
    counted here from a dense Cholesky in its order), and it solves like a dense
    solve; without ``ldlt``, and for an indefinite matrix, the pivoting LU."""
    from scipy.sparse.csgraph import reverse_cuthill_mckee
    from kelvinnet.assembly.factor import band_bytes, ldl_bytes

    rng = np.random.default_rng(4)
    n = 300
    R = sps.random(n, n, density=0.01, random_state=rng)
    A = (R + R.T + 10 * sps.identity(n)).tocsc()
    A.sort_indices()
    assert np.min(np.linalg.eigvalsh(A.toarray())) > 0
    f = DisplacementFactorizer(A.indices, A.indptr, n)
    assert f(A).kind == "superlu" and f.reason is None
    fac = f(A, ldlt=True)
    p = f.ldl_pattern
    dense = A.toarray()
    Lref = np.linalg.cholesky(dense[np.ix_(p.perm, p.perm)])
    assert p.lnnz == np.count_nonzero(np.tril(Lref, -1))
    rcm = reverse_cuthill_mckee(sps.csr_matrix(A), symmetric_mode=True)
    inv = np.argsort(rcm)
    kd = int(np.max(np.abs(inv[A.indices] - inv[np.repeat(np.arange(n), np.diff(A.indptr))])))
    band, sparse = band_bytes(n, kd), ldl_bytes(p)
    assert sparse >= 16 * p.lnnz
    assert fac.kind == ("banded-cholesky" if band <= sparse else "compiled-ldlt")
    assert f.reason.startswith("banded" if band <= sparse else "compiled sparse")
    b = rng.standard_normal(n)
    np.testing.assert_allclose(fac.solve(b), np.linalg.solve(dense, b), rtol=0, atol=1e-12)
    indefinite = (A - 12.0 * sps.identity(n)).tocsc()
    indefinite.sort_indices()
    assert np.min(np.linalg.eigvalsh(indefinite.toarray())) < 0
    assert f(indefinite, ldlt=True).kind == "superlu"


def test_choice_by_memory_on_lattices(monkeypatch):
    """A 60 x 60 lattice's band (after RCM) is over the fill limit and larger than its
    sparse L D L^T: the sparse one, which solves like SuperLU; a narrow 8 x 5 lattice
    past a fill limit of zero still takes the band, the smaller there; both say why."""
    import scipy.sparse.linalg as spla
    import kelvinnet.assembly.factor as factor

    asm, K = lattice_tangent(60, 60)
    fac = asm.factorize(K, ldlt=True)
    f = asm._factorizer
    assert not f.band and fac.kind == "compiled-ldlt"
    assert factor.ldl_bytes(f.ldl_pattern) < factor.band_bytes(asm.n_free, f.kd)
    assert "compiled sparse L D L^T, the smaller" in f.reason
    b = np.random.default_rng(1).standard_normal(asm.n_free)
    exact = spla.spsolve(K, b)
    assert np.max(np.abs(fac.solve(b) - exact)) <= 1e-9 * np.max(np.abs(exact))
    monkeypatch.setattr(factor, "BAND_FILL_LIMIT", 0.0)
    asm, K = lattice_tangent(8, 5)
    fac = asm.factorize(K, ldlt=True)
    assert not asm._factorizer.band and fac.kind == "banded-cholesky"
    assert asm._factorizer.reason.startswith("banded Cholesky, the smaller")
    b = np.random.default_rng(2).standard_normal(asm.n_free)
    exact = np.linalg.solve(K.toarray(), b)
    assert np.max(np.abs(fac.solve(b) - exact)) <= 1e-11 * np.max(np.abs(exact))


@pytest.mark.parametrize("strain", ["linear", "green"])
def test_ida_reports_the_schur_factorization(strain):
    scene = kn.Scene(kn.lattice(9, 9), SPEC, kn.OnOff(0.02, 0.0, 1.0), strain=strain, t_end=2.0)
    sol = kn.solve(scene, "ida", rtol=1e-6, t_eval=[0.0, 1.0, 2.0])
    assert sol.stats.extra["linsolver"] == "embedded"
    assert sol.stats.extra["schur_factorization"] == "banded-cholesky"
