"""The scatter of per-link blocks into the displacement system (Assembly._displacement_map)
against an independent construction: every link's dim x dim blocks written out as COO
triplets and summed by scipy, on networks with clamped, prescribed and partly held
nodes."""

import numpy as np
import pytest
import scipy.sparse as sps

import kelvinnet as kn
from kelvinnet.assembly import Assembly


def _reference(asm):
    """K_xx's pattern (CSC, sorted) and the matrix mapping per-link blocks to its data,
    from every link's four blocks as COO triplets (rows and columns of free dofs)."""
    dim, nl = asm.dim, asm.n_links
    rows, cols, vals, coef = [], [], [], []
    for k in range(nl):
        for p, sp_ in ((asm.a[k], -1.0), (asm.b[k], 1.0)):
            for q, sq in ((asm.a[k], -1.0), (asm.b[k], 1.0)):
                for i in range(dim):
                    for j in range(dim):
                        r, c = asm.y_of_dof[p * dim + i], asm.y_of_dof[q * dim + j]
                        if r >= 0 and c >= 0:
                            rows.append(r); cols.append(c)
                            vals.append((i * dim + j) * nl + k); coef.append(sp_ * sq)
    nf = asm.n_free
    pattern = sps.csc_matrix((np.ones(len(rows)), (rows, cols)), shape=(nf, nf))
    pattern.sum_duplicates()
    pattern.sort_indices()
    # the data position of each triplet in that pattern
    pos = np.array([pattern.indptr[c] + np.searchsorted(
        pattern.indices[pattern.indptr[c]: pattern.indptr[c + 1]], r) for r, c in zip(rows, cols)])
    M = sps.csr_matrix((coef, (pos, vals)), shape=(pattern.nnz, dim * dim * nl))
    return pattern, M


def _scenes():
    lat = kn.lattice(5, 4)
    yield "lattice force", kn.Scene(lat, kn.Prony.paper(), kn.Step(0.01), t_end=1.0)
    yield "lattice displacement", kn.Scene(lat, kn.Prony.paper(), kn.Step(0.01), t_end=1.0,
                                           control="displacement")
    yield "lattice3d", kn.Scene(kn.lattice3d(3, 3, 2), kn.Prony.paper(), kn.Step(0.01),
                                t_end=1.0)
    yield "device", kn.Scene(kn.device(), kn.Prony.paper(), kn.Step(0.01), t_end=1.0)
    # links out of order and reversed, a clamped node, one with its y component held
    pos = np.array([[0, 0], [1, 0], [0, 1], [1, 1], [2, 1.5]], float)
    links = np.array([[3, 2], [0, 1], [1, 3], [2, 0], [0, 3], [4, 3], [1, 4]])
    fixed = np.array([[True, True], [False, True], [False, False], [False, False],
                      [False, False]])
    net = kn.Network(pos, links, fixed=fixed, loaded=np.array([3]), direction=[0.0, 1.0])
    yield "irregular", kn.Scene(net, kn.Prony.paper(), kn.Step(0.01), t_end=1.0)


@pytest.mark.parametrize("name,scene", list(_scenes()), ids=[n for n, _ in _scenes()])
def test_displacement_map_matches_the_triplet_construction(name, scene):
    asm = Assembly(scene)
    scatter, indices, indptr = asm._displacement_map
    pattern, M = _reference(asm)
    assert indices.dtype == np.int32 and indptr.dtype == np.int32
    assert np.array_equal(indptr, pattern.indptr) and np.array_equal(indices, pattern.indices)
    assert scatter.shape == M.shape
    assert (scatter.to_scipy() != M).nnz == 0
    # in scipy's canonical form, so that its product sums as scipy's does
    M.sort_indices()
    for name in ("indptr", "indices", "data"):
        assert np.array_equal(getattr(scatter, name), getattr(M, name)), name
    # and so the matrix it builds, to the last bit, from random link blocks
    v = np.random.default_rng(1).standard_normal(scatter.shape[1])
    assert np.array_equal(scatter @ v, M @ v)
    K = asm.displacement_operator([p for p in v.reshape(asm.dim * asm.dim, -1)]
                                  + [np.zeros(asm.n_links)] * (2 * asm.dim))
    x = np.random.default_rng(2).standard_normal(asm.n_free)
    ref = sps.csc_matrix((M @ v, pattern.indices, pattern.indptr), shape=pattern.shape)
    assert np.array_equal(K @ x, ref @ x)


@pytest.mark.parametrize("net", [kn.lattice(7, 5), kn.lattice3d(3, 3, 2), kn.device()],
                         ids=["lattice", "lattice3d", "device"])
def test_gather_is_the_transpose_of_the_link_force_scatter(net):
    """The gather of relative displacements, built row by row, is the scatter of link
    forces transposed by scipy (data, indices and pointers alike)."""
    asm = Assembly(kn.Scene(net, kn.Prony.paper(), kn.Step(0.01), t_end=1.0))
    G, ref = asm.gather_full, asm.scatter_full.T.tocsr()
    ref.sort_indices()
    for name in ("indptr", "indices", "data"):
        assert np.array_equal(getattr(G, name), getattr(ref, name)), name
