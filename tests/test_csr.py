"""The numpy CSR and CSC matrices of the banded path (kelvinnet.assembly.csr) against
scipy.sparse: the same canonical arrays from the same triplets, the same rows, and
products with the same bits (each row summed in column order from zero)."""

import numpy as np
import pytest
import scipy.sparse as sps

from kelvinnet.assembly.csr import CSC, CSR


def _triplets(rng, n_rows, n_cols, nnz):
    """Distinct positions in random order, with values of mixed magnitude (so that the
    order of a row's sum shows in its last bits)."""
    flat = rng.choice(n_rows * n_cols, size=nnz, replace=False)
    values = rng.standard_normal(nnz) * 10.0 ** rng.integers(-8, 8, nnz)
    return flat // n_cols, flat % n_cols, values


@pytest.mark.parametrize("shape,nnz", [((7, 5), 0), ((1, 1), 1), ((40, 30), 300),
                                       ((200, 500), 5000), ((50, 3), 150)])
def test_triplets_give_scipys_canonical_arrays_and_products(shape, nnz):
    rng = np.random.default_rng(nnz)
    rows, cols, values = _triplets(rng, *shape, nnz)
    A = CSR.from_triplets(rows, cols, values, shape)
    ref = sps.csr_matrix((values, (rows, cols)), shape=shape)
    ref.sort_indices()
    assert A.nnz == ref.nnz and A.shape == ref.shape
    for name in ("indptr", "indices", "data"):
        assert np.array_equal(getattr(A, name), getattr(ref, name)), name
    x = rng.standard_normal(shape[1]) * 10.0 ** rng.integers(-8, 8, shape[1])
    assert np.array_equal(A @ x, ref @ x)
    X = rng.standard_normal((shape[1], 4))
    assert np.array_equal(A @ X, ref @ X)
    assert (A.to_scipy() != ref).nnz == 0


def test_repeated_positions_are_refused():
    with pytest.raises(ValueError, match="repeated positions"):
        CSR.from_triplets(np.array([1, 0, 1]), np.array([2, 0, 2]), np.ones(3), (2, 3))


def test_rows_taken_as_scipy_takes_them():
    rng = np.random.default_rng(3)
    rows, cols, values = _triplets(rng, 60, 40, 700)
    A = CSR.from_triplets(rows, cols, values, (60, 40))
    ref = sps.csr_matrix((values, (rows, cols)), shape=(60, 40))
    for take in (np.array([5, 0, 59, 5, 17]), np.arange(60)[::-3], np.array([], dtype=int)):
        part, expect = A.take_rows(take), ref[take].tocsr()
        expect.sort_indices()
        assert part.shape == expect.shape
        for name in ("indptr", "indices", "data"):
            assert np.array_equal(getattr(part, name), getattr(expect, name)), name


def test_csc_product_has_scipys_bits():
    rng = np.random.default_rng(4)
    rows, cols, values = _triplets(rng, 80, 70, 1500)
    ref = sps.csc_matrix((values, (rows, cols)), shape=(80, 70))
    ref.sort_indices()
    A = CSC(ref.data, ref.indices, ref.indptr, ref.shape)
    x = rng.standard_normal(70) * 10.0 ** rng.integers(-8, 8, 70)
    assert np.array_equal(A @ x, ref @ x)
    with pytest.raises(ValueError, match="x has shape"):
        A @ np.ones(71)


def test_arrays_the_compiled_products_cannot_take_are_refused():
    ok = dict(data=np.ones(2), indices=np.array([0, 1], np.int32),
              indptr=np.array([0, 1, 2], np.int32), shape=(2, 2))
    CSR(**ok), CSC(**ok)
    for bad, match in ((dict(indices=np.array([0, 1], np.int16)), "indices and indptr"),
                       (dict(indptr=np.array([0, 1, 2], np.int64)), "indices and indptr"),
                       (dict(data=np.ones(2, np.float32)), "data: float64"),
                       (dict(shape=(3, 2)), "indptr: 4 pointers")):
        for cls in (CSR, CSC):
            if cls is CSC and "shape" in bad:
                bad = dict(shape=(2, 3))
            with pytest.raises(ValueError, match=match):
                cls(**dict(ok, **bad))


@pytest.mark.parametrize("index", [np.int32, np.int64])
def test_both_index_types_give_scipys_bits(index):
    rng = np.random.default_rng(5)
    rows, cols, values = _triplets(rng, 30, 20, 200)
    A = CSR.from_triplets(rows, cols, values, (30, 20), index_dtype=index)
    ref = sps.csr_matrix((values, (rows, cols)), shape=(30, 20))
    x = rng.standard_normal(20) * 10.0 ** rng.integers(-8, 8, 20)
    assert A.indices.dtype == index and np.array_equal(A @ x, ref @ x)
    C = CSC(A.data, A.indices, A.indptr, (20, 30))  # the transpose, read as CSC
    y = rng.standard_normal(30)
    assert np.array_equal(C @ y, ref.T.tocsc() @ y)


def test_empty_shapes():
    """Products of matrices without entries are float zeros (np.bincount of no entries
    gives integers)."""
    A = CSR.from_triplets(np.array([], int), np.array([], int), np.array([]), (3, 0))
    for got in (A @ np.ones(0), A @ np.ones((0, 4))):
        assert got.dtype == np.float64 and not got.any()
    assert (A @ np.ones((0, 4))).shape == (3, 4)
    C = CSC(np.zeros(0), np.zeros(0, np.int32), np.zeros(3, np.int32), (4, 2))
    assert (C @ np.ones(2)).dtype == np.float64 and np.array_equal(C @ np.ones(2), np.zeros(4))
    E = CSR.from_triplets(np.array([], int), np.array([], int), np.array([]), (0, 0))
    assert (E @ np.ones(0)).dtype == np.float64
    B = CSR.from_triplets(np.array([0]), np.array([1]), np.array([2.0]), (2, 3))
    assert (B @ np.ones((3, 0))).shape == (2, 0)
    with pytest.raises(ValueError, match="x has shape"):
        B @ np.float64(1.0)


def test_large_matrices_keep_no_entry_index(monkeypatch):
    from kelvinnet.assembly import csr
    rng = np.random.default_rng(6)
    rows, cols, values = _triplets(rng, 30, 20, 200)
    ref = sps.csr_matrix((values, (rows, cols)), shape=(30, 20))
    x = rng.standard_normal(20)
    small = CSR.from_triplets(rows, cols, values, (30, 20))
    assert np.array_equal(small @ x, ref @ x) and "_entry_index" in small.__dict__
    monkeypatch.setattr(csr, "KEEP_ENTRY_INDEX", 199)
    large = CSR.from_triplets(rows, cols, values, (30, 20))
    for _ in range(2):
        assert np.array_equal(large @ x, ref @ x) and "_entry_index" not in large.__dict__
