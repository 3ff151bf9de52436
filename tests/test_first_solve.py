"""What a fresh process needs before its first solve: the connected components and the
reverse Cuthill-McKee order without scipy's graph module, a package import that loads
neither scipy nor numba (every public name still there), a banded solve without
scipy.sparse.linalg, the printed link-law code kept on disk (no sympy when it is
there, invalidated when its key or the symbolic sources change, harmless when the
cache cannot be written), the SUNDIALS binding without scikit-sundae's Python layer."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sps
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components as csgraph_components
from scipy.sparse.csgraph import reverse_cuthill_mckee as scipy_rcm

import kelvinnet as kn
from kelvinnet import cache
from kelvinnet.assembly import ordering
from kelvinnet.assembly.ordering import reverse_cuthill_mckee
from kelvinnet.model.network import connected_components


def _reference(n, links):
    graph = coo_matrix((np.ones(len(links)), (links[:, 0], links[:, 1])), shape=(n, n))
    return csgraph_components(graph, directed=False)[1]


@pytest.mark.parametrize("seed", range(12))
def test_components_match_scipys_labels(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 400))
    m = int(rng.integers(0, 2 * n))
    links = rng.integers(0, n, size=(m, 2))
    label = connected_components(n, links)
    ref = _reference(n, links)
    np.testing.assert_array_equal(label, ref)  # same parts, same numbering


def test_components_of_long_chains_and_isolated_nodes():
    # A path numbered backwards (the worst order for hooking onto the lowest root),
    # a shuffled path, and nodes no link touches.
    n = 3000
    backwards = np.column_stack([np.arange(999, 0, -1), np.arange(998, -1, -1)])
    perm = np.random.default_rng(1).permutation(np.arange(1000, 2000))
    shuffled = np.column_stack([perm[:-1], perm[1:]])
    links = np.concatenate([backwards, shuffled])
    label = connected_components(n, links)
    np.testing.assert_array_equal(label, _reference(n, links))
    assert label.max() + 1 == 2 + 1000  # two paths and 1000 isolated nodes
    assert connected_components(5, np.zeros((0, 2), dtype=int)).tolist() == [0, 1, 2, 3, 4]


def test_network_components_and_floating_parts():
    net = kn.lattice(4, 3)
    assert net.components().tolist() == [0] * net.n_nodes
    fixed = np.zeros((4, 2), dtype=bool)
    fixed[0] = True
    two = kn.Network(positions=[[0.0, 0.0], [1.0, 0.0], [5.0, 0.0], [6.0, 0.0]],
                     links=[[0, 1], [3, 2]], fixed=fixed, loaded=[1], direction=[1.0, 0.0])
    assert two.components().tolist() == [0, 0, 1, 1]
    assert two.floating_nodes(fixed.any(axis=1)).tolist() == [2, 3]


def _symmetric_pattern(rng, n, diagonal):
    m = int(rng.integers(0, 4 * n))
    r, c = rng.integers(0, n, m), rng.integers(0, n, m)
    A = sps.csr_matrix((np.ones(m, dtype=np.int8), (r, c)), shape=(n, n))
    A = ((A + A.T) != 0).astype(np.int8)
    if diagonal:
        A = A + sps.identity(n, dtype=np.int8, format="csr")
    return sps.csr_matrix(A)


@pytest.mark.parametrize("seed", range(40))
def test_reverse_cuthill_mckee_is_scipys_permutation(seed):
    # Random symmetric patterns: several components, isolated nodes, many equal
    # degrees (the order among them is where an implementation could differ).
    rng = np.random.default_rng(seed)
    A = _symmetric_pattern(rng, int(rng.integers(1, 300)), diagonal=seed % 2 == 0)
    perm = reverse_cuthill_mckee(A.indices, A.indptr, A.shape[0])
    assert perm.dtype == np.int64
    np.testing.assert_array_equal(perm, scipy_rcm(A, symmetric_mode=True))


@pytest.mark.parametrize("net", [kn.lattice(20, 20), kn.lattice(7, 13), kn.chain(300),
                                 kn.lattice3d(5, 4, 3)], ids=["20x20", "7x13", "chain", "3d"])
def test_reverse_cuthill_mckee_of_displacement_systems_is_scipys(net):
    from kelvinnet.assembly import Assembly
    scene = kn.Scene(net, kn.Prony.paper(), kn.OnOff(0.02, 0.0, 40.0), strain="green",
                     t_end=80.0)
    f = Assembly(scene)._factorizer
    cols = np.repeat(np.arange(f.n), np.diff(f.indptr))
    A = sps.csr_matrix((np.ones(f.nnz, dtype=np.int8), (np.asarray(f.indices), cols)),
                       shape=(f.n, f.n))
    ref = scipy_rcm(A, symmetric_mode=True)
    np.testing.assert_array_equal(reverse_cuthill_mckee(A.indices, A.indptr, f.n), ref)
    np.testing.assert_array_equal(f._perm, ref)  # what the banded Cholesky uses


def test_reverse_cuthill_mckee_above_the_python_limit_is_scipys(monkeypatch):
    A = _symmetric_pattern(np.random.default_rng(7), 200, diagonal=True)
    monkeypatch.setattr(ordering, "PYTHON_MAX_NONZEROS", A.nnz - 1)
    np.testing.assert_array_equal(reverse_cuthill_mckee(A.indices, A.indptr, 200),
                                  scipy_rcm(A, symmetric_mode=True))
    assert reverse_cuthill_mckee(np.zeros(0, np.int32), np.zeros(1, np.int32), 0).size == 0


# -- what importing the package and a first banded solve load ------------------------------
def _fresh(code: str) -> str:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["PYTHONPATH"] = str(Path(kn.__file__).resolve().parent.parent)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=600, env=env)
    assert out.returncode == 0, out.stderr[-3000:]
    return out.stdout.strip().splitlines()[-1]


LAZY_MODULES = ("kelvinnet.analysis.crosscheck", "kelvinnet.model.kernels",
                "kelvinnet.model.measured", "kelvinnet.solvers.stepper")


def test_importing_kelvinnet_loads_neither_scipy_nor_numba_nor_sympy():
    line = _fresh("import sys, json\nimport kelvinnet\n"
                  "print(json.dumps([kelvinnet.__file__, sorted({m.split('.')[0] for m in "
                  "sys.modules if m.split('.')[0] in ('scipy', 'numba', 'sympy', "
                  f"'llvmlite', 'sksundae')}}), [m for m in {LAZY_MODULES!r} "
                  "if m in sys.modules]]))")
    where, heavy, lazy = json.loads(line)
    assert Path(where).resolve() == Path(kn.__file__).resolve()
    assert heavy == []
    assert lazy == []  # imported on first use of their names


def test_every_public_name_resolves_to_its_modules_object():
    import importlib
    for name in kn.__all__:
        assert getattr(kn, name) is not None, name
    assert set(kn.__all__) <= set(dir(kn))
    for name, module in kn._LAZY.items():
        assert name in kn.__all__
        assert getattr(kn, name) is getattr(importlib.import_module(module, "kelvinnet"), name)
    with pytest.raises(AttributeError, match="no attribute 'not_a_name'"):
        kn.not_a_name


def test_a_banded_solve_loads_no_sparse_linalg_and_no_graph_module():
    line = _fresh("""
import sys, json
import kelvinnet as kn
sc = kn.Scene(kn.lattice(5, 4), kn.Prony.paper(), kn.OnOff(0.02, 0.0, 40.0), strain="green",
              t_end=80.0)
sol = kn.solve(sc, rtol=1e-6)
print(json.dumps([sol.stats.extra.get("linsolver"),
                  sol.stats.extra.get("schur_factorization"),
                  sorted(m for m in sys.modules if m.startswith(("scipy.sparse.linalg",
                                                                 "scipy.sparse.csgraph")))]))
""")
    path, factorization, loaded = json.loads(line)
    assert (path, factorization) == ("embedded", "banded-cholesky")
    assert loaded == []


# -- the disk cache of derived (printed) code ------------------------------------------
@pytest.fixture
def fresh_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("KELVINNET_CACHE_DIR", str(tmp_path / "cache"))
    cache._root.cache_clear()
    yield tmp_path / "cache"
    cache._root.cache_clear()


def test_derived_is_built_once_and_reused(fresh_cache):
    calls = []

    def build():
        calls.append(1)
        return {"source": "x = 1\n"}

    assert cache.derived("probe", "k1", build) == {"source": "x = 1\n"}
    assert cache.derived("probe", "k1", build) == {"source": "x = 1\n"}
    assert len(calls) == 1
    files = list((fresh_cache / "derived").glob("probe_*.json"))
    assert len(files) == 1 and json.loads(files[0].read_text())["key"] == "k1"


def test_derived_is_rebuilt_when_the_key_or_the_sources_change(fresh_cache, monkeypatch):
    assert cache.derived("probe", "k1", lambda: "one") == "one"
    assert cache.derived("probe", "k2", lambda: "two") == "two"  # another key
    assert cache.derived("probe", "k1", lambda: "unused") == "one"
    # An edit of the symbolic or printing sources changes the stamp: nothing is reused.
    stamp = cache._derivation_stamp()
    monkeypatch.setattr(cache, "_derivation_stamp", lambda: stamp + "-edited")
    assert cache.derived("probe", "k1", lambda: "one, reprinted") == "one, reprinted"


def test_derivation_stamp_covers_the_symbolic_sources():
    assert "symbolic/loops.py" in cache._DERIVATION_SOURCES
    assert "symbolic/expressions.py" in cache._DERIVATION_SOURCES
    assert "model/strain.py" in cache._DERIVATION_SOURCES
    assert "model/elastic.py" in cache._DERIVATION_SOURCES
    for rel in cache._DERIVATION_SOURCES:
        assert (Path(cache.__file__).parent / rel).is_file()


def test_derived_entry_with_another_key_or_corrupt_is_not_used(fresh_cache):
    cache.derived("probe", "k1", lambda: "one")
    (path,) = (fresh_cache / "derived").glob("probe_*.json")
    entry = json.loads(path.read_text())
    entry["key"] = "k0"  # as if two keys hashed alike: the full key is checked
    path.write_text(json.dumps(entry))
    assert cache.derived("probe", "k1", lambda: "rebuilt") == "rebuilt"
    path.write_text("{not json")
    assert cache.derived("probe", "k1", lambda: "rebuilt again") == "rebuilt again"


def test_derived_without_a_writable_directory_builds_every_time(fresh_cache, monkeypatch):
    blocker = fresh_cache.parent / "a-file"
    blocker.write_text("")
    monkeypatch.setattr(cache, "_derived_dir", lambda: blocker / "derived")  # cannot exist
    calls = []
    for _ in range(2):
        assert cache.derived("probe", "k1", lambda: calls.append(1) or "v") == "v"
    assert len(calls) == 2


def _kernels_and_sources(strain, energy):
    """The numpy kernels' values and the printed loop sources of one law, in a new
    process (so that nothing but the disk cache carries over)."""
    code = f"""
import json, sys
import numpy as np
import kelvinnet as kn
from kelvinnet.symbolic.expressions import link_kernels
from kelvinnet.symbolic.loops import residual_source, jacobian_source, _fields_source
law = {energy}
k = link_kernels({strain!r}, law, 2.5, 2)
rng = np.random.default_rng(0)
args = [rng.normal(size=7) * s for s in (0.1, 0.1, 1.0, 1.0, 0.3)]
out = {{name: [np.asarray(v).tolist() for v in getattr(k, name)(*args)]
        for name in ("residual", "jacobian", "strain", "stress")}}
out["constant"] = k.constant_stiffness
ex = k.expressions
out["sources"] = [residual_source(ex, 2), residual_source(ex, 2, zero=False),
                  jacobian_source(ex, 2), _fields_source(ex, 2)]
out["sympy"] = "sympy" in sys.modules
print(json.dumps(out))
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=os.environ.copy(), timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


_QUARTIC = ("kn.Energy(__import__('sympy').Symbol('K') * __import__('sympy').Symbol('e')**2 / 2"
            " + __import__('sympy').Symbol('K') * __import__('sympy').Symbol('e')**4)")


@pytest.mark.parametrize("strain,energy,constant", [("green", "kn.Quadratic()", False),
                                                    ("stretch", "kn.Fung(3.0)", False),
                                                    ("linear", "kn.Quadratic()", True),
                                                    ("linear", _QUARTIC, False)])
def test_printed_code_from_disk_equals_code_printed_afresh(fresh_cache, strain, energy,
                                                           constant):
    first = _kernels_and_sources(strain, energy)  # an empty cache: derived with sympy
    assert first["sympy"]
    second = _kernels_and_sources(strain, energy)  # from disk
    assert second["sympy"] == ("Energy" in energy)  # a user's energy is sympy itself
    assert second == {**first, "sympy": second["sympy"]}
    assert first["constant"] is constant


def test_builtin_laws_need_no_sympy_and_keep_their_checks():
    code = """
import sys, kelvinnet as kn
laws = [kn.Quadratic(), kn.Fung(4.0)]
print("sympy" in sys.modules, [l.key for l in laws], laws[0] == kn.Quadratic(),
      laws[1] == kn.Fung(4.0), laws[1] == kn.Fung(5.0))
W = laws[1].energy  # built on first use
e = kn.model.elastic.symbols()[0]
print("sympy" in sys.modules, laws[1].for_modulus(2.0).subs(e, 0) == 0)
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-3000:]
    first, second = out.stdout.strip().splitlines()
    assert first == ("False ['quadratic', 'fung:0x1.0000000000000p+2'] True True False")
    assert second == "True True"


def test_builtin_energies_are_the_documented_formulas():
    import sympy as sp
    e, K = sp.Symbol("e", real=True), sp.Symbol("K", positive=True)
    assert sp.simplify(kn.Quadratic().energy - K * e**2 / 2) == 0
    b = 3.0
    W = kn.Fung(b).energy
    sigma = sp.diff(W, e)
    assert sp.simplify(sigma - K / b * (sp.exp(b * e) - 1)) == 0
    # the checks the built-in laws skip hold: W'(0) = 0, W''(0) = K, for any modulus
    for law in (kn.Quadratic(), kn.Fung(b), kn.Fung(40.0)):
        for modulus in (1e-6, 1.0, 2.5e9):
            law.for_modulus(modulus)
            kn.model.elastic.ElasticLaw(law.energy, law.name).check_modulus(modulus)


def test_a_user_law_equal_to_a_builtin_one_shares_the_block():
    import sympy as sp
    e, K = sp.symbols("e K")
    user = kn.Material(kn.Prony.paper(), energy=kn.Energy(K * e**2 / 2, name="mine"))
    builtin = kn.Material(kn.Prony.paper())
    assert user.same_law(builtin) and builtin.same_law(user)
    assert not kn.Material(kn.Prony.paper(), energy="fung").same_law(builtin)


def test_embedded_binding_does_not_import_scikit_sundaes_python_layer():
    code = """
import sys
from kelvinnet.solvers.sundials import binding
lib = binding.load()
print(lib.version, "sksundae" in sys.modules, "scipy.optimize" in sys.modules)
import sksundae._cy_common as common  # scikit-sundae's own report, for comparison
print(repr((common.SUNDIALS_VERSION, common.SUNDIALS_INT_TYPE)) == repr(binding._build_config()))
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-3000:]
    first, second = out.stdout.strip().splitlines()
    assert first == "(7, 9, 0) False False"
    assert second == "True"  # the build file says what the compiled module reports


def test_a_kernel_that_cannot_be_kept_is_lambdified_and_not_stored(fresh_cache, monkeypatch):
    from kelvinnet.symbolic import expressions as X
    args = [np.linspace(-0.1, 0.1, 5), np.linspace(0.05, -0.02, 5), np.ones(5), np.zeros(5),
            np.linspace(0.0, 0.3, 5)]
    X._cached.cache_clear()
    kept = X.link_kernels("green", kn.Fung(2.0), 1.5, 2)
    expected = {n: [np.asarray(v) for v in getattr(kept, n)(*args)] for n in X._KERNELS}
    X._cached.cache_clear()
    for f in (fresh_cache / "derived").glob("link_kernels_*.json"):
        f.unlink()
    real = X._kernel_source
    monkeypatch.setattr(X, "_kernel_source",
                        lambda a, e: None if len(e) == 1 else real(a, e))  # strain, stress
    unkept = X.link_kernels("green", kn.Fung(2.0), 1.5, 2)
    X._cached.cache_clear()
    assert not list((fresh_cache / "derived").glob("link_kernels_*.json"))
    for name in X._KERNELS:
        got = getattr(unkept, name)(*args)
        assert len(got) == len(expected[name])
        for g, e in zip(got, expected[name]):
            np.testing.assert_array_equal(g, e)


def test_a_printed_source_is_read_from_the_disk_once_per_process(monkeypatch):
    """Every solve names its callbacks' compiled code by their printed sources: after
    the first time, a process has them without reading the disk cache again."""
    from kelvinnet.assembly import Assembly
    from kelvinnet.symbolic import loops

    scene = kn.Scene(kn.lattice(3, 3), kn.Prony.paper(), kn.OnOff(0.02, 0.0, 40.0),
                     strain="green", t_end=80.0)
    ex = Assembly(scene).kernels.expressions
    monkeypatch.setattr(loops, "_PRINTED", {})
    reads = []
    real = loops.derived
    monkeypatch.setattr(loops, "derived", lambda *a: reads.append(a[0]) or real(*a))
    first = [loops.residual_source(ex, 2), loops.jacobian_source(ex, 2)]
    again = [loops.residual_source(ex, 2), loops.jacobian_source(ex, 2)]
    assert again == first
    assert reads == ["residual_source", "jacobian_source"]
    assert loops.residual_source(ex, 2, False) != first[0]  # another key: its own source
    assert reads[-1] == "residual_source"
