"""The 3-D benchmark: a green-strain ``kn.lattice3d(n, n, n)`` creep-recovery scene.

``python -m benchmarks.three_d [--sizes 10,15,20] [--rtol 1e-6] [--out DIR] [--cap S]``

Paper spectrum, ``OnOff(0.02, 0, 40)`` per top-face node along +z, 0-80 s, 401 outputs,
``kn.solve(scene, "ida", rtol=rtol)`` on its default path (``linsolver="auto"``; the path
it took and why are read from ``stats.extra``).  Each size runs in a child process of its
own, which first compiles the link law's callbacks on a 3 x 3 x 3 lattice (timed apart:
the warm-up), then builds the scene and solves it once.  Peak memory is the child's
``resource.getrusage(RUSAGE_SELF).ru_maxrss`` (resident set, the whole process: Python,
numpy, numba, the solver and the outputs), reported with its value before the solve.
A size that passes ``--cap`` seconds is stopped and reported so; larger sizes are still
tried (each is one attempt).  Writes ``DIR/three_d.json`` and ``DIR/three_d.md``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

__all__ = ["run_size", "main"]

_CHILD = r"""
import json, resource, sys, time, warnings
warnings.filterwarnings("ignore")
import numpy as np
import kelvinnet as kn
n, rtol = int(sys.argv[1]), float(sys.argv[2])
rss = lambda: resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024.0
spec, load = kn.Prony.paper(), kn.OnOff(0.02, 0.0, 40.0)
t0 = time.perf_counter()
small = kn.Scene(kn.lattice3d(3, 3, 3), spec, load, strain="green", t_end=80.0)
kn.solve(small, "ida", rtol=rtol)
warm = time.perf_counter() - t0
t0 = time.perf_counter()
scene = kn.Scene(kn.lattice3d(n, n, n), spec, load, strain="green", t_end=80.0)
build = time.perf_counter() - t0
base = rss()
t0 = time.perf_counter()
sol = kn.solve(scene, "ida", rtol=rtol, t_eval=np.linspace(0.0, 80.0, 401))
wall = time.perf_counter() - t0
st = sol.stats
print(json.dumps({"n": n, "rtol": rtol, "nodes": scene.net.n_nodes, "links": scene.net.n_links,
                  "unknowns": st.unknowns, "steps": st.steps, "warm_up": warm,
                  "scene_build": build, "wall": wall, "peak_rss": rss(), "rss_before_solve": base,
                  "response_end": float(sol.response[-1]), "response_max": float(sol.response.max()),
                  "extra": {k: str(v) for k, v in st.extra.items()}}))
"""


def run_size(n: int, rtol: float, cap: float) -> dict:
    """One size in a fresh child process; ``{"n": n, "status": ...}`` on failure."""
    t0 = time.perf_counter()
    try:
        run = subprocess.run([sys.executable, "-c", _CHILD, str(n), repr(rtol)],
                             capture_output=True, text=True, timeout=cap)
    except subprocess.TimeoutExpired:
        return {"n": n, "rtol": rtol, "status": f"> {cap:g} s (stopped)"}
    if run.returncode != 0:
        return {"n": n, "rtol": rtol, "status": "failed",
                "note": (run.stderr.strip().splitlines() or ["no output"])[-1]}
    res = json.loads(run.stdout.strip().splitlines()[-1])
    res["status"] = "ok"
    res["process_wall"] = time.perf_counter() - t0
    return res


def markdown(results: list[dict]) -> str:
    L = ["| lattice | nodes | links | unknowns | steps | solve wall (s) | peak RSS (MB) | "
         "RSS before solve (MB) | warm-up (s) | scene build (s) | IDA path |",
         "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        n = r["n"]
        if r["status"] != "ok":
            L.append(f"| {n}^3 | | | | | {r['status']} | | | | | {r.get('note', '')} |")
            continue
        L.append(f"| {n}^3 | {r['nodes']} | {r['links']} | {r['unknowns']} | {r['steps']} | "
                 f"{r['wall']:.3g} | {r['peak_rss'] / 1e6:.0f} | {r['rss_before_solve'] / 1e6:.0f} | "
                 f"{r['warm_up']:.2f} | {r['scene_build']:.2f} | {r['extra'].get('linsolver', '?')} "
                 f"({r['extra'].get('schur_factorization', '')}) |")
    return "\n".join(L) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.three_d", description=__doc__.split("\n\n")[0])
    p.add_argument("--sizes", default="10,15,20", help="comma-separated n of lattice3d(n, n, n)")
    p.add_argument("--rtol", type=float, default=1e-6)
    p.add_argument("--cap", type=float, default=1800.0, help="seconds per size before it is stopped")
    p.add_argument("--out", default="benchmarks/results")
    args = p.parse_args(argv)
    try:
        sizes = [int(s) for s in args.sizes.split(",") if s.strip()]
    except ValueError:
        print(f"{p.prog}: error: --sizes must be integers, got {args.sizes!r}", file=sys.stderr)
        return 2
    if not sizes or min(sizes) < 2:
        print(f"{p.prog}: error: --sizes must be integers >= 2", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results = []
    for n in sizes:
        r = run_size(n, args.rtol, args.cap)
        print(json.dumps(r), flush=True)
        results.append(r)
        (out / "three_d.json").write_text(json.dumps(results, indent=1))
    (out / "three_d.md").write_text(markdown(results))
    print(markdown(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
