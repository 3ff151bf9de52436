"""Real-time stepping benchmark: wall time per frame of ``kn.Stepper``.

The real-time target scene: the 20 x 20 lattice, the paper spectrum, Green strain,
rtol 1e-6, frames of 1/60 s, and a load that changes every frame: a tension-only
``A (1 - cos(2 pi f t)) / 2`` (peak force ``A`` per top node), sampled at each frame's
ends, linear over each frame (the frames join, so only the first one restarts).

Measured: the wall time of each ``advance`` call (the state it returns included, with
its displacement and response read), median over the frames; the thread's CPU time per
frame beside it (on a shared machine, frames preempted by other processes show a wall
time far above their CPU time; ``slow_frames`` counts those above 2 ms); the share spent inside
the compiled integration (``EmbeddedIDA.continue_to``) against the Python around it;
IDA's steps per frame; and the accuracy of the stepped response against one
``kn.solve`` of the same piecewise-linear load (a ``kn.Table`` of the frame values) at
the same rtol and at rtol 1e-10 (``--no-check`` skips those solves).

    python benchmarks/stepper.py [--frames 600] [--size 20] [--rtol 1e-6] [--json PATH]
                                 [--no-check] [--x-in-error-test]
                                 [--mass M] [--damping C] [--nonaffine MODE]

``--mass`` and ``--damping`` (per node, every node; default 0) make it the dynamic
scene: IDA on ``[x, Q, v]``, the embedded driver's lagged linear solve.
``--nonaffine direct`` runs the stepper with ``kn.solve``'s linear solve for non-affine
links instead of its own (``kelvinnet.solvers.stepper.NONAFFINE``), for the comparison.

Run it alone on the machine: other processes show up in the times.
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

import numpy as np

TARGET_MS = 1.0  # the target: under 1 ms per frame (median over 600 frames)


def _commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, check=True, cwd=Path(__file__).parent).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def _cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def run(frames: int, size: int, rtol: float, amplitude: float, frequency: float,
        check: bool, x_in_error_test: bool = False, mass: float = 0.0,
        damping: float = 0.0, nonaffine: str | None = None) -> dict:
    import kelvinnet as kn
    from kelvinnet.solvers import stepper as stepper_module
    from kelvinnet.solvers.sundials import embedded

    if nonaffine is not None:
        stepper_module.NONAFFINE = nonaffine

    if x_in_error_test:  # the comparison: what the stepper would cost without it
        embedded.EmbeddedIDA.suppress_algebraic_error_test = lambda self: None

    dt = 1.0 / 60.0
    tk = np.arange(frames + 1) * dt
    fk = amplitude * 0.5 * (1.0 - np.cos(2 * np.pi * frequency * tk))
    net, spec = kn.lattice(size, size), kn.Prony.paper()
    inertia = dict(mass=mass, damping=damping)
    scene = kn.Scene(net, spec, kn.Step(amplitude), strain="green", **inertia)

    warm = kn.Stepper(scene, rtol=rtol)  # compiles (or loads) the callbacks
    for k in range(5):
        warm.advance(dt, load=(fk[k], fk[k + 1]))
    warm.close()

    inside = []
    original = embedded.EmbeddedIDA.continue_to

    def timed(self, *args, **kwargs):
        a = time.perf_counter()
        try:
            return original(self, *args, **kwargs)
        finally:
            inside.append(time.perf_counter() - a)

    t_setup = time.perf_counter()
    stepper = kn.Stepper(scene, rtol=rtol)
    t_setup = time.perf_counter() - t_setup
    wall = np.empty(frames)
    cpu = np.empty(frames)  # this thread's CPU time: what preemption does not inflate
    response = np.empty(frames)
    steps = np.empty(frames, dtype=int)
    embedded.EmbeddedIDA.continue_to = timed
    try:
        for k in range(frames):
            a, b = time.perf_counter(), time.thread_time()
            state = stepper.advance(dt, load=(fk[k], fk[k + 1]))
            state.displacement
            response[k] = state.response
            wall[k] = time.perf_counter() - a
            cpu[k] = time.thread_time() - b
            steps[k] = stepper.steps
    finally:
        embedded.EmbeddedIDA.continue_to = original
    steps_per_frame = np.diff(np.concatenate([[0], steps]))
    out = {
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "commit": _commit(), "cpu": _cpu(), "cores": os.cpu_count(),
        "python": platform.python_version(),
        "scene": f"lattice({size}, {size}), Prony.paper(), green, force control"
                 + (f", mass {mass:g}, damping {damping:g} per node" if mass or damping
                    else ""),
        "load": f"{amplitude:g} (1 - cos(2 pi {frequency:g} t)) / 2 per top node, "
                "linear over each frame",
        "frames": frames, "dt": dt, "rtol": rtol, "path": stepper.path,
        "x_in_error_test": x_in_error_test,
        "linear_solver": stepper._engine.ida.linear_solver if stepper.path == "embedded"
        else None,
        "setup_s": t_setup,
        "median_ms": 1e3 * float(np.median(wall)),
        "mean_ms": 1e3 * float(np.mean(wall)),
        "p90_ms": 1e3 * float(np.percentile(wall, 90)),
        "max_ms": 1e3 * float(np.max(wall)),
        "first_frame_ms": 1e3 * float(wall[0]),
        "median_cpu_ms": 1e3 * float(np.median(cpu)),
        "p90_cpu_ms": 1e3 * float(np.percentile(cpu, 90)),
        "slow_frames": int(np.sum(wall > 2e-3)),
        "slow_frames_median_cpu_ms": (1e3 * float(np.median(cpu[wall > 2e-3]))
                                      if np.any(wall > 2e-3) else None),
        "load_average": os.getloadavg()[0],
        "median_inside_ms": 1e3 * float(np.median(inside)) if inside else None,
        "median_python_ms": (1e3 * float(np.median(wall[1:] - np.array(inside)))
                             if len(inside) == frames - 1 else None),
        "steps": int(steps[-1]), "restarts": stepper.restarts,
        "steps_per_frame_max": int(steps_per_frame.max()),
        "response_max": float(np.max(np.abs(response))),
        "target_met": bool(np.median(wall) * 1e3 < TARGET_MS),
    }
    stepper.close()
    if check:
        table = kn.Scene(net, spec, kn.Table(tk, fk), strain="green", t_end=tk[-1],
                         **inertia)
        ref = kn.solve(table, rtol=1e-10, t_eval=tk[1:]).response
        same = kn.solve(table, rtol=rtol, t_eval=tk[1:])
        scale = np.max(np.abs(ref))
        out["error_stepper"] = float(np.max(np.abs(response - ref)) / scale)
        out["error_solve_same_rtol"] = float(np.max(np.abs(same.response - ref)) / scale)
        out["solve_same_rtol_s"] = same.stats.wall_time
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--frames", type=int, default=600)
    p.add_argument("--size", type=int, default=20)
    p.add_argument("--rtol", type=float, default=1e-6)
    p.add_argument("--amplitude", type=float, default=0.02)
    p.add_argument("--frequency", type=float, default=0.5)
    p.add_argument("--no-check", action="store_true")
    p.add_argument("--x-in-error-test", action="store_true",
                   help="keep the displacements in IDA's error test (as kn.solve does), "
                        "to measure what leaving them out saves")
    p.add_argument("--mass", type=float, default=0.0, help="mass per node")
    p.add_argument("--damping", type=float, default=0.0, help="damping per node")
    p.add_argument("--nonaffine", choices=("lagged", "direct", "gmres"), default=None,
                   help="the embedded driver's linear solve for non-affine links")
    p.add_argument("--json", type=Path, default=None)
    a = p.parse_args(argv)
    out = run(a.frames, a.size, a.rtol, a.amplitude, a.frequency, not a.no_check,
              a.x_in_error_test, a.mass, a.damping, a.nonaffine)
    text = json.dumps(out, indent=2)
    print(text)
    if a.json is not None:
        a.json.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
