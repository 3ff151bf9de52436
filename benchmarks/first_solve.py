"""The first solve in a fresh process: import, scene and solve, warm and empty disk cache.

    python -m benchmarks.first_solve [TREE ...] [--runs 5] [--size 20] [--warm-only] [--out FILE]

The scene is M3 (the 20 x 20 lattice, the paper's spectrum, green strain, creep-recovery
``OnOff(0.02, 0, 40)`` to ``t_end = 80``, rtol 1e-6).  Each measurement is one fresh
``python`` process that imports ``kelvinnet`` from one tree's ``src`` (checked against
``kelvinnet.__file__``; default: the tree this script is in) and times, with
``time.perf_counter``, ``import kelvinnet``, ``kn.Scene(...)`` and ``kn.solve(...)``;
"first solve" is their sum (the interpreter's own start-up is not in it, the process's
whole wall time is reported beside it, and ``cpu``, the child's CPU time from its start
to the end of the solve: on a shared machine it moves much less with the load than the
wall times do).

- **warm**: ``KELVINNET_CACHE_DIR`` a directory that one untimed process of the same tree
  has filled; every timed process reuses it.  Bytecode is written and reused as in a
  user's interpreter (``PYTHONDONTWRITEBYTECODE`` is dropped from the child's
  environment), so the untimed process also leaves the tree's ``__pycache__`` warm.
- **empty**: ``KELVINNET_CACHE_DIR`` a new, empty directory for every process
  (skipped with ``--warm-only``: more warm processes in the same time).

With several trees the processes alternate tree by tree within each run, so a change
of the machine's load hits every tree alike.  Prints, per tree and cache state, the
median, min and max over ``--runs`` processes of every phase, and checks that every
process of every tree gave the same steps and the same response (bit for bit).
``--paper-check`` instead solves M2 and M3 at rtol 1e-6 and 1e-8 (401 outputs) once in
each tree and prints the steps, the path and a hash of the response's bytes.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CHILD = r"""
import json, sys, time
t0 = time.perf_counter()
sys.path.insert(0, sys.argv[1] + "/src")
import kelvinnet as kn
t1 = time.perf_counter()
n = int(sys.argv[2])
scene = kn.Scene(kn.lattice(n, n), kn.Prony.paper(), kn.OnOff(0.02, 0.0, 40.0),
                 strain="green", t_end=80.0)
t2 = time.perf_counter()
sol = kn.solve(scene, rtol=1e-6)
t3 = time.perf_counter()
cpu = time.process_time()
print(json.dumps({"import": t1 - t0, "scene": t2 - t1, "solve": t3 - t2, "first": t3 - t0,
                  "cpu": cpu,
                  "where": kn.__file__, "steps": int(sol.stats.steps),
                  "linsolver": sol.stats.extra.get("linsolver"),
                  "sympy": "sympy" in sys.modules,
                  "response": [float(v).hex() for v in sol.response]}))
"""

PAPER_CHECK = r"""
import hashlib, json, sys
import numpy as np
sys.path.insert(0, sys.argv[1] + "/src")
import kelvinnet as kn
out = {"where": kn.__file__}
for key, strain in (("M2", "linear"), ("M3", "green")):
    sc = kn.Scene(kn.lattice(20, 20), kn.Prony.paper(), kn.OnOff(0.02, 0.0, 40.0),
                  strain=strain, t_end=80.0)
    for rtol in (1e-6, 1e-8):
        sol = kn.solve(sc, rtol=rtol, t_eval=np.linspace(0.0, 80.0, 401))
        out[f"{key} rtol {rtol:g}"] = [int(sol.stats.steps), sol.stats.extra.get("linsolver"),
                                       hashlib.sha256(sol.response.tobytes()).hexdigest()[:16]]
print(json.dumps(out))
"""


def paper_check(trees: list[Path]) -> str:
    """M2 and M3 at rtol 1e-6 and 1e-8 (401 outputs) in each tree: steps, path and a
    hash of the response's bytes, and whether every tree agrees."""
    rows = {}
    for tree in trees:
        out = subprocess.run([sys.executable, "-c", PAPER_CHECK, str(tree)],
                             capture_output=True, text=True)
        if out.returncode != 0:
            raise RuntimeError(f"{tree}: child failed\n{out.stderr[-3000:]}")
        rows[str(tree)] = json.loads(out.stdout.strip().splitlines()[-1])
    lines = [f"{tree}: " + json.dumps({k: v for k, v in r.items() if k != "where"})
             for tree, r in rows.items()]
    same = len({json.dumps({k: v for k, v in r.items() if k != "where"})
                for r in rows.values()}) == 1
    return "\n".join(lines + [f"every tree the same steps and response: {same}"])


PHASES = ("first", "cpu", "import", "scene", "solve", "process")


def run_once(tree: Path, size: int, cache: Path) -> dict:
    env = dict(os.environ, KELVINNET_CACHE_DIR=str(cache))
    # As a user's interpreter runs: bytecode cached beside the sources (and beside the
    # printed modules in the kelvinnet cache), not compiled again in every process.
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    start = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", CHILD, str(tree), str(size)],
                         capture_output=True, text=True, env=env)
    wall = time.perf_counter() - start
    if out.returncode != 0:
        raise RuntimeError(f"{tree}: child failed\n{out.stderr[-3000:]}")
    result = json.loads(out.stdout.strip().splitlines()[-1])
    if tree.resolve() not in Path(result["where"]).resolve().parents:
        raise RuntimeError(f"kelvinnet imported from {result['where']}, not from {tree}")
    result["process"] = wall
    return result


def measure(trees: list[Path], runs: int, size: int, work: Path, empty: bool = True) -> dict:
    results = {str(t): {"warm": [], "empty": []} if empty else {"warm": []} for t in trees}
    warm = {}
    for i, tree in enumerate(trees):
        warm[tree] = work / f"warm-{i}"
        run_once(tree, size, warm[tree])  # fills the cache, untimed
    for r in range(runs):
        for i, tree in enumerate(trees):
            results[str(tree)]["warm"].append(run_once(tree, size, warm[tree]))
            if empty:
                results[str(tree)]["empty"].append(run_once(tree, size,
                                                            work / f"empty-{i}-{r}"))
    return results


def summary(results: dict) -> str:
    lines = ["| tree | cache | " + " | ".join(f"{p} median (min-max) s" for p in PHASES)
             + " | sympy imported |",
             "|---|---|" + "---|" * len(PHASES) + "---|"]
    for tree, by_state in results.items():
        for state, runs in by_state.items():
            cells = []
            for p in PHASES:
                v = [r[p] for r in runs]
                cells.append(f"{statistics.median(v):.3f} ({min(v):.3f}-{max(v):.3f})")
            sympy = sorted({r["sympy"] for r in runs})
            lines.append(f"| {tree} | {state} | " + " | ".join(cells) + f" | {sympy} |")
    every = [r for by_state in results.values() for runs in by_state.values() for r in runs]
    same = all(r["response"] == every[0]["response"] and r["steps"] == every[0]["steps"]
               for r in every)
    lines += ["", f"linsolver: {sorted({r['linsolver'] for r in every})}; steps: "
              f"{sorted({r['steps'] for r in every})}; every response bit-identical: {same}"]
    return "\n".join(lines)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("trees", nargs="*", type=Path,
                   default=[Path(__file__).resolve().parent.parent])
    p.add_argument("--runs", type=int, default=5)
    p.add_argument("--size", type=int, default=20)
    p.add_argument("--warm-only", action="store_true",
                   help="only the warm cache (no empty-cache processes)")
    p.add_argument("--out", type=Path, help="also write the raw results (JSON) here")
    p.add_argument("--paper-check", action="store_true",
                   help="instead: M2 and M3 at rtol 1e-6 and 1e-8 in each tree, steps and "
                        "a hash of the response")
    args = p.parse_args(argv)
    if args.paper_check:
        print(paper_check([t.resolve() for t in args.trees]))
        return
    with tempfile.TemporaryDirectory(prefix="kn-first-solve-") as work:
        results = measure([t.resolve() for t in args.trees], args.runs, args.size, Path(work),
                          empty=not args.warm_only)
    if args.out:
        args.out.write_text(json.dumps(results, indent=1))
    print(summary(results))


if __name__ == "__main__":
    main()
