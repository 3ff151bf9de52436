"""The embedded driver compiles, per scene, only the callbacks that scene calls: one
linear solve per factorization kind and layout, chosen at set-up (not a run-time branch
over every kind), and the vector operations and output loop of its own case."""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import kelvinnet as kn
from kelvinnet.assembly import Assembly
from kelvinnet.solvers.schur import SchurPreconditioner
from kelvinnet.solvers.sundials import binding as sundials
from kelvinnet.solvers.sundials import callbacks as cb
from kelvinnet.solvers.sundials import embedded, entry

SRC = Path(__file__).resolve().parent.parent / "src"


def _driver(strain, **scene):
    asm = Assembly(kn.Scene(kn.lattice(4, 3), kn.Prony.paper(), kn.Step(0.01), strain=strain,
                            t_end=1.0, **scene))
    return asm, embedded.EmbeddedIDA(asm, SchurPreconditioner(asm), 1e-8,
                                     np.full(asm.n_y, 1e-10))


def test_a_band_solve_compiles_no_other_factorization(tmp_path):
    """In a fresh process with an empty cache, compiling the affine solve for the band
    Cholesky types and compiles the elimination around it, and none of the other
    factorizations' solves (SuperLU's LU, its L D L^T, the supernodal Cholesky) nor the
    several-materials elimination: they have no compiled version in that process."""
    code = textwrap.dedent("""
        import json, sys
        sys.path.insert(0, sys.argv[1])
        from kelvinnet.assembly import compiled, sparse_ldl
        from kelvinnet.solvers.sundials import callbacks as cb
        cb.solve_callback("exact", cb._BAND, False)
        fns = {"schur_reduce": compiled.schur_reduce, "schur_expand": compiled.schur_expand,
               "set_cj": cb.set_cj, "lu_solve": cb.lu_solve, "ldl_solve": cb.ldl_solve,
               "supernodal_solve": sparse_ldl.supernodal_solve,
               "block_reduce": cb.block_reduce, "block_expand": cb.block_expand,
               "set_cj_blocks": cb.set_cj_blocks, "weighted_rms": cb.weighted_rms,
               "combine": cb.combine}
        print(json.dumps({k: len(f.overloads) for k, f in fns.items()}))
    """)
    env = dict(os.environ, KELVINNET_CACHE_DIR=str(tmp_path / "cache"))
    out = subprocess.run([sys.executable, "-c", code, str(SRC)], capture_output=True,
                         text=True, env=env)
    assert out.returncode == 0, out.stderr[-3000:]
    compiled = json.loads(out.stdout.strip().splitlines()[-1])
    assert compiled == {"schur_reduce": 1, "schur_expand": 1, "set_cj": 1, "lu_solve": 0,
                        "ldl_solve": 0, "supernodal_solve": 0, "block_reduce": 0,
                        "block_expand": 0, "set_cj_blocks": 0, "weighted_rms": 0,
                        "combine": 0}


def test_the_driver_asks_for_its_own_factorization_kind(monkeypatch):
    """Green strain on a narrow band: the direct solve and the setup compiled for the
    band Cholesky; with the band refused, for the supernodal Cholesky, a different
    cfunc.  The kind the callbacks hold is the one the parameter block says."""
    lib = sundials.load()
    asm, ida = _driver("green")
    with ida:
        assert ida.linear_solver == "direct"
        assert ida.compiled["kind"] == cb._BAND == ida.P[cb._KIND]
        band = ida.compiled["solve"]
        assert band is entry.solve_callback("direct", cb._BAND, False)
        assert ida.compiled["norm"] is None  # the compiled norm is for affine links only
        assert ida.compiled["combination"] is entry.combination_for(lib.index_t)
    monkeypatch.setattr(embedded, "PREFER_BAND", False)
    asm, ida = _driver("green")
    with ida:
        assert ida.compiled["kind"] == cb._SPLDL == ida.P[cb._KIND]
        assert ida.compiled["solve"] is entry.solve_callback("direct", cb._SPLDL, False)
        assert ida.compiled["solve"] is not band


def test_affine_links_ask_for_the_constant_factorizations_kind():
    """Linear strain: the exact (matrix-embedded) solve for the kind of the one
    factorization of ``K_xx``, with the compiled norm."""
    asm, ida = _driver("linear")
    with ida:
        assert ida.linear_solver == "exact"
        kind = {"banded-cholesky": cb._BAND, "compiled-cholesky": cb._SPLDL,
                "sparse-ldlt": cb._LDL, "superlu": cb._LU}[ida.schur_kind]
        assert ida.compiled["kind"] == kind == ida.P[cb._KIND]
        assert ida.compiled["solve"] is entry.solve_callback("exact", kind, False)
        assert ida.compiled["ops"]["solve"] is ida.compiled["solve"]
        assert ida.compiled["norm"] is not None


@pytest.mark.parametrize("args, name", [(("newton", cb._BAND, False), "mode"),
                                        (("exact", 7, False), "kind")])
def test_solve_callback_rejects_unknown_modes_and_kinds(args, name):
    with pytest.raises(ValueError, match=name):
        cb.solve_callback(*args)


def test_compiled_only_helpers_refuse_python_calls():
    with pytest.raises(TypeError, match="compiled code only"):
        cb.apply_inverse(None, None, None, None, cb._BAND, 0)


def test_the_compile_profile_runs_and_reports_per_function(tmp_path):
    """benchmarks/compile_profile.py in a fresh process (it wraps numba's classes, so
    not in this one): a small scene, a line per compiled or loaded function.  Numba's
    own code (``KELVINNET_NATIVE=0``): with a warm cache the shared libraries of
    :mod:`kelvinnet.native` leave numba nothing to compile or load."""
    env = dict(os.environ, PYTHONPATH=str(SRC), KELVINNET_NATIVE="0")
    out = subprocess.run([sys.executable, "-m", "benchmarks.compile_profile", "--size", "3",
                          "--top", "5"], capture_output=True, text=True, env=env,
                         cwd=SRC.parent)
    assert out.returncode == 0, out.stderr[-3000:]
    lines = out.stdout.splitlines()
    assert lines[0].startswith("numba import") and "linsolver embedded" in lines[0]
    rows = [ln for ln in lines if ln.split()[:1] and ln.split()[0] in ("njit", "cfunc", "load")]
    assert 1 <= len(rows) <= 5
    # each row: kind, seconds, calls of compile, signatures compiled by them (<= calls)
    assert all(0 <= int(r.split()[3]) <= int(r.split()[2]) for r in rows)
    assert any(ln.startswith("signatures compiled:") for ln in lines)
