"""``kn.solve`` on a dynamic scene under a many-sample ``kn.Table``: IDA carried on
across the continuous samples (the embedded driver's default) against a restart at
every sample (``kelvinnet.solvers.ida.JOIN_CONTINUOUS = False``), in one process.

The scene: the 20 x 20 lattice, the paper spectrum, Green strain, mass and damping on
every node (default 0.005 and 0.001), a linear ``kn.Table`` of 600 samples of 1/60 s of
``A (1 - cos(2 pi f t)) / 2`` (the real-time target load of ``benchmarks/stepper.py``).
Error: max over the samples of the response's difference from a reference solve
(restarting at every sample, rtol ``--ref-rtol``), relative to its peak.

    python -m benchmarks.solve_join [--rtols 1e-6,1e-8] [--ref-rtol 1e-10] [--frames 600]
                                    [--size 20] [--mass 0.005] [--damping 0.001]
                                    [--json PATH]

Wall times are printed beside the steps (both modes in this process, alternating), but
on a shared machine they are only indicative.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np


def run(rtols, ref_rtol: float, frames: int, size: int, mass: float, damping: float,
        amplitude: float = 0.02, frequency: float = 0.5) -> dict:
    import kelvinnet as kn
    from kelvinnet.solvers import ida

    dt = 1.0 / 60.0
    tk = np.arange(frames + 1) * dt
    fk = amplitude * 0.5 * (1.0 - np.cos(2 * np.pi * frequency * tk))
    scene = kn.Scene(kn.lattice(size, size), kn.Prony.paper(), kn.Table(tk, fk),
                     strain="green", t_end=tk[-1], mass=mass, damping=damping)

    def solve(rtol: float, join: bool):
        ida.JOIN_CONTINUOUS = join
        try:
            return kn.solve(scene, rtol=rtol, t_eval=tk[1:])
        finally:
            ida.JOIN_CONTINUOUS = True

    ref = solve(ref_rtol, False)
    scale = float(np.max(np.abs(ref.response)))
    out = {"scene": f"lattice({size}, {size}) green, paper spectrum, mass {mass:g}, "
                    f"damping {damping:g}, linear Table of {frames} samples of 1/60 s",
           "ref_rtol": ref_rtol, "ref_steps": ref.stats.steps, "rows": []}
    for rtol in rtols:
        for join in (False, True):
            sol = solve(rtol, join)
            st = sol.stats
            out["rows"].append({
                "rtol": rtol, "mode": "joined" if join else "restarting",
                "steps": st.steps, "restarts": st.restarts, "joined": st.extra.get("joined"),
                "error_test_failures": st.extra.get("error_test_failures"),
                "error": float(np.max(np.abs(sol.response - ref.response)) / scale),
                "wall_s": st.wall_time, "load_average": os.getloadavg()[0]})
            print(json.dumps(out["rows"][-1]), flush=True)
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--rtols", default="1e-6,1e-8")
    p.add_argument("--ref-rtol", type=float, default=1e-10)
    p.add_argument("--frames", type=int, default=600)
    p.add_argument("--size", type=int, default=20)
    p.add_argument("--mass", type=float, default=0.005)
    p.add_argument("--damping", type=float, default=0.001)
    p.add_argument("--json", type=Path, default=None)
    a = p.parse_args(argv)
    out = run([float(r) for r in a.rtols.split(",")], a.ref_rtol, a.frames, a.size,
              a.mass, a.damping)
    text = json.dumps(out, indent=2)
    if a.json is not None:
        a.json.write_text(text + "\n")
    else:
        print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
