"""Where the first solve's time goes: per compiled function (numba compile or disk-cache
load, exclusive of its callees) and per import.

    python -m benchmarks.compile_profile [--scene M3|M2] [--size 20] [--top 25]

Runs in this process (start it fresh, with ``KELVINNET_CACHE_DIR`` empty or warm as
wanted): it wraps numba's ``Dispatcher.compile``, ``CFunc.compile`` and the disk-cache
load, then imports ``kelvinnet`` and solves the scene once (rtol 1e-6, the scene of
:mod:`benchmarks.first_solve`).  Each entry's time excludes the compiles and loads
nested in it (a caller's compile that triggers a callee's is split between them);
``load`` is the time spent reading a function from the disk cache.  ``calls``
counts the calls of ``compile``, most of which find the signature compiled already
(numba asks again at every call site it types); ``new`` counts the signatures
actually compiled.  Prints the largest entries, the sums by kind, and the import time
of the modules the run imported (a fresh ``-X importtime`` is the finer tool for
those).  ``--signatures`` also prints every njit function with more than one
dispatcher or signature, and each signature it was compiled for.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import defaultdict


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scene", default="M3", choices=("M2", "M3"))
    p.add_argument("--size", type=int, default=20)
    p.add_argument("--top", type=int, default=25)
    p.add_argument("--signatures", action="store_true",
                   help="list the functions compiled for several signatures or dispatchers")
    args = p.parse_args(argv)

    t0 = time.perf_counter()
    from numba.core import caching, ccallback, dispatcher  # numba's import, timed
    t_numba = time.perf_counter() - t0

    stack: list[list] = []  # [name, kind, start, child time]
    totals: dict[tuple[str, str], float] = defaultdict(float)
    counts: dict[tuple[str, str], int] = defaultdict(int)
    new: dict[tuple[str, str], int] = defaultdict(int)
    sigs: dict[str, set] = defaultdict(set)  # njit: (dispatcher id, signature)

    def timed(kind, name_of):
        def wrap(fn):
            def inner(self, *a, **k):
                name = name_of(self)
                before = len(getattr(self, "overloads", ()))
                stack.append([name, kind, time.perf_counter(), 0.0])
                try:
                    return fn(self, *a, **k)
                finally:
                    nm, kd, start, child = stack.pop()
                    spent = time.perf_counter() - start
                    totals[(kd, nm)] += spent - child
                    counts[(kd, nm)] += 1
                    if kd == "njit":
                        new[(kd, nm)] += len(self.overloads) - before
                        sigs[nm].add((id(self), str(a[0]) if a else "?"))
                    else:
                        new[(kd, nm)] += 1
                    if stack:
                        stack[-1][3] += spent
            return inner
        return wrap

    def disp_name(d):
        f = d.py_func
        return f"{f.__module__.rsplit('.', 1)[-1][:28]}.{f.__qualname__}"

    def cfunc_name(c):
        f = c._pyfunc
        return f"{f.__module__.rsplit('.', 1)[-1][:28]}.{f.__qualname__}"

    def cache_name(c):
        return c._name if hasattr(c, "_name") else repr(c)

    dispatcher.Dispatcher.compile = timed("njit", disp_name)(dispatcher.Dispatcher.compile)
    ccallback.CFunc.compile = timed("cfunc", cfunc_name)(ccallback.CFunc.compile)
    caching.Cache.load_overload = timed("load", cache_name)(caching.Cache.load_overload)

    before = set(sys.modules)
    t1 = time.perf_counter()
    import kelvinnet as kn
    t_import = time.perf_counter() - t1
    n = args.size
    t2 = time.perf_counter()
    scene = kn.Scene(kn.lattice(n, n), kn.Prony.paper(), kn.OnOff(0.02, 0.0, 40.0),
                     strain="green" if args.scene == "M3" else "linear", t_end=80.0)
    sol = kn.solve(scene, rtol=1e-6)
    t_solve = time.perf_counter() - t2

    rows = sorted(totals.items(), key=lambda kv: -kv[1])
    print(f"numba import {t_numba:.3f} s, kelvinnet import {t_import:.3f} s, "
          f"scene + solve {t_solve:.3f} s, cpu {time.process_time():.3f} s; "
          f"steps {sol.stats.steps}, linsolver {sol.stats.extra.get('linsolver')}")
    if sol.stats.extra.get('embedded_unavailable'):
        print('embedded unavailable:', sol.stats.extra['embedded_unavailable'])
    by_kind: dict[str, float] = defaultdict(float)
    for (kind, _), v in rows:
        by_kind[kind] += v
    calls = {k: sum(c for (kk, _), c in counts.items() if kk == k) for k in by_kind}
    print("by kind (exclusive s): " + ", ".join(f"{k} {v:.3f} ({calls[k]} calls)"
                                               for k, v in sorted(by_kind.items())))
    print(f"{'kind':6} {'s':>7} {'calls':>5} {'new':>4}  function")
    for (kind, name), v in rows[:args.top]:
        print(f"{kind:6} {v:7.3f} {counts[(kind, name)]:5d} {new[(kind, name)]:4d}  {name}")
    print(f"signatures compiled: {sum(new[k] for k in new if k[0] == 'njit')} njit, "
          f"{sum(new[k] for k in new if k[0] == 'cfunc')} cfunc")
    if args.signatures:
        many = {nm: s for nm, s in sigs.items()
                if len({d for d, _ in s}) > 1 or len({g for _, g in s}) > 1}
        print(f"njit functions with several dispatchers or signatures: {len(many)} of {len(sigs)}")
        for nm, s in sorted(many.items()):
            print(f"  {nm}: {len({d for d, _ in s})} dispatchers, "
                  f"{len({g for _, g in s})} signatures")
            for g in sorted({g for _, g in s}):
                print(f"    {g}")
    heavy = sorted(m for m in set(sys.modules) - before
                   if m.split(".")[0] in ("scipy", "sympy", "tqdm", "matplotlib", "pandas"))
    tops = sorted({m.split(".")[0] + (("." + m.split(".")[1]) if m.count(".") else "")
                   for m in heavy})
    print("third-party modules imported by the run (package.submodule): " + ", ".join(tops))


if __name__ == "__main__":
    main()
