"""The supernodal Cholesky's solve against a baseline revision's, in one process.

``python -m benchmarks.sparse_solve [--cubes 10,15,20] [--squares 100] [--baseline REV]``

For each lattice (as in :mod:`benchmarks.sparse_factor`: the green Schur complement at
the reference state, ``beta = 0.5``, nested dissection) the pattern is analysed and
factorized by this tree's ``assembly/sparse_ldl.py`` and by ``--baseline``'s (read from
git), which give the same ``L``; then the two solves alternate ``--repeat`` times on one
right-hand side.  Prints, per lattice, the best time of each, their ratio, the
difference of their solutions relative to its size and this tree's residual
``|A x - b| / |b|``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from .sparse_factor import _baseline, lattices, schur_system

__all__ = ["main"]


def _case(kn, net, label, old, repeat):
    from kelvinnet.assembly.sparse_ldl import SparseLDLPattern

    indices, indptr, n, K, coords, b = schur_system(kn, net)
    new = SparseLDLPattern(indices, indptr, n, coords=coords).factorize(K.data)
    base = old.SparseLDLPattern(indices, indptr, n, coords=coords).factorize(K.data)
    xn, xb = new.solve(b), base.solve(b)  # compile / load
    tn = tb = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        xb = base.solve(b)
        tb = min(tb, time.perf_counter() - t0)
        t0 = time.perf_counter()
        xn = new.solve(b)
        tn = min(tn, time.perf_counter() - t0)
    return {"lattice": label, "n": n, "float_entries": new.pattern.float_entries,
            "baseline_ms": tb * 1e3, "new_ms": tn * 1e3, "speedup": tb / tn,
            "difference": float(np.linalg.norm(xn - xb) / np.linalg.norm(xb)),
            "residual": float(np.linalg.norm(K @ xn - b) / np.linalg.norm(b))}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.sparse_solve",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--cubes", default="10,15,20")
    p.add_argument("--squares", default="100")
    # a fixed commit, not a branch: the solve before dtrsv/dgemv (BENCHMARKS.md's A/B)
    p.add_argument("--baseline", default="c6b6ede",
                   help="git revision whose sparse_ldl.py is the baseline (default: c6b6ede, "
                        "the solve by numba loops)")
    p.add_argument("--repeat", type=int, default=10)
    args = p.parse_args(argv)
    import kelvinnet as kn

    old = _baseline(args.baseline)
    nets = lattices(kn, args.squares, args.cubes)
    print("| lattice | unknowns | L entries | baseline solve (ms) | solve (ms) | speed-up "
          "| difference | residual |\n|---|---|---|---|---|---|---|---|")
    for label, net in nets:
        r = _case(kn, net, label, old, args.repeat)
        print(f"| {r['lattice']} | {r['n']} | {r['float_entries'] / 1e6:.2f} M | "
              f"{r['baseline_ms']:.3g} | {r['new_ms']:.3g} | {r['speedup']:.2f} | "
              f"{r['difference']:.1e} | {r['residual']:.1e} |", flush=True)
        print(json.dumps(r), file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
