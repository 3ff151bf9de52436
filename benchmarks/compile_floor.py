"""The least a fresh process pays before its first compiled callback, per compile technology.

    python -m benchmarks.compile_floor [--runs 5] [--out FILE]

The first-solve target (a fresh process, disk cache warm, import included) is bounded
below by what the process must load before IDA can call one compiled function.  This
measures that bound for the two ways of making a C callback that this machine offers,
each in ``--runs`` fresh processes, with nothing of kelvinnet loaded:

- **numba** (what kelvinnet uses): ``import numpy, numba`` and one trivial
  ``@numba.cfunc(cache=True)`` (``int f(void*) { return 0; }``) loaded from a disk cache
  that an untimed process filled, and its address taken.
- **C** (a shared library built by the system's C compiler, ``cc``): ``import numpy``,
  the SUNDIALS libraries of the scikit-sundae wheel and the same function, compiled
  once by an untimed ``cc -O2 -shared``, opened with ``ctypes``.

Prints, per technology, the median and range of the wall time and of the process's CPU
time (``time.process_time`` at the end; the interpreter's start-up is in the CPU time,
not in the wall time), and the compile time of the C function (the empty-cache cost of
the C route's one function; numba's is the warm-up process's).  Both are floors: a real
solve adds the model, the assembly and the solve to either.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

__all__ = ["measure", "main"]

_NUMBA_MODULE = """
import numba
from numba import types

@numba.cfunc(types.int32(types.voidptr), nopython=True, cache=True)
def zero(p):
    return 0
"""

_NUMBA_CHILD = r"""
import json, sys, time
t0 = time.perf_counter()
import numpy
sys.path.insert(0, sys.argv[1])
import trivial
address = trivial.zero.address
print(json.dumps({"wall": time.perf_counter() - t0, "cpu": time.process_time()}))
"""

_C_CHILD = r"""
import ctypes, glob, json, os, sys, time
t0 = time.perf_counter()
import numpy
libdir = sys.argv[2]
for stem in ("sundials_core", "sundials_nvecserial", "sundials_ida"):
    ctypes.CDLL(sorted(glob.glob(os.path.join(libdir, f"lib{stem}-*.so*")))[0],
                mode=ctypes.RTLD_GLOBAL)
address = ctypes.cast(ctypes.CDLL(sys.argv[1]).zero, ctypes.c_void_p).value
print(json.dumps({"wall": time.perf_counter() - t0, "cpu": time.process_time()}))
"""


def _child(code: str, *args: str, env: dict) -> dict:
    out = subprocess.run([sys.executable, "-c", code, *args], env=env, capture_output=True,
                         text=True)
    if out.returncode:
        raise SystemExit(f"compile_floor: a child process failed:\n{out.stderr}")
    return json.loads(out.stdout)


def _sundials_libdir() -> str:
    import sksundae  # noqa: F401  (the wheel's libraries sit beside the package)
    return str(Path(sksundae.__file__).parent.parent / "scikit_sundae.libs")


def measure(runs: int) -> dict:
    """Both floors over ``runs`` fresh processes each, alternating, and the C compile."""
    compiler = shutil.which("cc") or shutil.which("gcc")
    if compiler is None:
        raise SystemExit("compile_floor: no C compiler (cc or gcc) on PATH")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        (work / "trivial.py").write_text(_NUMBA_MODULE)
        (work / "zero_c.c").write_text("int zero(void *p) { return 0; }\n")
        env["NUMBA_CACHE_DIR"] = str(work / "numba-cache")
        _child(_NUMBA_CHILD, str(work), env=env)  # fills numba's cache (untimed)
        t0 = time.perf_counter()
        subprocess.run([compiler, "-O2", "-shared", "-fPIC", str(work / "zero_c.c"),
                        "-o", str(work / "zero_c.so")], check=True)
        compile_s = time.perf_counter() - t0
        libdir = _sundials_libdir()
        rows: dict[str, list[dict]] = {"numba": [], "C": []}
        for _ in range(runs):
            rows["numba"].append(_child(_NUMBA_CHILD, str(work), env=env))
            rows["C"].append(_child(_C_CHILD, str(work / "zero_c.so"), libdir, env=env))
    return {"runs": rows, "c_compile": compile_s, "compiler": compiler}


def _report(result: dict) -> str:
    lines = ["| technology | wall median (min-max) | CPU median (min-max) |", "|---|---|---|"]
    for name, rows in result["runs"].items():
        cells = []
        for key in ("wall", "cpu"):
            v = [r[key] for r in rows]
            cells.append(f"{statistics.median(v):.3f} s ({min(v):.3f}-{max(v):.3f})")
        lines.append(f"| {name} | {cells[0]} | {cells[1]} |")
    lines.append(f"\nC compile of the function ({result['compiler']} -O2 -shared): "
                 f"{result['c_compile']:.3f} s; load average {os.getloadavg()[0]:.2f}")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--out", type=Path, help="also write the result as JSON here")
    args = ap.parse_args(argv)
    if args.runs < 1:
        ap.error("--runs must be at least 1")
    result = measure(args.runs)
    print(_report(result))
    if args.out:
        args.out.write_text(json.dumps(result, indent=1) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
