"""Time per IDA step under a cosine load against the same scene under OnOff.

``python benchmarks/per_step.py [--repeats 7] [--rtol 1e-8] [--markdown PATH]`` runs,
in one process, the device and the 20 x 20 lattice (linear and Green strain), each
under ``OnOff`` and under ``Cosine`` of the same amplitude, on ``linsolver="auto"``,
and the cosine scene also on the path ``"auto"`` fell back to while the embedded
driver ran affine loads only (``"sparse"`` on the device, ``"schur"`` on the lattice).
A time per step is the wall time of one ``kn.solve`` call (everything it does) over
``stats.steps``; each figure is the median over ``--repeats`` solves, the scenes
interleaved round by round after one warm-up solve each (compilation excluded).  The
process's CPU time per step is reported too: on a shared machine it is the less
disturbed of the two.

It imports whichever ``kelvinnet`` the interpreter finds (``PYTHONPATH=TREE/src`` for an
export of another commit) and prints the path that actually ran.  Run it alone.
"""

from __future__ import annotations

import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

if not __package__:  # run by path (python benchmarks/per_step.py): the package beside it
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from benchmarks import cli  # noqa: E402

# (name, network, strain, amplitude): the amplitudes of the paper's scenes M1-M3,
# halved on Green strain so that the cosine's compressive half stays far from buckling.
SCENES = (("device", "device", "linear", 1.0), ("20x20 linear", "lattice", "linear", 0.02),
          ("20x20 green", "lattice", "green", 0.01))
T_END, OMEGA = 80.0, 2 * np.pi / 40.0  # two periods of the cosine, as long as OnOff's run


def build(network: str, strain: str, amplitude: float, load: str):
    import kelvinnet as kn

    net = kn.device() if network == "device" else kn.lattice(20, 20)
    shape = (kn.OnOff(amplitude, 0.0, 40.0) if load == "onoff"
             else kn.Cosine(amplitude, OMEGA))
    return kn.Scene(net, kn.Prony.paper(), shape, strain=strain, t_end=T_END)


def fallback_path(network: str) -> str:
    """The path ``"auto"`` took for a load the embedded driver could not evaluate."""
    return "sparse" if network == "device" else "schur"


def measure(repeats: int, rtol: float) -> list[dict]:
    import kelvinnet as kn

    t_eval = np.linspace(0.0, T_END, 401)
    runs = []
    for name, network, strain, amplitude in SCENES:
        for load, linsolver in (("onoff", "auto"), ("cosine", "auto"),
                                ("cosine", fallback_path(network))):
            runs.append(dict(scene=name, load=load, linsolver=linsolver,
                             scene_obj=build(network, strain, amplitude, load), times=[],
                             cpu=[]))
    for run in runs:  # warm-up: compilation and first-use costs
        sol = kn.solve(run["scene_obj"], rtol=rtol, t_eval=t_eval, linsolver=run["linsolver"])
        run["ran"] = sol.stats.extra.get("linsolver")
        run["why_not"] = sol.stats.extra.get("embedded_unavailable", "")
        run["steps"] = sol.stats.steps
    for _ in range(repeats):
        for run in runs:
            t0, c0 = time.perf_counter(), time.process_time()
            sol = kn.solve(run["scene_obj"], rtol=rtol, t_eval=t_eval,
                           linsolver=run["linsolver"])
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            assert sol.stats.steps == run["steps"]
            run["times"].append(wall / sol.stats.steps)
            run["cpu"].append(cpu / sol.stats.steps)
    for run in runs:
        run["us_per_step"] = 1e6 * statistics.median(run["times"])
        run["cpu_us_per_step"] = 1e6 * statistics.median(run["cpu"])
        del run["scene_obj"]
    return runs


def report(runs: list[dict], rtol: float, repeats: int) -> str:
    import kelvinnet as kn

    here = Path(kn.__file__).resolve().parent
    try:
        commit = subprocess.run(["git", "-C", str(here), "rev-parse", "--short", "HEAD"],
                                capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        commit = "unknown"
    by = {(r["scene"], r["load"], r["linsolver"]): r for r in runs}
    lines = [f"- kelvinnet from `{here}` (commit {commit}); {platform.processor() or platform.machine()}, "
             f"python {platform.python_version()}; rtol {rtol:g}, 401 outputs, t_end {T_END:g}, "
             f"cosine omega {OMEGA:.4f}; median of {repeats} solves per figure; "
             "each cell: wall / CPU time per step",
             "",
             "| scene | OnOff, auto | Cosine, auto | Cosine, fallback path | Cosine/OnOff (auto) | "
             "Cosine/OnOff (fallback) |",
             "|---|---|---|---|---|---|"]
    for name, network, _, _ in SCENES:
        on = by[(name, "onoff", "auto")]
        co = by[(name, "cosine", "auto")]
        fb = by[(name, "cosine", fallback_path(network))]
        cell = lambda r: (f"{r['us_per_step']:.1f} / {r['cpu_us_per_step']:.1f} us "
                          f"({r['ran']}, {r['steps']} steps)")
        ratio = lambda a, b: (f"{a['us_per_step'] / b['us_per_step']:.2f} / "
                              f"{a['cpu_us_per_step'] / b['cpu_us_per_step']:.2f}")
        lines.append(f"| {name} | {cell(on)} | {cell(co)} | {cell(fb)} | {ratio(co, on)} | "
                     f"{ratio(fb, on)} |")
    reasons = sorted({r["why_not"] for r in runs if r["why_not"]})
    if reasons:
        lines += ["", "Why `auto` did not run the embedded driver: " + "; ".join(reasons)]
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = cli.parser(__doc__)
    ap.add_argument("--rtol", type=float, default=1e-8)
    args = cli.parse(ap, argv, "also write the table to this file")
    runs = measure(args.repeats, args.rtol)
    return cli.emit(report(runs, args.rtol, args.repeats), args.markdown)


if __name__ == "__main__":
    sys.exit(main())
