"""Where ``kn.Stepper``'s steps go on the dynamic real-time scene (mass and damping on
every node): IDA's steps, orders and local error estimate frame by frame, set beside
the lattice's natural frequencies and beside ``kn.solve`` of loads with and without the
frames' kinks.

The scene of ``benchmarks/stepper.py --mass 0.005 --damping 0.001``: the 20 x 20
lattice, the paper spectrum, Green strain, mass ``m`` and damping ``c`` per node, frames
of 1/60 s of ``A (1 - cos(2 pi f t)) / 2`` per top node, linear over each frame (the
load's rate changes at every frame's start by ``F'' dt``).  Parts:

- ``physics``: the free dofs' stiffness at rest over the mass (its generalized
  eigenvalues): the highest and lowest natural frequency, their periods in frames, and
  the damping ratio ``c / (2 m omega)`` of the highest mode.
- ``traced``: the stepper with ``EmbeddedIDA.continue_to`` replaced by the same
  one-step loop in Python (the same IDA calls as the compiled loop: the steps, orders
  and errors are those of the stepper), reading after every step IDA's step size and
  order (``IDAGetLastStep``, ``IDAGetLastOrder``), its failures, and its weighted local
  error estimate (``IDAGetEstLocalErrors`` times ``IDAGetErrWeights``), split into the
  displacements, the internal variables, the velocities and the velocities of the loaded
  dofs, for frames whose kink is small and large.
- ``by_kink``: the compiled stepper over every frame, its steps per frame against the
  size of that frame's kink ``|F'(t+) - F'(t-)|``.
- ``compare``: steps of the stepper against one ``kn.solve`` of the same ``kn.Table``
  (the kinks and the stops; also at rtol 1e-5, 3e-6 and 1e-7), of the smooth load cut into pieces at the frames (the
  stops, no kinks: each boundary joins), and of the smooth load in one piece.
- ``sweep``: the stepper against the smooth load with the same stops, over the mass,
  the damping, the frame length and rtol (``--sweep-frames`` frames).
- ``growth``: two ways of letting IDA's step grow back after the frame's stop time cut
  it short (``IDASetEtaMax(10)`` on every step; or, on the step the stop time clips,
  back to the step before it), and one of not cutting it short (what is left of the
  frame, when more than one step and less than two, in two equal steps, by an
  intermediate stop time); steps and error against one ``kn.solve`` at rtol 1e-10, over
  a tolerance series (the error of this lightly damped scene is not proportional to
  rtol: tens of rtol, and more at some tolerances than at looser ones).
- ``atol``: the velocities' absolute tolerance scaled by 0.1 and 10.

    python benchmarks/stepper_steps.py [--frames 600] [--sweep-frames 120] [--json PATH]
                                       [--parts physics,traced,by_kink,compare,sweep,growth,atol]

Counts only (no timing): the machine's load does not change them.
"""

from __future__ import annotations

import argparse
import ctypes as C
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

DT = 1.0 / 60.0
AMPLITUDE, FREQUENCY = 0.02, 0.5
MASS, DAMPING, RTOL = 0.005, 0.001, 1e-6
IDA_ONE_STEP, IDA_TSTOP_RETURN = 2, 1
PARTS = ("physics", "traced", "by_kink", "compare", "sweep", "growth", "atol")


def _samples(frames: int, dt: float):
    tk = np.arange(frames + 1) * dt
    return tk, AMPLITUDE * 0.5 * (1.0 - np.cos(2 * np.pi * FREQUENCY * tk))


def _scene(load, mass, damping, t_end=None, size=20):
    import kelvinnet as kn
    extra = {} if t_end is None else {"t_end": t_end}
    return kn.Scene(kn.lattice(size, size), kn.Prony.paper(), load, strain="green",
                    mass=mass, damping=damping, **extra)


def _smooth(dt: float | None = None):
    """The frames' load as its smooth formula, in one piece or cut at every ``dt``
    (the same formula on every piece: the boundaries join, with no kink)."""
    import kelvinnet as kn
    from kelvinnet.model.loads import Harmonic, _formula

    w = 2 * np.pi * FREQUENCY

    class Smooth(kn.Load):
        amplitude = AMPLITUDE

        @property
        def time_scale(self):
            return 1.0 / w

        def _pieces(self, t_end):
            f = _formula(Harmonic(-AMPLITUDE / 2, w, 0.0, AMPLITUDE / 2))
            n = 1 if dt is None else int(math.ceil(t_end / dt)) + 1
            return [(k * (dt or 0.0), *f) for k in range(n)]

    return Smooth()


def _reference(frames, dt, mass, damping, cache={}):
    import kelvinnet as kn
    key = (frames, dt, mass, damping)
    if key not in cache:
        tk, fk = _samples(frames, dt)
        sol = kn.solve(_scene(kn.Table(tk, fk), mass, damping, t_end=tk[-1]), rtol=1e-10,
                       t_eval=tk[1:])
        cache[key] = sol.response
    return cache[key]


def _error(response, ref) -> float:
    return float(np.max(np.abs(np.asarray(response) - ref)) / np.max(np.abs(ref)))


def physics(mass=MASS, damping=DAMPING, size=20) -> dict:
    import kelvinnet as kn
    import scipy.linalg as sl
    from kelvinnet.assembly import Assembly
    from kelvinnet.solvers.newton import stiffness

    asm = Assembly(_scene(kn.Step(AMPLITUDE), mass, damping, size=size))
    K = stiffness(asm, np.zeros(asm.n_free), asm.q_zeros(), 0.0).toarray()
    lam = sl.eigvalsh(K)
    w = np.sqrt(lam / mass)
    return {"n_free": asm.n_free, "lambda_max": float(lam[-1]), "lambda_min": float(lam[0]),
            "omega_max": float(w[-1]), "omega_min": float(w[0]),
            "top_period_frames": float(2 * np.pi / w[-1] / DT),
            "bottom_period_s": float(2 * np.pi / w[0]),
            "top_damping_ratio": float(damping / (2 * mass * w[-1])),
            "decay_time_s": float(2 * mass / damping) if damping else math.inf}


def _declare(ida) -> None:
    vp, pd, pi = C.c_void_p, C.POINTER(C.c_double), C.POINTER(C.c_int)
    for name, args in [("IDAGetLastStep", [vp, pd]), ("IDAGetCurrentStep", [vp, pd]),
                       ("IDAGetLastOrder", [vp, pi]), ("IDAGetErrWeights", [vp, vp]),
                       ("IDAGetEstLocalErrors", [vp, vp]), ("IDASetEtaMax", [vp, C.c_double])]:
        fn = getattr(ida, name)
        fn.restype, fn.argtypes = C.c_int, args


def traced(frames=120, dt=DT, mass=MASS, damping=DAMPING, rtol=RTOL, growth=None,
           atol_v_scale=1.0, check=True) -> dict:
    """The stepper with a one-step loop in Python in place of the compiled one;
    ``growth``: ``None``, ``"eta10"``, ``"restore"`` or ``"split"`` (module docstring)."""
    import kelvinnet as kn
    from kelvinnet.solvers.sundials import embedded

    records: list[list[dict]] = []

    def continue_to(self, tstop, load0, slope, max_steps):
        self._carry_on("continue_to", load0, slope, max_steps)
        ida = self.lib.ida
        if not hasattr(self, "_trace"):
            _declare(ida)
            self._trace = [self.lib.nvec.N_VNew_Serial(self.asm.n_y, self.ctx)
                           for _ in range(2)]
            if growth == "eta10":
                ida.IDASetEtaMax(self.mem, 10.0)
        ewt, ele = (self._view(v) for v in self._trace)
        nf, nq = self.asm.n_free, self.asm.n_q
        ida.IDASetStopTime(self.mem, float(tstop))
        tret, h, q = C.c_double(), C.c_double(), C.c_int()
        frame = []
        while True:
            etf0 = self._counter(ida.IDAGetNumErrTestFails)
            ncf0 = self._counter(ida.IDAGetNumNonlinSolvConvFails)
            if growth == "restore":
                # IDA has already cut its next step to the stop time when it would pass
                # it: let the step after the cut grow back to the step before the cut
                tn, hn, hl = C.c_double(), C.c_double(), C.c_double()
                ida.IDAGetCurrentTime(self.mem, C.byref(tn))
                ida.IDAGetCurrentStep(self.mem, C.byref(hn))
                ida.IDAGetLastStep(self.mem, C.byref(hl))
                cut = tstop - tn.value <= hn.value * (1 + 1e-9)
                ida.IDASetEtaMax(self.mem, max(2.0, hl.value / hn.value) if cut else 2.0)
            mid = None
            if growth == "split":
                # what is left of the frame, if more than one step and less than two,
                # in two equal steps: no sliver at the frame's end
                tn, hn = C.c_double(), C.c_double()
                ida.IDAGetCurrentTime(self.mem, C.byref(tn))
                ida.IDAGetCurrentStep(self.mem, C.byref(hn))
                left = tstop - tn.value
                if 1.001 * hn.value < left < 2.0 * hn.value:
                    mid = tn.value + 0.5 * left
                    ida.IDASetStopTime(self.mem, mid)
            flag = ida.IDASolve(self.mem, float(tstop), C.byref(tret), self.yy, self.yp,
                                IDA_ONE_STEP)
            if flag < 0:
                raise RuntimeError(f"IDASolve: {flag}")
            if mid is not None:
                ida.IDASetStopTime(self.mem, float(tstop))
                flag = 0 if flag == IDA_TSTOP_RETURN else flag
            ida.IDAGetLastStep(self.mem, C.byref(h))
            ida.IDAGetLastOrder(self.mem, C.byref(q))
            ida.IDAGetErrWeights(self.mem, self._trace[0])
            ida.IDAGetEstLocalErrors(self.mem, self._trace[1])
            w = (ele * ewt) ** 2
            wv = w[nf + nq:]
            total = float(w.sum()) or 1.0
            frame.append({"h": h.value, "order": q.value,
                          "etf": self._counter(ida.IDAGetNumErrTestFails) - etf0,
                          "ncf": self._counter(ida.IDAGetNumNonlinSolvConvFails) - ncf0,
                          "x": float(w[:nf].sum()) / total, "Q": float(w[nf:nf + nq].sum()) / total,
                          "v": float(wv.sum()) / total, "v_loaded": float(wv[LOADED].sum()) / total})
            if flag == IDA_TSTOP_RETURN:
                break
        records.append(frame)

    tk, fk = _samples(frames, dt)
    original = embedded.EmbeddedIDA.continue_to
    embedded.EmbeddedIDA.continue_to = continue_to
    try:
        st = kn.Stepper(_scene(kn.Step(AMPLITUDE), mass, damping), rtol=rtol)
        asm = st._asm
        force = np.asarray(asm.force_matrix if asm.force_vector is None else asm.force_vector)
        LOADED = np.flatnonzero(np.abs(force.reshape(asm.n_free, -1)).sum(axis=1))
        if atol_v_scale != 1.0:  # before the first frame, which hands atol to IDA
            st._engine.ida._view(st._engine.ida.atol)[asm.n_free + asm.n_q:] *= atol_v_scale
        response = [st.advance(dt, load=(fk[k], fk[k + 1])).response for k in range(frames)]
        steps = st.steps
        atol = st._engine.ida._view(st._engine.ida.atol)
        atol_x, atol_v = float(atol[0]), float(atol[-1])
        st.close()
    finally:
        embedded.EmbeddedIDA.continue_to = original
    kink = np.abs(np.diff(np.diff(fk))) / dt  # at the start of frames 1 .. frames-1
    small = kink <= 0.2 * kink.max()
    large = kink >= 0.8 * kink.max()
    flat = [s for f in records for s in f]

    def share(frames_mask):
        sel = [s for f, keep in zip(records, frames_mask) if keep for s in f]
        return {k: float(np.mean([s[k] for s in sel])) for k in ("x", "Q", "v", "v_loaded")}

    per_frame = np.array([len(f) for f in records])
    hs = np.array([s["h"] for s in flat])
    first = np.array([f[0]["h"] for f in records])
    last = np.array([f[-1]["h"] for f in records])
    out = {"frames": frames, "dt": dt, "mass": mass, "damping": damping, "rtol": rtol,
           "growth": growth, "atol_v_scale": atol_v_scale, "steps": steps,
           "atol_x": atol_x, "atol_v": atol_v,
           "steps_per_frame": float(per_frame.mean()),
           "steps_per_frame_histogram": np.bincount(per_frame).tolist(),
           "order_histogram": np.bincount([s["order"] for s in flat]).tolist(),
           "error_test_failures": int(sum(s["etf"] for s in flat)),
           "newton_failures": int(sum(s["ncf"] for s in flat)),
           "h_median": float(np.median(hs)), "h_first_median": float(np.median(first)),
           "h_last_median": float(np.median(last)),
           "last_step_below_tenth_of_median": int(np.sum(last < 0.1 * np.median(hs))),
           "steps_small_kink": float(per_frame[small].mean()),
           "steps_large_kink": float(per_frame[large].mean()),
           "error_share": share(np.ones(len(records), bool)),
           "error_share_small_kink": share(small), "error_share_large_kink": share(large)}
    if check:
        out["error"] = _error(response, _reference(frames, dt, mass, damping))
    return out


def by_kink(frames=600, dt=DT, mass=MASS, damping=DAMPING, rtol=RTOL) -> dict:
    import kelvinnet as kn
    tk, fk = _samples(frames, dt)
    st = kn.Stepper(_scene(kn.Step(AMPLITUDE), mass, damping), rtol=rtol)
    counts = []
    for k in range(frames):
        st.advance(dt, load=(fk[k], fk[k + 1]))
        counts.append(st.steps)
    st.close()
    spf = np.diff(np.concatenate([[0], counts]))[1:]
    kink = np.abs(np.diff(np.diff(fk))) / dt
    rel = kink / kink.max()
    bins = [(0.0, 0.2), (0.2, 0.4), (0.4, 0.6), (0.6, 0.8), (0.8, 1.0 + 1e-12)]
    return {"steps": int(counts[-1]), "max_kink": float(kink.max()),
            "bins": [{"kink": f"{a:.1f}-{min(b, 1.0):.1f}", "frames": int(np.sum((rel >= a) & (rel < b))),
                      "steps_per_frame": float(spf[(rel >= a) & (rel < b)].mean())}
                     for a, b in bins],
            "correlation": float(np.corrcoef(spf, kink)[0, 1])}


def _stepper_steps(frames, dt, mass, damping, rtol):
    import kelvinnet as kn
    tk, fk = _samples(frames, dt)
    st = kn.Stepper(_scene(kn.Step(AMPLITUDE), mass, damping), rtol=rtol)
    r = [st.advance(dt, load=(fk[k], fk[k + 1])).response for k in range(frames)]
    steps = st.steps
    st.close()
    return steps, np.array(r)


def _solve(load, t_end, mass, damping, rtol, t_eval):
    import kelvinnet as kn
    sol = kn.solve(_scene(load, mass, damping, t_end=t_end), rtol=rtol, t_eval=t_eval)
    return sol.stats.steps, sol.response, sol.stats.extra.get("joined", 0)


def compare(frames=600, dt=DT, mass=MASS, damping=DAMPING, rtol=RTOL) -> dict:
    import kelvinnet as kn
    tk, fk = _samples(frames, dt)
    ref = _reference(frames, dt, mass, damping)
    out = {}
    steps, r = _stepper_steps(frames, dt, mass, damping, rtol)
    out["stepper"] = {"steps": steps, "error": _error(r, ref)}
    steps, r, joined = _solve(kn.Table(tk, fk), tk[-1], mass, damping, rtol, tk[1:])
    out["solve_table"] = {"steps": steps, "joined": joined, "error": _error(r, ref)}
    for r in (1e-5, 3e-6, 1e-7):  # the same solve over a tolerance series
        steps, resp, joined = _solve(kn.Table(tk, fk), tk[-1], mass, damping, r, tk[1:])
        out[f"solve_table_rtol_{r:g}"] = {"steps": steps, "joined": joined,
                                          "error": _error(resp, ref)}
    smooth_ref = _solve(_smooth(), tk[-1], mass, damping, 1e-10, tk[1:])[1]
    for name, load in (("solve_smooth_pieces", _smooth(dt)), ("solve_smooth", _smooth())):
        steps, r, joined = _solve(load, tk[-1], mass, damping, rtol, tk[1:])
        out[name] = {"steps": steps, "joined": joined, "error_vs_smooth": _error(r, smooth_ref)}
    for v in out.values():
        v["per_frame"] = v["steps"] / frames
    return out


def sweep(frames=120) -> list:
    rows = []
    cases = ([dict(mass=m) for m in (0.0005, 0.005, 0.05, 0.5)]
             + [dict(damping=c) for c in (0.01, 0.1, 1.0)]
             + [dict(dt=d) for d in (1 / 120, 1 / 30, 1 / 15)]
             + [dict(rtol=r) for r in (1e-5, 1e-7, 1e-8)])
    lam_max = physics()["lambda_max"]
    for case in cases:
        p = dict(dt=DT, mass=MASS, damping=DAMPING, rtol=RTOL) | case
        n = int(round(frames * DT / p["dt"]))  # the same span of time
        steps, _ = _stepper_steps(n, p["dt"], p["mass"], p["damping"], p["rtol"])
        tk = np.arange(n + 1) * p["dt"]
        smooth, _, _ = _solve(_smooth(p["dt"]), tk[-1], p["mass"], p["damping"], p["rtol"],
                              tk[1:])
        w = math.sqrt(lam_max / p["mass"])
        rows.append(p | {"span_s": n * p["dt"], "stepper_steps": steps,
                         "stepper_per_60th": steps / (n * p["dt"] * 60),
                         "smooth_pieces_per_60th": smooth / (n * p["dt"] * 60),
                         "omega_max": w,
                         "stepper_steps_per_top_period": steps / (n * p["dt"]) * 2 * math.pi / w})
        print(json.dumps(rows[-1]), flush=True)
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--frames", type=int, default=600)
    p.add_argument("--sweep-frames", type=int, default=120)
    p.add_argument("--parts", default=",".join(PARTS))
    p.add_argument("--json", type=Path, default=None)
    a = p.parse_args(argv)
    parts = a.parts.split(",")
    unknown = sorted(set(parts) - set(PARTS))
    if unknown:
        p.error(f"unknown parts {unknown}; choose from {list(PARTS)}")
    out = {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
           "scene": f"lattice(20, 20), Prony.paper(), green, mass {MASS:g}, damping "
                    f"{DAMPING:g} per node, frames of 1/60 s of {AMPLITUDE:g} (1 - cos(2 pi "
                    f"{FREQUENCY:g} t)) / 2 per top node, linear over each frame, rtol {RTOL:g}"}
    try:
        from benchmarks.stepper import _commit
    except ImportError:  # run as a script: benchmarks/ is on the path
        from stepper import _commit
    out["commit"] = _commit()

    def show(name, value):
        out[name] = value
        print(f"{name}: {json.dumps(value, indent=1)}", flush=True)

    if "physics" in parts:
        show("physics", physics())
    if "traced" in parts:
        show("traced", traced(a.frames))
    if "by_kink" in parts:
        show("by_kink", by_kink(a.frames))
    if "compare" in parts:
        show("compare", compare(a.frames))
    if "sweep" in parts:
        show("sweep", sweep(a.sweep_frames))
    if "growth" in parts:
        show("growth", [traced(a.frames, rtol=r, growth=g)
                        for r in (1e-5, 3e-6, 1e-6, 3e-7, 1e-7)
                        for g in ((None, "eta10", "restore", "split") if r in (1e-6, 1e-7)
                                  else (None, "split"))])
    if "atol" in parts:
        show("atol", [traced(a.sweep_frames, atol_v_scale=s) for s in (0.1, 1.0, 10.0)])
    if a.json is not None:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).parent))
    sys.exit(main())
