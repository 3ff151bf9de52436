"""A/B timing of IDA on the M2 and M3 scenes between two source trees, in one run.

    python -m benchmarks.compare TREE_A TREE_B --out DIR [--rounds 3] [--repeats 3]

``TREE_A`` and ``TREE_B`` are source checkouts (each with ``src/kelvinnet``), for instance
a ``git worktree`` of the last run of record and the current checkout.  Every
measurement runs in a fresh process that imports ``kelvinnet`` from one tree's ``src``
(checked against ``kelvinnet.__file__``); the processes alternate A, B, A, B, ... for
``--rounds`` rounds, so a change in the machine's load between rounds hits both trees
alike.  In each process every scene is warmed up once (numba compilation, callbacks),
untimed, and then solved at every ``rtol`` of the series, best of ``--repeats``.  A
tree's time at an ``rtol`` is the best over all its rounds, in wall time and, apart, in
the process's CPU time (which a loaded machine inflates less).

Writes ``DIR/compare.md`` (a markdown table of times, ratios B/A, steps and errors at
each ``rtol``, and the times to error 1e-6 and 1e-8) and ``DIR/compare.json``.  Errors
are against each scene's reference as in the harness: exact for M2
(:mod:`benchmarks.references`), IDA on another linear-solver path at rtol 1e-13, run
from ``TREE_B``, for M3.

The scenes are the harness's M2 and M3 (``--size`` sets the lattice, 20 by default);
the child code below uses only the public API that every tree has (``kn.lattice``,
``kn.Scene``, ``kn.solve``), so a tree from before the package layout changed works too.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

__all__ = ["compare", "main", "markdown", "scene_for", "SCENES"]

SCENES = ("M2", "M3")
RTOLS = tuple(10.0 ** -k for k in range(4, 13))
QUICK_RTOLS = (1e-4, 1e-6)
TARGETS = (1e-6, 1e-8)
REF_RTOL = 1e-13


# ---------------------------------------------------------------------------------
# Child process: imports kelvinnet from one tree only
# ---------------------------------------------------------------------------------
def scene_for(kn, key: str, n: int):
    """The harness's M2 / M3 (benchmarks.harness.build_scene), in the public API only."""
    strain = {"M2": "linear", "M3": "green"}[key]
    sc = kn.Scene(kn.lattice(n, n), kn.Prony.paper(), kn.OnOff(0.02, 0.0, 40.0),
                  strain=strain, t_end=80.0)
    return sc, np.linspace(0.0, 80.0, 401)


def _stat(stats, name: str):
    # ``Solution.stats`` is a dict in older trees and a SolveStats (fields + ``extra``) later.
    if isinstance(stats, dict):
        return stats.get(name)
    return getattr(stats, name) if hasattr(stats, name) else stats.extra.get(name)


def _child(task: dict) -> dict:
    tree = Path(task["tree"]).resolve()
    sys.path.insert(0, str(tree / "src"))
    import kelvinnet as kn
    where = Path(kn.__file__).resolve()
    if tree not in where.parents:
        raise RuntimeError(f"kelvinnet imported from {where}, not from the tree {tree}")
    opts = {} if task["linsolver"] is None else {"linsolver": task["linsolver"]}
    out = {"kelvinnet": str(where.parent), "scenes": {}}
    for key in task["scenes"]:
        sc, t_eval = scene_for(kn, key, task["size"])
        kn.solve(sc, "ida", rtol=1e-4, t_eval=t_eval, **opts)  # warm-up: compilation, untimed
        runs = []
        for rtol in task["rtols"]:
            best = cpu = math.inf
            for _ in range(task["repeats"]):
                t0, c0 = time.perf_counter(), time.process_time()
                sol = kn.solve(sc, "ida", rtol=rtol, t_eval=t_eval, **opts)
                best = min(best, time.perf_counter() - t0)
                cpu = min(cpu, time.process_time() - c0)
            runs.append({"rtol": rtol, "wall": best, "cpu": cpu,
                         "steps": _stat(sol.stats, "steps"),
                         "linsolver": _stat(sol.stats, "linsolver"),
                         "response": np.asarray(sol.response).tolist()})
        out["scenes"][key] = runs
    return out


def _run_child(tree: Path, task: dict, timeout: float) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        result = Path(tmp) / "result.json"
        task = {**task, "tree": str(tree), "result": str(result)}
        proc = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--child",
                               json.dumps(task)], capture_output=True, text=True,
                              timeout=timeout, cwd=tmp)
        if proc.returncode != 0:
            last = (proc.stderr.strip().splitlines() or ["(no output)"])[-1]
            raise RuntimeError(f"measurement process on {tree} failed: {last}")
        return json.loads(result.read_text())


# ---------------------------------------------------------------------------------
# Parent: interleaved rounds, references, table
# ---------------------------------------------------------------------------------
def _label(tree: Path) -> str:
    try:
        rev = subprocess.run(["git", "-C", str(tree), "rev-parse", "--short", "HEAD"],
                             capture_output=True, text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(tree), "status", "--porcelain",
                                "--untracked-files=no"], capture_output=True, text=True,
                               timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return tree.name
    return (rev + (" + uncommitted changes" if dirty else "")) if rev else tree.name


def _references(scenes, size: int, linsolver: str | None, ref_tree: Path, timeout: float):
    """Per scene ``(response, description)``; never produced by the measured path."""
    import kelvinnet as kn  # the exact reference needs only the geometry and the spectrum
    from benchmarks.references import creep_recovery, elastic_lattice
    refs = {}
    for key in scenes:
        if key == "M2":
            sc, t = scene_for(kn, key, size)
            c, _ = elastic_lattice(sc.net, sc.spec.modulus)
            refs[key] = (creep_recovery(sc.spec, 0.02, c, 40.0, t),
                         "exact (device creep-recovery x independent lattice static compliance)")
            continue
        path = "schur" if linsolver == "sparse" else "sparse"
        if path == linsolver:
            raise RuntimeError("the reference path is the measured one")
        ans = _run_child(ref_tree, {"scenes": [key], "size": size, "rtols": [REF_RTOL],
                                    "repeats": 1, "linsolver": path}, timeout)
        refs[key] = (np.array(ans["scenes"][key][0]["response"]),
                     f"IDA linsolver={path} at rtol={REF_RTOL:g} (tree B)")
    return refs


def _error(response, ref) -> float:
    return float(np.max(np.abs(np.asarray(response) - ref)) / np.max(np.abs(ref)))


def _time_to(errors, walls, eps: float) -> float:
    """Log-log interpolation between the two runs that bracket ``eps``, else the fastest
    run below it, else nan (as the harness's time to an error)."""
    for (e0, w0), (e1, w1) in zip(zip(errors, walls), zip(errors[1:], walls[1:])):
        if e0 > eps >= e1 > 0:
            x = math.log(eps / e0) / math.log(e1 / e0)
            return math.exp(math.log(w0) + x * math.log(w1 / w0))
    hits = [w for e, w in zip(errors, walls) if e <= eps]
    return min(hits) if hits else math.nan


def compare(tree_a: Path, tree_b: Path, out: Path, scenes=SCENES, rtols=RTOLS, size: int = 20,
            rounds: int = 3, repeats: int = 3, linsolver: str | None = None,
            labels: tuple[str, str] | None = None, timeout: float = 1800.0, log=print) -> dict:
    """Run the interleaved A/B measurement and write ``compare.md`` and ``compare.json``."""
    trees = {"A": Path(tree_a).resolve(), "B": Path(tree_b).resolve()}
    for name, tree in trees.items():
        if not (tree / "src" / "kelvinnet" / "__init__.py").is_file():
            raise ValueError(f"tree {name}: {tree} holds no src/kelvinnet")
    task = {"scenes": list(scenes), "size": size, "rtols": list(rtols), "repeats": repeats,
            "linsolver": linsolver}
    best = {n: {k: [math.inf] * len(rtols) for k in scenes} for n in trees}
    best_cpu = {n: {k: [math.inf] * len(rtols) for k in scenes} for n in trees}
    last: dict = {}
    where = {}
    for r in range(rounds):
        for name, tree in trees.items():  # A, B, A, B, ...
            t0 = time.perf_counter()
            ans = _run_child(tree, task, timeout)
            where[name] = ans["kelvinnet"]
            for key, runs in ans["scenes"].items():
                best[name][key] = [min(b, x["wall"]) for b, x in zip(best[name][key], runs)]
                best_cpu[name][key] = [min(b, x["cpu"])
                                       for b, x in zip(best_cpu[name][key], runs)]
            last[name] = ans["scenes"]
            log(f"round {r + 1}/{rounds} {name}: {time.perf_counter() - t0:.1f} s")
    refs = _references(scenes, size, linsolver, trees["B"], timeout)
    names = dict(zip(trees, labels)) if labels else {n: _label(t) for n, t in trees.items()}
    result = {"trees": {n: {"path": str(t), "label": names[n], "kelvinnet": where[n]}
                        for n, t in trees.items()},
              "size": size, "rounds": rounds, "repeats": repeats, "linsolver": linsolver,
              "scenes": {}}
    for key in scenes:
        ref, ref_text = refs[key]
        rows = []
        for i, rtol in enumerate(rtols):
            row = {"rtol": rtol}
            for n in trees:
                run = last[n][key][i]
                row[n] = {"wall": best[n][key][i], "cpu": best_cpu[n][key][i],
                          "steps": run["steps"],
                          "linsolver": run["linsolver"], "error": _error(run["response"], ref)}
            row["agreement"] = _error(last["B"][key][i]["response"],
                                      np.asarray(last["A"][key][i]["response"]))
            rows.append(row)
        targets = {}
        for eps in TARGETS:
            targets[eps] = {n: _time_to([x[n]["error"] for x in rows], [x[n]["wall"] for x in rows],
                                        eps) for n in trees}
            targets[eps].update({f"{n}_cpu": _time_to([x[n]["error"] for x in rows],
                                                      [x[n]["cpu"] for x in rows], eps)
                                 for n in trees})
        result["scenes"][key] = {"reference": ref_text, "rows": rows, "time_to": targets}
    out.mkdir(parents=True, exist_ok=True)
    (out / "compare.json").write_text(json.dumps(result, indent=1, default=str) + "\n")
    (out / "compare.md").write_text(markdown(result))
    return result


def _ratio(b: float, a: float) -> str:
    return f"{b / a:.3f}" if np.isfinite(a) and np.isfinite(b) and a > 0 else "–"


def _s(t: float) -> str:
    return f"{t:.4g}" if np.isfinite(t) else "not reached"


def markdown(result: dict) -> str:
    """The comparison as a markdown section (for BENCHMARKS.md)."""
    A, B = result["trees"]["A"], result["trees"]["B"]
    n = result["size"]
    L = [f"## A/B: IDA on M2 and M3, {A['label']} (A) against {B['label']} (B)", "",
         f"{n} x {n} lattice; linsolver {result['linsolver'] or 'auto'}. Each tree ran in its own "
         f"processes, alternating A, B, A, B over {result['rounds']} rounds; a time is the best "
         f"of {result['rounds']} x {result['repeats']} solves (warm-up excluded). "
         "Ratio B/A: above 1, B is slower. *agree* is the error metric between A's and B's "
         "responses at the same rtol. *CPU*: the solving process's CPU time per solve, "
         "best of the same solves (the reading on a loaded machine).", "",
         f"- A: `{A['path']}` (kelvinnet from `{A['kelvinnet']}`)",
         f"- B: `{B['path']}` (kelvinnet from `{B['kelvinnet']}`)", ""]
    for key, d in result["scenes"].items():
        ran = {n: sorted({str(r[n]["linsolver"]) for r in d["rows"]}) for n in ("A", "B")}
        L += [f"### {key}", "", f"Reference: {d['reference']}. IDA path that ran: "
              f"A {', '.join(ran['A'])}; B {', '.join(ran['B'])}.", "",
              "| rtol | A (s) | B (s) | B/A | steps A | steps B | error A | error B | agree "
              "| A CPU (s) | B CPU (s) | CPU B/A |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for r in d["rows"]:
            a, b = r["A"], r["B"]
            L.append(f"| {r['rtol']:.0e} | {a['wall']:.4g} | {b['wall']:.4g} | "
                     f"{_ratio(b['wall'], a['wall'])} | {a['steps']} | {b['steps']} | "
                     f"{a['error']:.2e} | {b['error']:.2e} | {r['agreement']:.1e} | "
                     f"{a['cpu']:.4g} | {b['cpu']:.4g} | {_ratio(b['cpu'], a['cpu'])} |")
        L += ["", "| time to error | A (s) | B (s) | B/A | A CPU (s) | B CPU (s) | CPU B/A |",
              "|---|---|---|---|---|---|---|"]
        for eps, t in d["time_to"].items():
            L.append(f"| {float(eps):g} | {_s(t['A'])} | {_s(t['B'])} | {_ratio(t['B'], t['A'])} "
                     f"| {_s(t['A_cpu'])} | {_s(t['B_cpu'])} | {_ratio(t['B_cpu'], t['A_cpu'])} |")
        L.append("")
    return "\n".join(L)


def main(argv: list[str] | None = None) -> int:
    """Command line of ``python -m benchmarks.compare``; returns the exit status."""
    p = argparse.ArgumentParser(prog="python -m benchmarks.compare",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("tree_a", type=Path, help="source tree A (e.g. the run of record's commit)")
    p.add_argument("tree_b", type=Path, help="source tree B (e.g. the current checkout)")
    p.add_argument("--out", type=Path, required=True, help="directory for compare.md/.json")
    p.add_argument("--scenes", default=",".join(SCENES), help="subset of M2,M3")
    p.add_argument("--size", type=int, default=20, help="lattice side (default 20)")
    p.add_argument("--rounds", type=int, default=3, help="A/B rounds (default 3)")
    p.add_argument("--repeats", type=int, default=3, help="solves per rtol per process")
    p.add_argument("--linsolver", default=None, help="IDA linear solver (default: auto)")
    p.add_argument("--labels", default=None, metavar="A,B",
                   help="names of the trees in the report (default: their git commits)")
    p.add_argument("--quick", action="store_true",
                   help=f"3 x 3 lattice, rtol {', '.join(map(str, QUICK_RTOLS))}, 2 rounds, "
                        "1 repeat (tests the script, measures nothing)")
    args = p.parse_args(argv)
    scenes = [s.strip() for s in args.scenes.split(",") if s.strip()]
    bad = [s for s in scenes if s not in SCENES]
    labels = tuple(args.labels.split(",")) if args.labels else None
    if bad or not scenes or min(args.size, args.rounds, args.repeats) < 1 or (
            labels and len(labels) != 2):
        print(f"{p.prog}: error: scenes must be among {','.join(SCENES)}; size, rounds and "
              "repeats >= 1; --labels A,B", file=sys.stderr)
        return 2
    if args.quick:
        size, rtols, rounds, repeats = 3, QUICK_RTOLS, 2, 1
    else:
        size, rtols, rounds, repeats = args.size, RTOLS, args.rounds, args.repeats
    try:
        compare(args.tree_a, args.tree_b, args.out, scenes, rtols, size, rounds, repeats,
                args.linsolver, labels, log=lambda m: print(m, flush=True))
    except (ValueError, RuntimeError) as exc:
        print(f"{p.prog}: error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {args.out / 'compare.md'} and {args.out / 'compare.json'}")
    return 0


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--child":
        _task = json.loads(sys.argv[2])
        Path(_task["result"]).write_text(json.dumps(_child(_task)))
        sys.exit(0)
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
    from benchmarks.compare import main as _main
    sys.exit(_main())
