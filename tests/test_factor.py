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


def _wide_band_matrix():
    rng = np.random.default_rng(4)
    n = 300
    R = sps.random(n, n, density=0.01, random_state=rng)
    A = (R + R.T + 10 * sps.identity(n)).tocsc()
    A.sort_indices()
    return A, n, rng


def test_wide_band_takes_the_sparse_cholesky():
    """A pattern whose band after RCM is far wider than its non-zeros (a random sparse
    symmetric matrix) is not stored as a band: a positive definite matrix goes to the
    supernodal sparse Cholesky, which solves like a dense solve, an indefinite one and
    an unsymmetric one to SuperLU."""
    A, n, rng = _wide_band_matrix()
    assert np.min(np.linalg.eigvalsh(A.toarray())) > 0
    f = DisplacementFactorizer(A.indices, A.indptr, n)
    assert not f.band
    fac = f(A)
    assert fac.kind == "compiled-cholesky"
    b = rng.standard_normal(n)
    np.testing.assert_allclose(fac.solve(b), np.linalg.solve(A.toarray(), b), rtol=0, atol=1e-12)
    indefinite = (A - 12.0 * sps.identity(n)).tocsc()
    indefinite.sort_indices()
    assert np.min(np.linalg.eigvalsh(indefinite.toarray())) < 0
    lu = f(indefinite)
    assert lu.kind == "superlu"
    np.testing.assert_allclose(indefinite @ lu.solve(b), b, rtol=0, atol=1e-9)
    unsym = A.copy()
    unsym.data[np.flatnonzero(unsym.indices != np.repeat(np.arange(n), np.diff(A.indptr)))[0]] *= 1.5
    assert f(unsym).kind == "superlu"


def test_sparse_ldlt_keeps_superlus_symmetric_factorization():
    """The random symmetric matrix above: SuperLU's symmetric factorization kept as
    L D L^T (unit L with its diagonal first, positive pivots, P^T A P = L D L^T to
    round-off) solves like a dense solve; the factorizer takes it with ``ldlt=True``
    where the sparse Cholesky refuses the matrix."""
    from kelvinnet.assembly.factor import sparse_ldlt

    A, n, rng = _wide_band_matrix()
    fac = sparse_ldlt(A)
    assert fac.kind == "sparse-ldlt"
    L, d, p = fac.L, fac.d, fac.perm
    assert np.all(d > 0)
    assert np.array_equal(L.indices[L.indptr[:-1]], np.arange(n))
    assert np.all(L.data[L.indptr[:-1]] == 1.0)
    Ld = L.toarray()
    assert np.allclose(np.triu(Ld, 1), 0.0)
    Pt_A_P = np.empty((n, n))
    Pt_A_P[np.ix_(p, p)] = A.toarray()  # row and column i of A go to p[i]
    assert np.max(np.abs(Ld @ np.diag(d) @ Ld.T - Pt_A_P)) <= 1e-13 * np.max(np.abs(A.data))
    b = rng.standard_normal(n)
    np.testing.assert_allclose(fac.solve(b), np.linalg.solve(A.toarray(), b), rtol=0, atol=1e-12)
    indefinite = (A - 12.0 * sps.identity(n)).tocsc()
    indefinite.sort_indices()
    assert sparse_ldlt(indefinite) is None


def test_a_large_lattice_takes_the_sparse_cholesky_holding_less_than_the_band():
    """A 60 x 60 lattice's band (after RCM) is over the fill limit: the supernodal sparse
    Cholesky, which holds less memory than the band would (the reason the band is not
    stored), and solves like SuperLU."""
    import scipy.sparse.linalg as spla
    import kelvinnet.assembly.factor as factor

    asm, K = lattice_tangent(60, 60)
    fac = asm.factorize(K, ldlt=True)
    f = asm._factorizer
    assert not f.band and fac.kind == "compiled-cholesky"
    assert factor.ldl_bytes(f.sparse_pattern) < factor.band_bytes(asm.n_free, f.kd)
    b = np.random.default_rng(1).standard_normal(asm.n_free)
    exact = spla.spsolve(K, b)
    assert np.max(np.abs(fac.solve(b) - exact)) <= 1e-9 * np.max(np.abs(exact))


@pytest.mark.parametrize("strain", ["linear", "green"])
def test_ida_reports_the_schur_factorization(strain):
    scene = kn.Scene(kn.lattice(9, 9), SPEC, kn.OnOff(0.02, 0.0, 1.0), strain=strain, t_end=2.0)
    sol = kn.solve(scene, "ida", rtol=1e-6, t_eval=[0.0, 1.0, 2.0])
    assert sol.stats.extra["linsolver"] == "embedded"
    assert sol.stats.extra["schur_factorization"] == "banded-cholesky"


def test_the_band_order_does_not_depend_on_the_row_order_within_columns():
    """The reverse Cuthill-McKee order reads the pattern's CSC arrays as its CSR ones
    (a symmetric pattern's rows are its columns) when each column's rows ascend, and
    sorts them first when they do not: the same order, and a factorization that solves
    like a dense solve, from a pattern with every column's rows reversed."""
    asm, K = lattice_tangent(7, 4)
    K.sort_indices()
    rev = K.copy()
    for j in range(K.shape[0]):
        lo, hi = K.indptr[j], K.indptr[j + 1]
        rev.indices[lo:hi] = K.indices[lo:hi][::-1]
        rev.data[lo:hi] = K.data[lo:hi][::-1]
    assert (rev != K).nnz == 0 and not rev.has_sorted_indices
    sorted_f = DisplacementFactorizer(K.indices, K.indptr, K.shape[0])
    reversed_f = DisplacementFactorizer(rev.indices, rev.indptr, rev.shape[0])
    assert sorted_f.band and reversed_f.band
    assert np.array_equal(sorted_f._perm, reversed_f._perm) and sorted_f.kd == reversed_f.kd
    b = np.random.default_rng(3).standard_normal(K.shape[0])
    x = reversed_f(rev).solve(b)
    np.testing.assert_allclose(x, np.linalg.solve(K.toarray(), b), rtol=0,
                               atol=1e-12 * np.max(np.abs(x)))
