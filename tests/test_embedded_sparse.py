"""The embedded driver off the band: non-affine links with the Schur complement
refactorized in the setup callback by the compiled sparse ``L D L^T``
(the supernodal Cholesky of :mod:`kelvinnet.assembly.sparse_ldl`), checked against dense and SuperLU solves,
against the driver's other paths, and at a limit point."""

import numpy as np
import pytest
import scipy.sparse as sps

import kelvinnet as kn
from kelvinnet.assembly import Assembly
from kelvinnet.model.elastic import E, K
from kelvinnet.assembly.sparse_ldl import NotPositiveDefinite, SparseLDLPattern
from kelvinnet.solvers.schur import SchurPreconditioner
from kelvinnet.solvers.sundials import binding as sundials
from kelvinnet.solvers.sundials import callbacks, embedded

from test_embedded import assert_inverts_the_newton_matrix


def _pattern(network):
    asm = Assembly(kn.Scene(network, kn.Prony.paper(), kn.Step(0.01), strain="green",
                            t_end=1.0))
    _, indices, indptr = asm._displacement_map
    return indices, indptr, asm.n_free


def _random_symmetric(indices, indptr, n, rng, shift):
    """Random symmetric values on the pattern; the diagonal is the off-diagonal row sum
    of absolute values plus ``shift`` (Gershgorin: positive definite for shift > 0)."""
    A = sps.csc_matrix((rng.standard_normal(len(indices)), indices, indptr), shape=(n, n))
    A = (A + A.T) / 2
    A.setdiag(0.0)
    A.eliminate_zeros()
    A = sps.csr_matrix(A + sps.diags(np.asarray(abs(A).sum(axis=1)).ravel() + shift))
    cols = np.repeat(np.arange(n), np.diff(indptr))
    return np.asarray(A[indices, cols]).ravel()  # the CSC data of the exact pattern


def _coords(network):
    asm = Assembly(kn.Scene(network, kn.Prony.paper(), kn.Step(0.01), strain="green",
                            t_end=1.0))
    return network.positions[asm.free_dofs // asm.dim]


@pytest.mark.parametrize("ordering", ["nd", "mmd"])
@pytest.mark.parametrize("network", [kn.lattice(9, 7), kn.lattice3d(4, 3, 3),
                                     kn.lattice3d(7, 6, 5)],
                         ids=["lattice", "lattice3d", "lattice3d-7x6x5"])
def test_compiled_cholesky_solves_random_spd_matrices_on_the_lattice_pattern(network,
                                                                             ordering):
    """Random positive definite matrices with a lattice's displacement pattern, in both
    orders: the factors reproduce the permuted matrix, and the solve matches a dense
    LAPACK solve and SuperLU's, to round-off (the 7 x 6 x 5 lattice has supernodes
    large enough for the BLAS updates, the small ones take the inline loop)."""
    import scipy.sparse.linalg as spla

    indices, indptr, n = _pattern(network)
    pat = SparseLDLPattern(indices, indptr, n, coords=_coords(network), ordering=ordering)
    assert sorted(pat.perm) == list(range(n))
    assert pat.ordering == ("nested-dissection" if ordering == "nd" else "minimum-degree")
    rng = np.random.default_rng(3)
    for shift in (1.0, 1e-3):
        data = _random_symmetric(indices, indptr, n, rng, shift)
        A = sps.csc_matrix((data, indices, indptr), shape=(n, n))
        f = pat.factorize(data)
        L = f.L()
        assert L.nnz - n >= pat.lnnz  # the exact fill, and the supernodes' zeros
        PAP = A[pat.perm][:, pat.perm].toarray()
        rebuilt = (L @ L.T).toarray()
        assert np.max(np.abs(rebuilt - PAP)) <= 1e-14 * np.max(np.abs(PAP))
        b = rng.standard_normal(n)
        x = f.solve(b)
        dense = np.linalg.solve(A.toarray(), b)
        superlu = spla.spsolve(A, b)
        cond = np.linalg.cond(A.toarray())
        residual = np.linalg.norm(A @ x - b) / (np.linalg.norm(A.toarray(), 2) * np.linalg.norm(x))
        assert residual <= 1e-14, residual
        for ref in (dense, superlu):  # both backward stable: apart by at most cond * eps
            assert np.max(np.abs(x - ref)) <= 1e-14 * cond * np.max(np.abs(ref))


def test_nested_dissection_fills_less_than_minimum_degree_in_3d():
    """On a 3-D lattice nested dissection's fill and flops are below minimum degree's
    (the counts are the exact ones of the elimination tree, not estimates)."""
    network = kn.lattice3d(10, 10, 10)
    indices, indptr, n = _pattern(network)
    nd = SparseLDLPattern(indices, indptr, n, coords=_coords(network))
    mmd = SparseLDLPattern(indices, indptr, n, ordering="mmd")
    assert nd.lnnz < mmd.lnnz and nd.flops < mmd.flops


def test_compiled_cholesky_reports_an_indefinite_matrix():
    """Shifted below its smallest eigenvalue (dense eigenvalues), a matrix of the
    pattern has one negative eigenvalue: a pivot goes non-positive and the factorization
    says so, and the same matrix shifted back factorizes; a NaN entry is reported too."""
    network = kn.lattice(6, 6)
    indices, indptr, n = _pattern(network)
    pat = SparseLDLPattern(indices, indptr, n, coords=_coords(network))
    data = _random_symmetric(indices, indptr, n, np.random.default_rng(4), 0.5)
    A = sps.csc_matrix((data, indices, indptr), shape=(n, n))
    lam = np.linalg.eigvalsh(A.toarray())
    diag = np.flatnonzero(indices == np.repeat(np.arange(n), np.diff(indptr)))
    for shift, definite in (((lam[0] + lam[1]) / 2, False), (lam[0] / 2, True)):
        shifted = data.copy()
        shifted[diag] -= shift
        if definite:
            pat.factorize(shifted)
        else:
            with pytest.raises(NotPositiveDefinite):
                pat.factorize(shifted)
    bad = data.copy()
    bad[diag[n // 2]] = np.nan
    with pytest.raises(NotPositiveDefinite):
        pat.factorize(bad)


def test_band_or_sparse_cost_model(monkeypatch):
    """Small bands are taken without a sparse analysis; a wide one the cost model
    weighs against the sparse flops, and the reason says which won."""
    from kelvinnet.assembly import factor

    small = Assembly(kn.Scene(kn.lattice(8, 8), kn.Prony.paper(), kn.Step(0.01),
                              strain="green", t_end=1.0))._factorizer
    band, why = small.band_or_sparse()
    assert band and "band Cholesky of" in why and small._sparse_pattern is None
    monkeypatch.setattr(factor, "BAND_ONLY_FLOPS", 0.0)
    band, why = small.band_or_sparse()
    expected = small.n * small.kd ** 2 / factor.BAND_RATE <= (
        small.sparse_pattern.flops / factor.SUPERNODAL_RATE)
    assert band == expected and "estimated" in why
    monkeypatch.setattr(factor, "SUPERNODAL_RATE", 1e-3)  # a sparse Cholesky that crawls
    assert small.band_or_sparse()[0]


@pytest.fixture
def sparse_only(monkeypatch):
    """The sparse L D L^T even where the band applies (small lattices, quick tests)."""
    monkeypatch.setattr(embedded, "PREFER_BAND", False)


@pytest.mark.parametrize("nonaffine", ["direct", "gmres"])
@pytest.mark.parametrize("strain", ["green", "stretch"])
@pytest.mark.parametrize("control", ["force", "displacement"])
def test_setup_and_solve_callbacks_invert_the_newton_matrix_off_the_band(sparse_only,
                                                                         strain, control,
                                                                         nonaffine):
    """After the setup callback at ``(y, cj)``, the solve callback applies the inverse
    of the CSC Newton matrix ``dR/dy + cj dR/dy'`` assembled independently of it."""
    amp = 0.02 if control == "force" else 0.01
    scene = kn.Scene(kn.lattice(6, 5), kn.Prony.paper(), kn.Step(amp), strain=strain,
                     control=control, t_end=1.0)
    asm = Assembly(scene)
    rng = np.random.default_rng(8)
    lib = sundials.load()
    with embedded.EmbeddedIDA(asm, SchurPreconditioner(asm), 1e-8,
                              np.full(asm.n_y, 1e-10), nonaffine=nonaffine) as ida:
        assert ida.schur_kind == "compiled-cholesky" and ida.P[callbacks._KIND] == callbacks._SPLDL
        assert_inverts_the_newton_matrix(ida, asm, lib, amp, rng)


LIMIT_FORCE = 0.3  # per loaded node: past the softening peak during the creep

LAWS = [("green", "quadratic"), ("green", "fung"), ("stretch", "quadratic"),
        ("stretch", "fung")]


@pytest.mark.parametrize("strain, energy", LAWS)
def test_sparse_setup_takes_the_krylov_paths_steps(sparse_only, monkeypatch, strain, energy):
    """Off the band the embedded driver's "gmres" solve is the same method as "schur"
    with the same elimination (a different exact factorization of the same matrix): the
    steps agree (up to 1 %) and every field to the accuracy asked for."""
    monkeypatch.setattr(embedded, "NONAFFINE_SOLVER", "gmres")
    scene = kn.Scene(kn.lattice(10, 10), kn.Prony.paper(), kn.OnOff(0.02, 0.0, 40.0),
                     strain=strain, energy=energy, t_end=80.0)
    t_eval = np.linspace(0.0, 80.0, 81)
    a = kn.solve(scene, rtol=1e-9, t_eval=t_eval, linsolver="embedded")
    b = kn.solve(scene, rtol=1e-9, t_eval=t_eval, linsolver="schur")
    assert a.stats.extra["linsolver"] == "embedded"
    assert a.stats.extra["schur_factorization"] == "compiled-cholesky"
    assert abs(a.stats.steps - b.stats.steps) <= 0.01 * b.stats.steps
    for name in ("response", "displacement", "strain", "stress"):
        x, y = getattr(a, name), getattr(b, name)
        assert np.max(np.abs(x - y)) <= 1e-8 * np.max(np.abs(y)), name


@pytest.mark.parametrize("strain, energy", [("green", "fung"), ("stretch", "quadratic")])
def test_sparse_setup_converges_with_the_tolerance(sparse_only, strain, energy):
    """A tolerance series against the whole-system SuperLU path at rtol 1e-12 (a
    different linear solver and Newton iteration): the error falls with rtol and stays
    within a small multiple of it."""
    scene = kn.Scene(kn.lattice(8, 8), kn.Prony.paper(), kn.OnOff(0.02, 0.0, 40.0),
                     strain=strain, energy=energy, t_end=80.0)
    t_eval = np.linspace(0.0, 80.0, 81)
    ref = kn.solve(scene, rtol=1e-12, t_eval=t_eval, linsolver="sparse").response
    errors = []
    for rtol in (1e-5, 1e-7, 1e-9):
        sol = kn.solve(scene, rtol=rtol, t_eval=t_eval, linsolver="embedded")
        assert sol.stats.extra["schur_factorization"] == "compiled-cholesky"
        errors.append(np.max(np.abs(sol.response - ref)) / np.max(np.abs(ref)))
    print(errors)
    assert errors[0] > errors[1] > errors[2]
    for rtol, err in zip((1e-5, 1e-7, 1e-9), errors):
        assert err <= 30 * rtol


@pytest.mark.parametrize("network, t_end", [(kn.lattice(40, 40), 4.0),
                                            (kn.lattice3d(8, 8, 8), 4.0)],
                         ids=["lattice-40x40", "lattice3d-8x8x8"])
def test_auto_runs_non_banded_green_scenes_on_the_embedded_driver(network, t_end):
    """Genuinely off the band (no forcing): "auto" takes the embedded driver, which
    agrees with "schur" and "sparse" to the tolerance."""
    scene = kn.Scene(network, kn.Prony.paper(), kn.OnOff(0.02, 0.0, t_end / 2),
                     strain="green", t_end=t_end)
    assert not Assembly(scene)._factorizer.band
    t_eval = np.linspace(0.0, t_end, 41)
    a = kn.solve(scene, rtol=1e-8, t_eval=t_eval)
    assert a.stats.extra["linsolver"] == "embedded", a.stats.extra
    assert a.stats.extra["schur_factorization"] == "compiled-cholesky"
    assert "over" in a.stats.extra["schur_factorization_reason"]  # band storage refused
    assert "embedded_unavailable" not in a.stats.extra
    scale = np.max(np.abs(a.response))
    b = kn.solve(scene, rtol=1e-8, t_eval=t_eval, linsolver="schur")
    assert np.max(np.abs(a.response - b.response)) <= 1e-8 * scale
    c = kn.solve(scene, rtol=1e-8, t_eval=t_eval, linsolver="sparse")
    assert np.max(np.abs(a.response - c.response)) <= 1e-6 * scale


def test_a_limit_point_off_the_band_is_reported_and_auto_reruns(sparse_only):
    """A softening law ``sigma_e = K (e - e^3)`` peaks at ``e = 1/sqrt(3)``; creep under
    a constant force drives the links past it.  The sparse L D L^T meets a non-positive
    pivot: "embedded" raises the not-positive-definite failure after the creep has
    started, and "auto" reruns the scene on the Krylov path and says why."""
    soft = kn.Energy(K * (E**2 / 2 - E**4 / 4), name="softening")
    scene = kn.Scene(kn.lattice(5, 4), kn.Prony.paper(), kn.Step(LIMIT_FORCE), energy=soft,
                     t_end=80.0)
    with pytest.raises(kn.SolverError, match="no longer positive definite") as info:
        kn.solve(scene, rtol=1e-8, linsolver="embedded")
    assert info.value.reason is kn.FailureReason.NOT_POSITIVE_DEFINITE
    assert 0.0 < info.value.t < 80.0
    with pytest.raises(kn.SolverError) as again:
        kn.solve(scene, rtol=1e-8)
    assert "no longer positive definite" not in str(again.value)  # the rerun's own failure


def test_auto_runs_large_3d_non_affine_scenes_embedded():
    """A 3-D non-banded non-affine scene: "auto" takes the embedded driver (its sparse
    Cholesky beats SuperLU there), with no reason to give."""
    from kelvinnet.solvers import ida
    from kelvinnet.solvers.common import scene_pieces

    scene = kn.Scene(kn.lattice3d(8, 8, 8), kn.Prony.paper(), kn.Step(1e-3), strain="green",
                     t_end=1.0)
    asm = Assembly(scene)
    assert not asm._factorizer.band
    path, _, why = ida._choose_path(asm, "auto", scene_pieces(scene))
    assert path == "embedded" and why is None


@pytest.mark.parametrize("network, ordering, loops",
                         [(kn.lattice3d(7, 6, 5), "nd", False), (kn.lattice(9, 7), "mmd", True)],
                         ids=["lattice3d-7x6x5-nd", "lattice-9x7-mmd"])
def test_compiled_cholesky_solve_on_relaxed_supernodes(network, ordering, loops):
    """On relaxed supernodes, where the solve runs the others through ``dtrsv`` and
    ``dgemv`` and small ones (the 2-D minimum-degree case has some) in loops: several
    right-hand sides, each solved in place and out of place, match triangular solves
    with the factor's ``L`` (scipy's, of the permuted system) and a dense solve of
    ``A``, and repeated solves leave the factor untouched."""
    import scipy.linalg as sla

    from kelvinnet.assembly.sparse_ldl import _OLPI, supernodal_solve

    indices, indptr, n = _pattern(network)
    pat = SparseLDLPattern(indices, indptr, n, coords=_coords(network), ordering=ordering)
    ncol = np.diff(pat.supernodes)
    ib = pat.int_block
    Lpi = ib[ib[_OLPI]: ib[_OLPI] + pat.nsuper + 1]  # the row counts
    nrow = np.diff(Lpi)
    assert np.any(nrow * ncol <= 32) == loops
    assert np.any((nrow * ncol > 32) & (nrow > ncol))  # a dgemv below a dtrsv
    assert np.any(ncol > 1)  # relaxed: several columns per supernode
    rng = np.random.default_rng(11)
    data = _random_symmetric(indices, indptr, n, rng, 1e-2)
    A = sps.csc_matrix((data, indices, indptr), shape=(n, n))
    f = pat.factorize(data)
    L = f.L().toarray()
    B = rng.standard_normal((n, 5))
    dense = np.linalg.solve(A.toarray(), B)
    cond = np.linalg.cond(A.toarray())
    factor = f.float_block[:pat.float_entries].copy()
    for k in range(B.shape[1]):
        b = B[:, k].copy()
        x = f.solve(b)
        y = sla.solve_triangular(L, b[pat.perm], lower=True)
        z = np.empty(n)
        z[pat.perm] = sla.solve_triangular(L.T, y, lower=False)
        assert np.max(np.abs(x - z)) <= 1e-13 * np.max(np.abs(z))
        assert np.max(np.abs(x - dense[:, k])) <= 1e-14 * cond * np.max(np.abs(dense[:, k]))
        supernodal_solve(f.int_block, f.float_block, b, b)  # in place
        assert np.array_equal(b, x)
    assert np.array_equal(f.float_block[:pat.float_entries], factor)


@pytest.mark.parametrize("network, ordering", [(kn.lattice3d(3, 4, 3), "auto"),
                                               (kn.lattice3d(3, 4, 3), "mmd"),
                                               (kn.lattice(6, 5), "auto")])
def test_post_ordered_tree_and_counts_match_a_dense_symbolic_elimination(network, ordering):
    """The elimination tree and the fill of the post-ordered matrix (renamed from the
    first order's, not recomputed) against a boolean dense elimination of the permuted
    pattern: each column's rows below the diagonal, its parent the first of them."""
    indices, indptr, n = _pattern(network)
    coords = _coords(network) if ordering == "auto" else None
    pat = SparseLDLPattern(indices, indptr, n, coords=coords, ordering=ordering)
    A = sps.csc_matrix((np.ones(len(indices)), indices, indptr), shape=(n, n)).toarray() != 0
    F = A[np.ix_(pat.perm, pat.perm)].copy()
    parent = np.full(n, -1)
    for j in range(n):  # eliminating j joins its rows below into a clique
        below = np.flatnonzero(F[j + 1:, j]) + j + 1
        F[np.ix_(below, below)] = True
        if below.size:
            parent[j] = below[0]
    assert np.array_equal(pat.parent, parent)
    assert pat.lnnz == int(np.tril(F, -1).sum())


@pytest.mark.parametrize("seed", range(4))
def test_linear_time_sorts_of_the_analysis_match_numpy_and_scipy(seed):
    """The symbolic analysis's counting sorts against the library routines they stand
    for: the CSC of an entry list against ``lexsort`` (duplicates, empty columns and
    int32 input included), the distinct positions against ``np.unique(axis=0)`` (ties
    in the first coordinates, a negative zero), and the node graph against scipy's
    symmetrized pattern without its diagonal."""
    from kelvinnet.assembly.sparse_ldl import _csc_sorted, _graph, _unique_rows

    rng = np.random.default_rng(seed)
    n = 40 + 17 * seed
    r = rng.integers(0, n, 5 * n)
    c = rng.integers(0, n - 5, 5 * n)  # the last columns stay empty
    indptr, indices = _csc_sorted(r.astype(np.int32), c.astype(np.int32), n)
    order = np.lexsort((r, c))
    assert np.array_equal(indptr, np.searchsorted(c[order], np.arange(n + 1)))
    assert np.array_equal(indices, r[order])

    X = rng.integers(0, 3, (n, 3)).astype(float)
    X[rng.integers(0, n)] = [-0.0, 0.0, 1.0]
    U, node = _unique_rows(X)
    U_ref, node_ref = np.unique(X, axis=0, return_inverse=True)
    assert np.array_equal(U, U_ref) and np.array_equal(node, node_ref.ravel())
    assert np.array_equal(U[node], X)

    m = 25
    a, b = rng.integers(0, m, 60), rng.integers(0, m, 60)
    gp, gi = _graph(a, b, m)
    G = sps.csr_matrix((np.ones(a.size), (a, b)), shape=(m, m))
    G = (G + G.T).tocsr()
    G.setdiag(0)
    G.eliminate_zeros()
    G.sort_indices()
    assert np.array_equal(gp, G.indptr) and np.array_equal(gi, G.indices)


def test_a_dropped_factorization_leaves_its_block_to_the_next():
    """The float block of a dropped factorization is the next one's (memory already
    faulted in), zeroed where ``L`` goes, so the next factorization is the same to the
    bit as one in a new block; a block that anything still holds (a view, the array
    itself) is never handed on."""
    network = kn.lattice3d(4, 3, 3)
    indices, indptr, n = _pattern(network)
    pat = SparseLDLPattern(indices, indptr, n, coords=_coords(network))
    rng = np.random.default_rng(7)
    d1, d2 = (_random_symmetric(indices, indptr, n, rng, 1.0) for _ in range(2))
    b = rng.standard_normal(n)
    fresh = pat.factorize(d2)
    x_fresh, L_fresh = fresh.solve(b), fresh.float_block.copy()
    del fresh
    pat.drop_spare()
    f = pat.factorize(d1)
    addr = f.float_block.ctypes.data
    del f  # nothing else holds it: kept
    g = pat.factorize(d2)
    assert g.float_block.ctypes.data == addr
    assert np.array_equal(g.float_block[: pat.float_entries], L_fresh[: pat.float_entries])
    assert np.array_equal(g.solve(b), x_fresh)
    view = g.float_block[:5]
    del g  # a view still reads it: not handed on
    h = pat.factorize(d1)
    assert h.float_block.ctypes.data != addr and view.base is not None
    held = h.float_block
    del h
    assert pat.factorize(d2).float_block is not held


def test_recycled_blocks_leave_a_3d_solve_unchanged(monkeypatch):
    """A 3-D green creep-recovery on the sparse Cholesky (restarts at 0 and 40 s, whose
    tangents and the embedded driver pass their float blocks on): the same steps, the
    same counts and the same response, bit for bit, as with a new block for every
    factorization; and the pattern keeps no block after the solve."""
    from kelvinnet.assembly import factor, sparse_ldl, system

    monkeypatch.setattr(factor, "BAND_FILL_LIMIT", 0.0)
    # as on the large lattices: no tangent kept between solves (a kept one keeps its block)
    monkeypatch.setattr(system, "TANGENT_MEMO_MAX_FREE", 0)
    spec, load = kn.Prony.paper(), kn.OnOff(0.02, 0.0, 40.0)
    t_eval = np.linspace(0.0, 80.0, 41)
    taken = []
    take = sparse_ldl.SparseLDLPattern.take_block

    def counted(self):
        with self._spare_lock:
            taken.append(self._spare is not None)
        return take(self)

    monkeypatch.setattr(sparse_ldl.SparseLDLPattern, "take_block", counted)
    scene = kn.Scene(kn.lattice3d(4, 4, 3), spec, load, strain="green", t_end=80.0)
    reused = kn.solve(scene, rtol=1e-6, t_eval=t_eval)
    assert reused.stats.extra["schur_factorization"] == "compiled-cholesky"
    # the driver takes the tolerance scales' block, and the restart at 40 s the first
    # restart's
    assert taken == [False, True, False, True], taken
    pattern = Assembly.shared(scene)._factorizer.sparse_pattern
    assert pattern._spare is None

    def fresh(self):
        return np.zeros(self.float_size)

    monkeypatch.setattr(sparse_ldl.SparseLDLPattern, "take_block", fresh)
    scene = kn.Scene(kn.lattice3d(4, 4, 3), spec, load, strain="green", t_end=80.0)
    new = kn.solve(scene, rtol=1e-6, t_eval=t_eval)
    assert reused.stats.steps == new.stats.steps
    assert reused.stats.factorizations == new.stats.factorizations
    assert reused.stats.extra == new.stats.extra
    assert np.array_equal(reused.response, new.response)
    assert np.array_equal(reused.displacement, new.displacement)
    assert np.array_equal(reused.stress, new.stress)
