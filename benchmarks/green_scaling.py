"""Green strain against linear strain on growing lattices (the embedded driver with the
Schur complement refactorized in its setup callback), and 3-D lattices.

    python -m benchmarks.green_scaling [--out DIR] [--sizes 10,20,40,60,100] [--cubes 10,15]
                                       [--gmres 20,60]

Each point runs in a fresh (spawned) process after a warm-up on a small lattice of the
same strain and dimension (compilation excluded), and is the best of ``--repeat`` solves of M2's load
(OnOff 0.02 on 0..40, t_end 80, the paper spectrum; the process's CPU time beside
the wall time, best of the repeats each, for a shared machine) at rtol 1e-6 under
``linsolver="auto"``; green strain also runs on ``"schur"`` (the path "auto" took off
the band before the sparse refactorization) at the sizes in ``--schur``, and on the
embedded driver's GMRES solve (its non-affine solve before the direct one) at the
sizes in ``--gmres``.  The cubes
(``kn.lattice3d(n, n, n)``, green and linear, the same load) run once each.  For every
cube, and for ``--factor-only`` cubes that are not solved, one numeric
refactorization of the Schur complement at the reference state is timed too.  Writes
``green_scaling.csv``, ``green_scaling.json`` and ``green_scaling.png`` to ``DIR``
(default ``benchmarks/results/<commit>``).
"""

from __future__ import annotations

import argparse
import csv
import json
import multiprocessing as mp
import subprocess
import time
from pathlib import Path

import numpy as np

RTOL = 1e-6


def _scene(kn, net, strain):
    return kn.Scene(net, kn.Prony.paper(), kn.OnOff(0.02, 0.0, 40.0), strain=strain,
                    t_end=80.0)


def _factor_time(kn, net) -> dict:
    """One numeric sparse Cholesky of the green Schur complement at the reference state, with
    the symbolic analysis it needs (the same compiled kernel the setup callback runs)."""
    from kelvinnet.assembly import Assembly
    from kelvinnet.assembly.sparse_ldl import SparseLDLPattern

    asm = Assembly(_scene(kn, net, "green"))
    _, indices, indptr = asm._displacement_map
    t0 = time.perf_counter()
    pattern = SparseLDLPattern(indices, indptr, asm.n_free,
                               coords=net.positions[asm.free_dofs // asm.dim])
    symbolic = time.perf_counter() - t0
    K = asm.displacement_matrix(asm.link_jacobian(np.zeros(asm.n_y), 0.0), beta=0.5)
    pattern.factorize(K.data)  # compile / load
    t0 = time.perf_counter()
    pattern.factorize(K.data)
    return {"n_free": asm.n_free, "lnnz": pattern.lnnz, "symbolic_s": symbolic,
            "factor_s": time.perf_counter() - t0}


def _point(task: dict) -> dict:
    import kelvinnet as kn

    kind, n, strain, linsolver = task["kind"], task["n"], task["strain"], task["linsolver"]
    if linsolver == "embedded-gmres":  # the embedded driver's GMRES solve (internal switch)
        from kelvinnet.solvers.sundials import embedded

        embedded.NONAFFINE_SOLVER, linsolver = "gmres", "embedded"
    if kind == "factor":
        return {**task, **_factor_time(kn, kn.lattice3d(n, n, n))}
    net = kn.lattice(n, n) if kind == "2d" else kn.lattice3d(n, n, n)
    small = kn.lattice(3, 3) if kind == "2d" else kn.lattice3d(2, 2, 3)  # same dimension
    kn.solve(_scene(kn, small, strain), rtol=RTOL, linsolver=linsolver)  # compiles
    sc = _scene(kn, net, strain)
    wall = cpu = np.inf
    for _ in range(task["repeat"]):
        t0, c0 = time.perf_counter(), time.process_time()
        sol = kn.solve(sc, rtol=RTOL, linsolver=linsolver)
        wall = min(wall, time.perf_counter() - t0)
        cpu = min(cpu, time.process_time() - c0)
    s = sol.stats
    out = {**task, "unknowns": s.unknowns, "wall": wall, "cpu": cpu, "steps": s.steps,
           "factorizations": s.factorizations, "ran": s.extra.get("linsolver"),
           "schur_factorization": s.extra.get("schur_factorization"),
           "linear_iterations": s.extra.get("linear_iterations", 0),
           "newton_iterations": s.extra.get("newton_iterations"),
           "embedded_linear_solver": s.extra.get("embedded_linear_solver")}
    if kind == "3d" and strain == "green":
        out.update(_factor_time(kn, net))
    return out


def _run(task: dict) -> dict:
    with mp.get_context("spawn").Pool(1) as pool:
        return pool.apply(_point, (task,))


def _fit(points) -> float:
    x = np.log([p["unknowns"] for p in points])
    y = np.log([p["wall"] for p in points])
    return float(np.polyfit(x, y, 1)[0])


def _plot(rows, path: Path, slopes: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.6))
    styles = {("2d", "linear", "auto"): ("o-", "2-D linear (auto)"),
              ("2d", "green", "auto"): ("s-", "2-D green (auto)"),
              ("2d", "green", "schur"): ("x--", "2-D green (schur)"),
              ("2d", "green", "embedded-gmres"): ("+--", "2-D green (embedded, GMRES)"),
              ("3d", "linear", "auto"): ("^:", "3-D linear (auto)"),
              ("3d", "green", "auto"): ("v:", "3-D green (auto)")}
    for key, (style, label) in styles.items():
        pts = [r for r in rows if (r["kind"], r["strain"], r["linsolver"]) == key]
        if not pts:
            continue
        if key in slopes:
            label += f", exponent {slopes[key]:.2f}"
        ax.loglog([p["unknowns"] for p in pts], [p["wall"] for p in pts], style, label=label)
    ax.set_xlabel("unknowns")
    ax.set_ylabel("wall time (s), best of repeats")
    ax.set_title(f"creep-recovery, paper spectrum, rtol {RTOL:g}")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.green_scaling")
    p.add_argument("--out", default=None)
    p.add_argument("--sizes", default="10,20,40,60,100")
    p.add_argument("--schur", default="40,60")
    p.add_argument("--gmres", default="", help="sizes of green on the embedded GMRES solve")
    p.add_argument("--cubes", default="10,15")
    p.add_argument("--factor-only", default="20")
    p.add_argument("--repeat", type=int, default=3)
    args = p.parse_args(argv)
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                            text=True).stdout.strip() or "unknown"
    out = Path(args.out or f"benchmarks/results/{commit}")
    out.mkdir(parents=True, exist_ok=True)
    ints = lambda s: [int(v) for v in s.split(",") if v]  # noqa: E731
    tasks = [dict(kind="2d", n=n, strain=st, linsolver="auto", repeat=args.repeat)
             for n in ints(args.sizes) for st in ("linear", "green")]
    tasks += [dict(kind="2d", n=n, strain="green", linsolver="schur", repeat=args.repeat)
              for n in ints(args.schur)]
    tasks += [dict(kind="2d", n=n, strain="green", linsolver="embedded-gmres", repeat=args.repeat)
              for n in ints(args.gmres)]
    tasks += [dict(kind="3d", n=n, strain=st, linsolver="auto", repeat=1)
              for n in ints(args.cubes) for st in ("linear", "green")]
    tasks += [dict(kind="factor", n=n, strain="green", linsolver="-", repeat=0)
              for n in ints(args.factor_only)]
    rows = []
    for task in tasks:
        row = _run(task)
        rows.append(row)
        print(json.dumps(row), flush=True)
    slopes = {}
    for key in (("2d", "linear", "auto"), ("2d", "green", "auto")):
        pts = [r for r in rows if (r["kind"], r["strain"], r["linsolver"]) == key]
        if len(pts) >= 2:
            slopes[key] = _fit(pts)
    fields = sorted({k for r in rows for k in r})
    with open(out / "green_scaling.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields)
        w.writeheader()
        w.writerows(rows)
    (out / "green_scaling.json").write_text(json.dumps(
        {"commit": commit, "rtol": RTOL, "rows": rows,
         "exponents": {"/".join(k): v for k, v in slopes.items()}}, indent=1))
    _plot([r for r in rows if r["kind"] != "factor"], out / "green_scaling.png", slopes)
    for k, v in slopes.items():
        print("exponent", "/".join(k), f"{v:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
