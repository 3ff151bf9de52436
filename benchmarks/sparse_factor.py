"""The embedded setup's sparse factorization of the green Schur complement, alone.

``python -m benchmarks.sparse_factor [--cubes 10,15,20] [--squares 100] [--baseline REV]``

For each lattice (``kn.lattice(m, m)`` for ``--squares``, ``kn.lattice3d(n, n, n)`` for
``--cubes``; M2's load, green strain) the Schur complement at the reference state with
``beta = 0.5`` is factorized in one process by: the supernodal Cholesky in nested
dissection (the default), the same in minimum-degree order, and the up-looking scalar
``L D L^T`` of ``--baseline`` (its ``assembly/sparse_ldl.py`` read from git: minimum
degree).  For each: the symbolic analysis, ``nnz(L)`` (below the diagonal) and the
flops ``sum c_j^2``, the best of ``--repeat`` numeric factorizations (one for the
baseline past 10^4 unknowns) and of as many solves, and the solve's relative residual
``|A x - b| / |b|``.  Prints a markdown table and writes ``DIR/sparse_factor.json``.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

__all__ = ["main"]


def _baseline(rev: str):
    """The baseline's sparse_ldl module, from git, loaded under another name."""
    root = Path(__file__).resolve().parents[1]
    src = subprocess.run(["git", "show", f"{rev}:src/kelvinnet/assembly/sparse_ldl.py"],
                         cwd=root, capture_output=True, text=True, check=True).stdout
    src = src.replace("from ..cache import install", "from kelvinnet.cache import install")
    src = src.replace("cache=True", "cache=False")  # a module loaded from a path: no disk cache
    path = Path(tempfile.gettempdir()) / f"kelvinnet_baseline_sparse_ldl_{rev}.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location(f"baseline_sparse_ldl_{rev}", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


def _best(f, repeat):
    best = np.inf
    out = None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = f()
        best = min(best, time.perf_counter() - t0)
    return best, out


def lattices(kn, squares: str, cubes: str) -> list:
    """``(label, network)`` for the comma-separated sizes of ``--squares`` and ``--cubes``."""
    nets = [(f"{m}x{m}", kn.lattice(m, m)) for m in
            (int(s) for s in squares.split(",") if s.strip())]
    nets += [(f"{n}^3", kn.lattice3d(n, n, n)) for n in
             (int(s) for s in cubes.split(",") if s.strip())]
    return nets


def schur_system(kn, net):
    """The green Schur complement of ``net`` (M2's load) at the reference state with
    ``beta = 0.5``: its pattern ``(indices, indptr)``, size ``n``, the matrix ``K``, the
    free dofs' coordinates (for nested dissection) and a seeded right-hand side ``b``."""
    from kelvinnet.assembly import Assembly

    scene = kn.Scene(net, kn.Prony.paper(), kn.OnOff(0.02, 0.0, 40.0), strain="green",
                     t_end=80.0)
    asm = Assembly(scene)
    _, indices, indptr = asm._displacement_map
    n = asm.n_free
    K = asm.displacement_matrix(asm.link_jacobian(np.zeros(asm.n_y), 0.0), beta=0.5)
    coords = net.positions[asm.free_dofs // asm.dim]
    b = np.random.default_rng(0).standard_normal(n)
    return indices, indptr, n, K, coords, b


def _case(kn, net, label, old, repeat):
    from kelvinnet.assembly.sparse_ldl import SparseLDLPattern

    indices, indptr, n, K, coords, b = schur_system(kn, net)
    rows = []
    for name, ordering in (("supernodal, nested dissection", "nd"),
                           ("supernodal, minimum degree", "mmd")):
        t0 = time.perf_counter()
        p = SparseLDLPattern(indices, indptr, n, coords=coords, ordering=ordering)
        sym = time.perf_counter() - t0
        p.factorize(K.data)  # compile / load
        tf, f = _best(lambda: p.factorize(K.data), repeat)
        ts, x = _best(lambda: f.solve(b), repeat)
        rows.append({"lattice": label, "n": n, "method": name, "symbolic_s": sym,
                     "lnnz": p.lnnz, "flops": p.flops, "factor_s": tf, "solve_s": ts,
                     "residual": float(np.linalg.norm(K @ x - b) / np.linalg.norm(b)),
                     "memory_MB": p.memory / 1e6})
    if old is not None:
        t0 = time.perf_counter()
        p = old.SparseLDLPattern(indices, indptr, n)
        sym = time.perf_counter() - t0
        tf, f = _best(lambda: p.factorize(K.data), 1 if n > 10_000 else repeat)
        ts, x = _best(lambda: f.solve(b), repeat)
        cc = np.diff(p.Lp) + 1.0
        rows.append({"lattice": label, "n": n, "method": "baseline up-looking LDL^T",
                     "symbolic_s": sym, "lnnz": p.lnnz, "flops": float(np.sum(cc ** 2)),
                     "factor_s": tf, "solve_s": ts,
                     "residual": float(np.linalg.norm(K @ x - b) / np.linalg.norm(b)),
                     "memory_MB": 8 * (2 * p.lnnz + 4 * n) / 1e6})
    return rows


def markdown(rows) -> str:
    L = ["| lattice | unknowns | method | symbolic (s) | nnz(L) | flops | factorization (s) "
         "| solve (ms) | residual |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        L.append(f"| {r['lattice']} | {r['n']} | {r['method']} | {r['symbolic_s']:.2f} | "
                 f"{r['lnnz'] / 1e6:.2f} M | {r['flops']:.3g} | {r['factor_s']:.3g} | "
                 f"{r['solve_s'] * 1e3:.3g} | {r['residual']:.1e} |")
    return "\n".join(L) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.sparse_factor",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--cubes", default="10,15,20")
    p.add_argument("--squares", default="100")
    p.add_argument("--baseline", default="137e266",
                   help="git revision whose sparse_ldl.py is the baseline ('' for none)")
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--out", default="benchmarks/results")
    args = p.parse_args(argv)
    import kelvinnet as kn

    old = _baseline(args.baseline) if args.baseline else None
    rows = []
    for label, net in lattices(kn, args.squares, args.cubes):
        got = _case(kn, net, label, old, args.repeat)
        for r in got:
            print(json.dumps(r), flush=True)
        rows += got
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "sparse_factor.json").write_text(json.dumps(rows, indent=1))
    print(markdown(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
