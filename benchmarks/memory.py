"""Wall time and peak memory of large lattices by what a solve keeps (``keep=``).

``kn.lattice(n, n)`` linear creep-recovery (``OnOff(0.02, 0, 40)``, ``t_end = 80``, the
paper spectrum) at rtol 1e-6 with the default 401 output times, once keeping the
response only and once every field (``--modes`` adds ``stream``: every field, streamed
to ``.npy`` files in a temporary directory).  Each run is a child process of its own (a fresh
interpreter: imports, the compiled callbacks from the disk cache, the scene, the
solve); its peak resident memory is the child's ``ru_maxrss`` from ``os.wait4``, and
its CPU time (user and system) is reported beside the wall times, which on a machine
shared with other work say more about the load than about the solve.

    python -m benchmarks.memory --sizes 100 200 300 --out benchmarks/results/memory

writes ``memory.json`` and ``memory.md`` (a table) into ``--out``.  ``--nice`` runs the
children at a lower priority.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

MODES = ("response", "all", "stream")

_CHILD = r"""
import json, resource, sys, time
t0 = time.perf_counter()
import numpy as np
import kelvinnet as kn
n, keep = int(sys.argv[1]), sys.argv[2]
scene = kn.Scene(kn.lattice(n, n), kn.Prony.paper(), kn.OnOff(0.02, 0.0, 40.0), t_end=80.0)
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
t1 = time.perf_counter()
if keep == "stream":  # every field, streamed to .npy files in a temporary directory
    import tempfile
    keep_arg = kn.Keep(path=tempfile.mkdtemp(prefix="kn-memory-"))
else:
    keep_arg = keep
sol = kn.solve(scene, rtol=1e-6, keep=keep_arg)
t2 = time.perf_counter()
held = sum(np.asarray(a).nbytes for a in (sol.displacement, sol.strain, sol.stress)
           if a is not None and not isinstance(a, np.memmap))
if keep == "stream":
    import shutil
    shutil.rmtree(keep_arg.path)
print(json.dumps({"n": n, "keep": keep, "unknowns": sol.stats.unknowns,
                  "method": sol.stats.method, "steps": sol.stats.steps,
                  "solve_s": t2 - t1, "setup_s": t1 - t0,
                  "rss_before_solve_kb": before, "fields_bytes": held,
                  "response_last": float(sol.response[-1]),
                  "response_max": float(np.max(sol.response))}))
"""


def run_child(n: int, keep: str, nice: int) -> dict:
    """One solve in a fresh process; its result and its peak RSS (``ru_maxrss``)."""
    cmd = [sys.executable, "-c", _CHILD, str(n), keep]
    wall0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            preexec_fn=(lambda: os.nice(nice)) if nice else None)
    out, err = proc.stdout.read(), proc.stderr.read()
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    wall = time.perf_counter() - wall0
    if proc.returncode != 0:
        return {"n": n, "keep": keep, "failed": err.decode()[-2000:], "wall_s": wall,
                "peak_rss_mb": usage.ru_maxrss / 1024}
    rec = json.loads(out.decode().strip().splitlines()[-1])
    rec.update(wall_s=wall, cpu_s=usage.ru_utime + usage.ru_stime,
               peak_rss_mb=usage.ru_maxrss / 1024,
               rss_before_solve_mb=rec.pop("rss_before_solve_kb") / 1024)
    return rec


def machine() -> dict:
    """Where and when: CPU model, cores, memory, Python, the commit."""
    cpu = "unknown"
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        mem = next(int(line.split()[1]) for line in open("/proc/meminfo")
                   if line.startswith("MemTotal")) / 2**20
    except (OSError, StopIteration):
        mem = float("nan")
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                                text=True, cwd=Path(__file__).parent).stdout.strip()
    except OSError:
        commit = "unknown"
    return {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "cpu": cpu,
            "cores": os.cpu_count(), "memory_gib": round(mem, 1),
            "python": platform.python_version(), "commit": commit}


def table(rows: list[dict]) -> str:
    lines = ["| n x n | keep | unknowns | steps | solve wall (s) | child wall (s) "
             "| child CPU (s) | peak RSS (MiB) | RSS before solve (MiB) | fields held (MiB) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if "failed" in r:
            lines.append(f"| {r['n']} | {r['keep']} | failed: {r['failed'].splitlines()[-1]} "
                         "| | | | | | | |")
            continue
        lines.append(f"| {r['n']} | {r['keep']} | {r['unknowns']} | {r['steps']} | "
                     f"{r['solve_s']:.1f} | {r['wall_s']:.1f} | {r['cpu_s']:.1f} | "
                     f"{r['peak_rss_mb']:.0f} | "
                     f"{r['rss_before_solve_mb']:.0f} | {r['fields_bytes'] / 2**20:.0f} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[100, 200, 300])
    ap.add_argument("--modes", nargs="+", default=["response", "all"], choices=MODES)
    ap.add_argument("--nice", type=int, default=0)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    info = machine()
    rows = []
    for n in args.sizes:
        for keep in args.modes:
            rec = run_child(n, keep, args.nice)
            rows.append(rec)
            print(json.dumps(rec), flush=True)
    text = table(rows)
    print(text)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        data = {"machine": info, "runs": rows}
        path = args.out / "memory.json"
        old = json.loads(path.read_text()) if path.exists() else {"sessions": []}
        old.setdefault("sessions", []).append(data)
        path.write_text(json.dumps(old, indent=1))
        (args.out / "memory.md").write_text(
            f"{info['date']}, commit {info['commit']}, {info['cpu']}, {info['cores']} cores, "
            f"{info['memory_gib']} GiB\n\n{text}\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
