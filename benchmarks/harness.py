"""Work-precision benchmark of IDA against the paper's method and the peers.

``python -m benchmarks [--quick] [--out DIR] [--markdown PATH]`` (or
``python benchmarks/harness.py``, from a source checkout) runs every scene (M1-M4 mild,
S1-S2 stiff) with every method over its accuracy knob, and writes

* ``DIR/bench.csv``: one row per run (error by the DESIGN.md metric, best-of-repeats
  wall time, steps, residual and Jacobian evaluations, factorizations, status);
* ``DIR/wp_<scene>.png``: log-log error against wall time per scene;
* ``DIR/scaling.csv`` and ``DIR/scaling.png``: M2 at ``rtol=1e-6`` on growing lattices;
* ``DIR/BENCHMARKS.md`` (or ``PATH``): machine, references, tables of time to error 1e-6
  and 1e-8 per method and its ratio to IDA, the targets met or missed.

Nothing is written outside ``DIR`` unless ``--markdown`` names another path.  Every
scene's reference is independent of the method measured against it: exact where a
closed form exists (:mod:`benchmarks.references`), otherwise IDA on a different
linear-solver path at a tighter tolerance (:func:`reference_for`).

Every run happens in a worker process (one at a time, the machine is shared), so a run
past the cap (120 s) is stopped by killing the worker and reported ``> 120 s``; the
peers of this package also stop themselves cleanly through ``max_wall``.  Timing is the
best of three runs in the same worker for runs under a second, one run otherwise.
"""

from __future__ import annotations

import argparse
import csv
import datetime as _dt
import math
import os
import multiprocessing as mp
import platform
import resource
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

if __package__ in (None, ""):  # run as a script: make the checkout's ``benchmarks`` importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.references import creep_recovery, elastic_lattice, error_of
from kelvinnet.errors import FailureReason

__all__ = ["bench_main", "run_bench", "build_scene", "SCENES", "Reference", "reference_for",
           "check_independent"]

CAP = 120.0
TARGETS = (1e-6, 1e-8)
SCENES = ("M1", "M2", "M3", "M4", "S1", "S2")
# Larger lattices for the CasADi comparison, run only when named (``--scenes``): M2 and M3
# on 60 x 60 (40 x 40 quick: still small, but distinct from the 20 x 20 scenes).
LARGE_SCENES = ("M2_60", "M3_60")
ALL_SCENES = SCENES + LARGE_SCENES
# Scenes on which CasADi's IDAS runs as a peer when it is installed (an optional
# benchmark dependency: ``pip install '.[bench]'``).
CASADI_SCENES = ("M2", "M3") + LARGE_SCENES
# On the large scenes only IDA (its "auto" path) and CasADi run: the other peers'
# standing is measured on the 20 x 20 scenes.
CASADI_RTOLS = [10.0 ** -k for k in range(4, 12)]
METHOD_NAMES = ("ida", "recursion", "volterra", "reduced", "casadi")
EXPLICIT = ("RK45", "DOP853")
IMPLICIT = ("LSODA", "BDF", "Radau")
# A peer capped at its loosest setting on the first scene is not rerun on these
# (same lattice and unknowns; green strain costs an inner Newton solve on top).
INHERIT = {"M3": "M2", "M4": "M2", "S2": "S1"}
CSV_COLUMNS = ["scene", "method", "variant", "knob", "knob_value", "status", "error",
               "wall_time", "build_time", "repeats", "steps", "residual_evals", "jacobian_evals",
               "factorizations", "unknowns", "note"]


# ---------------------------------------------------------------------------------
# Scenes and exact references (built inside the worker)
# ---------------------------------------------------------------------------------
def _lattice_size(quick: bool, key: str = "M2") -> int:
    if key in LARGE_SCENES:
        return 5 if quick else int(key.split("_")[1])
    return 3 if quick else 20


def stiff_spectrum():
    import kelvinnet as kn
    return kn.Prony(10.0 ** np.arange(-6, 7), gamma0=0.05)


EXACT_LATTICE = ("exact: the device's creep-recovery (closed form) x the lattice's static "
                 "compliance, assembled independently (benchmarks.references)")


def build_scene(key: str, quick: bool):
    """``(scene, t_eval, exact_reference_or_None, note)`` for a scene key; the note
    describes the exact reference, or the scene when it has none."""
    import kelvinnet as kn
    paper = kn.Prony.paper()
    n = _lattice_size(quick, key)
    t80 = np.linspace(0.0, 80.0, 401)
    if key == "M1":
        load = kn.OnOff(1.0, 0.0, 40.0)
        sc = kn.Scene(kn.device(), paper, load, t_end=80.0)
        return (sc, t80, creep_recovery(paper, 1.0, 1.0, 40.0, t80),
                "exact: the Prony creep compliance (closed form)")
    if key in ("M2", "M2_60"):
        net = kn.lattice(n, n)
        sc = kn.Scene(net, paper, kn.OnOff(0.02, 0.0, 40.0), t_end=80.0)
        c, _ = elastic_lattice(net, paper.modulus)
        ref = creep_recovery(paper, 0.02, c, 40.0, t80)
        return sc, t80, ref, EXACT_LATTICE
    if key in ("M3", "M3_60"):
        sc = kn.Scene(kn.lattice(n, n), paper, kn.OnOff(0.02, 0.0, 40.0), strain="green", t_end=80.0)
        return sc, t80, None, ""
    if key == "M4":
        period = 8 * np.pi
        load = kn.Triangle(0.01 / (2 * np.pi), period)  # peak 0.01 per node
        t_end = 3 * period
        sc = kn.Scene(kn.lattice(n, n), paper, load, strain="green", t_end=t_end)
        return sc, np.linspace(0.0, t_end, 401), None, ""
    if key in ("S1", "S2"):
        spec = stiff_spectrum()
        net = kn.lattice(n, n)
        t_eval = np.concatenate([[0.0], np.logspace(-7, 8, 151)])
        c, e_unit = elastic_lattice(net, spec.modulus)
        if key == "S1":
            amp = 0.01
            sc = kn.Scene(net, spec, kn.OnOff(amp, 0.0, 1e7), t_end=1e8)
            ref = creep_recovery(spec, amp, c, 1e7, t_eval)
            return sc, t_eval, ref, EXACT_LATTICE
        # Long-term strain ~ e_unit * amp / gamma0: about 10 %.
        amp = 0.10 * spec.gamma0 / e_unit
        sc = kn.Scene(net, spec, kn.OnOff(amp, 0.0, 1e7), strain="green", t_end=1e8)
        return sc, t_eval, None, f"load {amp:.4g} per node"
    raise ValueError(f"unknown scene {key!r}; choose one of {list(ALL_SCENES)}")


# ---------------------------------------------------------------------------------
# Worker
# ---------------------------------------------------------------------------------
def _peak_rss() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024.0


def _worker(conn, quick: bool) -> None:
    import warnings
    warnings.filterwarnings("ignore")
    import kelvinnet as kn
    cache: dict = {}
    while True:
        task = conn.recv()
        if task is None:
            return
        kind = task["kind"]
        try:
            if kind == "probe":
                conn.send({"ok": True, "value": _probe(kn)})
                continue
            if kind == "scaling":
                conn.send({"ok": True, "value": _scaling_point(kn, task["n"], task["rtol"])})
                continue
            if kind == "casadi_scaling":
                conn.send({"ok": True, "value": _casadi_scaling_point(kn, task["n"], task["rtol"])})
                continue
            key = task["scene"]
            if key not in cache:
                cache[key] = build_scene(key, quick)
                warm_up(kn, cache[key][0])
            sc, t_eval, _, _ = cache[key]
            if task["method"] == "casadi":
                conn.send({"ok": True, "value": _casadi_run(sc, t_eval, task["rtol"],
                                                            task.get("once", False))})
                continue
            opts = dict(task.get("options", {}))
            if "grid_per_decade" in opts:
                per_decade = opts.pop("grid_per_decade")
                if task["method"] == "volterra":  # its own geometric grid per piece
                    opts.update(grid="geometric", dt=GRID_H0, ratio=10.0 ** (1.0 / per_decade))
                else:
                    opts["grid"] = geometric_grid(sc, per_decade)
            best, first = math.inf, None
            for r in range(3):
                t0 = time.perf_counter()
                sol = kn.solve(sc, task["method"], rtol=task["rtol"], t_eval=t_eval, **opts)
                wall = time.perf_counter() - t0
                best = min(best, wall)
                first = first or sol
                if wall > 1.0 or task.get("once"):
                    break
            conn.send({"ok": True, "value": {"response": first.response, "stats": first.stats,
                                             "wall": best, "repeats": r + 1}})
        except Exception as exc:  # reported, never hidden: status + message in the CSV
            reason = exc.reason.value if isinstance(exc, kn.SolverError) else None
            conn.send({"ok": False, "error": f"{type(exc).__name__}: {exc}",
                       "t": getattr(exc, "t", None), "reason": reason})


def _casadi_run(sc, t_eval, rtol: float, once: bool) -> dict:
    """CasADi IDAS on a scene: built once for this rtol (timed apart), then the best of
    three solves for solves under a second, as for every other method."""
    from benchmarks.casadi_peer import CasadiPeer
    peer = CasadiPeer(sc, t_eval, rtol)
    best, first = math.inf, None
    for r in range(1 if once else 3):
        res = peer.solve()
        best = min(best, res.solve_time)
        first = first or res
        if res.solve_time > 1.0:
            break
    return {"response": first.response, "stats": first.stats, "wall": best,
            "build": peer.build_time, "repeats": r + 1}


def _casadi_scaling_point(kn, n: int, rtol: float) -> dict:
    """The scaling study's scene (M2 on an n x n lattice) with CasADi IDAS."""
    from benchmarks.casadi_peer import CasadiPeer
    sc = kn.Scene(kn.lattice(n, n), kn.Prony.paper(), kn.OnOff(0.02, 0.0, 40.0), t_end=80.0)
    t_eval = np.linspace(0.0, 80.0, 401)
    base = _peak_rss()
    peer = CasadiPeer(sc, t_eval, rtol)
    wall = math.inf
    for _ in range(3):
        res = peer.solve()
        wall = min(wall, res.solve_time)
        if wall > 20.0:
            break
    return {"n": n, "unknowns": res.stats.unknowns, "wall": wall, "build": peer.build_time,
            "steps": res.stats.steps, "peak_rss": _peak_rss(), "baseline_rss": base}


def _probe(kn) -> dict:
    """Which optional methods and IDA linear solvers this build offers."""
    from benchmarks.casadi_peer import casadi_version
    out = {"methods": sorted(kn.METHODS), "ida_linsolvers": [None], "casadi": casadi_version()}
    sc = kn.Scene(kn.device(), kn.Prony.paper(), kn.Step(1.0), t_end=1.0)
    try:
        kn.solve(sc, "ida", rtol=1e-4, t_eval=[0.0, 1.0], linsolver="sparse")
    except ValueError:
        return out
    from kelvinnet.solvers import ida as ida_mod
    # "auto" only picks one of the others by size: benchmark the concrete paths.
    names = [n for n in getattr(ida_mod, "LINSOLVERS", ("sparse", "dense", "band", "gmres"))
             if n != "auto"]
    ok = []
    for name in names:
        try:
            kn.solve(sc, "ida", rtol=1e-4, t_eval=[0.0, 1.0], linsolver=name)
            ok.append(name)
        except Exception:
            pass
    out["ida_linsolvers"] = ok or [None]
    if "volterra" in kn.METHODS:
        try:
            kn.solve(sc, "volterra", t_eval=[0.0, 1.0], dt=0.1, grid="geometric", ratio=1.5)
            out["volterra_grid"] = True
        except Exception:
            out["volterra_grid"] = False
    return out


GRID_H0 = 1e-8  # first step after each breakpoint on the stiff scenes (tau_min = 1e-6)


def geometric_grid(scene, per_decade: int, h0: float = GRID_H0) -> np.ndarray:
    """Step times growing geometrically from each load breakpoint: first step ``h0``
    (below the fastest relaxation time), ``per_decade`` steps per decade."""
    parts = []
    for p in scene.load.pieces(scene.t_end):
        length = p.stop - p.start
        m = max(1, int(round(per_decade * math.log10(length / h0))))
        parts.append(p.start + np.geomspace(h0, length, m + 1))
        parts.append([p.start])
    g = np.unique(np.concatenate(parts))
    return g[(g >= 0) & (g <= scene.t_end)]


def warm_up(kn, scene) -> float:
    """Compile the numba link loops for this scene's link law (once per process, about
    a second) with a short, loose IDA solve, so that no timed run includes it.  The
    peers use the same compiled loops.  Returns the time it took."""
    t0 = time.perf_counter()
    from kelvinnet.assembly import Assembly
    Assembly(scene)  # sympy work is setup, not solve
    short = kn.Scene(scene.net, scene.spec, scene.load, strain=scene.strain,
                     energy=scene.energy, control=scene.control, t_end=scene.t_end * 1e-3)
    # "schur" explicitly: on a network under 64 free displacements "auto" takes the
    # sparse path and would leave the Schur loops uncompiled (found in the scaling study,
    # whose first size paid for them).  Then the embedded driver, whose callbacks for
    # this link law compile (and whose law-independent ones load from numba's disk
    # cache) on first use: about 1 s that a single timed run, as in the scaling
    # study, would otherwise include.
    kn.solve(short, "ida", rtol=1e-3, t_eval=[0.0, short.t_end], linsolver="schur")
    try:
        kn.solve(short, "ida", rtol=1e-3, t_eval=[0.0, short.t_end], linsolver="embedded")
    except ValueError:
        pass  # the embedded driver does not apply to this scene; "auto" will not pick it
    return time.perf_counter() - t0


def _scaling_point(kn, n: int, rtol: float) -> dict:
    sc = kn.Scene(kn.lattice(n, n), kn.Prony.paper(), kn.OnOff(0.02, 0.0, 40.0), t_end=80.0)
    warm_up(kn, kn.Scene(kn.lattice(3, 3), sc.spec, sc.load, t_end=sc.t_end))
    base = _peak_rss()
    # Best of three, as for every other figure: on this host one cold run of the same
    # 40 x 40 solve took 0.23 ... 1.09 s (the Python setup around IDA, mostly fresh
    # memory, varied; IDA's own part did not).  Peak RSS is the maximum over the runs.
    wall = math.inf
    for _ in range(3):
        t0 = time.perf_counter()
        sol = kn.solve(sc, "ida", rtol=rtol)
        wall = min(wall, time.perf_counter() - t0)
        if wall > 20.0:
            break
    return {"n": n, "unknowns": sol.stats.unknowns, "wall": wall, "steps": sol.stats.steps,
            "peak_rss": _peak_rss(), "baseline_rss": base}


class Worker:
    """One worker process; killed and replaced when a run passes its time limit."""

    def __init__(self, quick: bool) -> None:
        self.quick = quick
        self._start()

    def _start(self) -> None:
        ctx = mp.get_context("spawn")
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_worker, args=(child, self.quick), daemon=True)
        self.proc.start()

    def call(self, task: dict, timeout: float) -> dict | None:
        """The worker's answer, or ``None`` if it took longer than ``timeout``."""
        self.conn.send(task)
        if self.conn.poll(timeout):
            return self.conn.recv()
        self.proc.kill()
        self.proc.join()
        self._start()
        return None

    def close(self) -> None:
        try:
            self.conn.send(None)
            self.proc.join(10)
        finally:
            if self.proc.is_alive():
                self.proc.kill()


# ---------------------------------------------------------------------------------
# Sweeps
# ---------------------------------------------------------------------------------
@dataclass
class Row:
    scene: str
    method: str
    variant: str
    knob: str
    knob_value: float
    status: str = "ok"
    error: float = math.nan
    wall_time: float = math.nan
    build_time: float = math.nan
    repeats: int = 0
    steps: float = math.nan
    residual_evals: float = math.nan
    jacobian_evals: float = math.nan
    factorizations: float = math.nan
    unknowns: float = math.nan
    note: str = ""

    def as_dict(self) -> dict:
        return {k: getattr(self, k) for k in CSV_COLUMNS}


@dataclass
class Series:
    """One method variant over its knob, loosest first."""

    method: str
    variant: str
    knob: str
    values: list
    options: dict = field(default_factory=dict)
    explicit: bool = False


def plan(key: str, quick: bool, probe: dict) -> list[Series]:
    stiff = key.startswith("S")
    rtols_ida = [1e-4, 1e-8] if quick else [10.0 ** -k for k in range(4, 13)]
    casadi = []
    if probe.get("casadi") and key in CASADI_SCENES:
        casadi = [Series("casadi", "idas", "rtol", [1e-4, 1e-8] if quick else CASADI_RTOLS)]
    if key in LARGE_SCENES:
        return [Series("ida", "auto", "rtol", rtols_ida, {"linsolver": "auto"})] + casadi
    out = []
    for ls in probe["ida_linsolvers"]:
        opts = {} if ls is None else {"linsolver": ls}
        out.append(Series("ida", ls or "default", "rtol", rtols_ida, opts))
    if stiff:
        per_dec = [5, 20] if quick else [10, 40, 160, 640, 2560]
        out.append(Series("recursion", "geometric grid", "steps/decade", per_dec))
    else:
        dts = [0.2, 0.05] if quick else [0.2 / 2 ** k for k in range(7)]
        out.append(Series("recursion", "uniform dt", "dt", dts))
    if "volterra" in probe["methods"]:
        if stiff:
            if probe.get("volterra_grid"):
                out.append(Series("volterra", "geometric grid", "steps/decade",
                                  [5, 20] if quick else [10 * 2 ** k for k in range(7)]))
        else:
            # Down to dt = 0.2/64: the O(n^2) history sum reaches the 120 s cap there
            # or before, so the series shows where the paper's method stops.
            out.append(Series("volterra", "uniform dt", "dt",
                              [0.2, 0.1] if quick else [0.2 / 2 ** k for k in range(7)]))
    exp_tols = [1e-4, 1e-7] if quick else [1e-4, 1e-6, 1e-8, 1e-10]
    imp_tols = [1e-4, 1e-7] if quick else [1e-4, 1e-6, 1e-8]
    for integ in EXPLICIT:
        out.append(Series("reduced", integ, "rtol", exp_tols, {"integrator": integ}, explicit=True))
    # Quick runs leave the dense-Jacobian integrators out of the long stiff scenes
    # (tens of seconds even on a 3 x 3 lattice); the full run has them.
    for integ in () if (quick and stiff) else IMPLICIT:
        out.append(Series("reduced", integ, "rtol", imp_tols, {"integrator": integ}))
    return out + casadi


def _knob_options(s: Series, value) -> tuple[float, dict]:
    opts = dict(s.options)
    if s.knob == "rtol":
        return value, opts
    if s.knob == "dt":
        opts["dt"] = value
    else:
        opts["grid_per_decade"] = value
    return 1e-6, opts


def run_series(worker: Worker, key: str, s: Series, ref: Reference, t_end: float,
               cap: float, probe_wall: float, log) -> list[Row]:
    check_independent(ref, f"{s.method}/{s.variant}")
    rows: list[Row] = []
    own = s.method in ("recursion", "reduced")
    stop_note = ""
    for value in s.values:
        row = Row(key, s.method, s.variant, s.knob, value)
        if stop_note:
            row.status, row.note = "skipped", stop_note
            rows.append(row)
            continue
        rtol, opts = _knob_options(s, value)
        budget = cap
        if own:
            # Explicit integrators on a stiff scene are stability-bound (constant step):
            # a short probe plus a linear projection tells whether they can finish.
            budget = probe_wall if (s.explicit and key.startswith("S")) else cap
            opts["max_wall"] = budget
        task = {"kind": "run", "scene": key, "method": s.method, "rtol": rtol, "options": opts}
        ans = worker.call(task, timeout=budget * 3 + 60 if own else cap + 60)
        if ans is None:
            row.status, row.note = f"> {cap:g} s", "worker killed at the cap"
        elif not ans["ok"]:
            msg = ans["error"]
            reason = ans.get("reason")
            if reason == FailureReason.WALL_TIME.value:
                t_hit = ans["t"] or 0.0
                proj = budget * t_end / t_hit if t_hit > 0 else math.inf
                row.status = f"> {cap:g} s"
                row.note = (f"stopped after {budget:g} s at t={t_hit:.3g} of {t_end:g}"
                            + (f"; linear projection {proj:.3g} s" if budget < cap else ""))
                if budget < cap and proj < 10 * cap:
                    # Too close to call from the probe: run it with the full cap.
                    opts["max_wall"] = cap
                    ans = worker.call({**task, "options": opts}, timeout=cap * 3 + 60)
                    if ans and ans["ok"]:
                        row.status, row.note = "ok", ""
                    elif ans:
                        row.note = ans["error"]
            elif reason == FailureReason.MEMORY_LIMIT.value:  # refused before it started
                row.status, row.note = "not run", msg
            else:
                row.status, row.note = "failed", f"[{reason or 'exception'}] {msg}"
        if ans is not None and ans["ok"]:
            v = ans["value"]
            st = v["stats"]
            row.error = error_of(v["response"], ref.response)
            row.wall_time, row.repeats = v["wall"], v["repeats"]
            row.build_time = v.get("build", math.nan)
            row.steps = st.steps
            row.residual_evals = st.residual_evals
            row.jacobian_evals = st.jacobian_evals
            row.factorizations = st.factorizations
            row.unknowns = st.unknowns
            if row.wall_time > cap:
                # Methods without a wall-clock budget are killed only at cap + 60 s;
                # one that finishes in between is still past the cap.
                row.note = f"finished in {row.wall_time:.0f} s with error {row.error:.2e}, past the cap"
                row.status, row.error, row.wall_time = f"> {cap:g} s", math.nan, math.nan
        if row.status != "ok" and not stop_note:
            stop_note = f"not run: a looser setting ended '{row.status}'"
        log(f"  {key} {s.method}/{s.variant} {s.knob}={value:g}: {row.status} "
            f"err={row.error:.2e} t={row.wall_time:.3g}s {row.note}")
        rows.append(row)
    return rows


REF_RTOL = 1e-13  # below the tightest measured rtol (1e-12)
# Paths for IDA references, in order of preference: the whole-system direct solver first
# (it shares only the residual with the Schur-complement paths "schur" and "embedded"),
# then "schur", the reference for the "sparse" series itself.
REFERENCE_PATHS = ("sparse", "schur", "dense", "band", "gmres", "embedded")


@dataclass(frozen=True)
class Reference:
    """A scene's reference response and what produced it.

    ``source`` is ``"exact"`` or the name of the series (``"ida/sparse"``) whose method
    and linear-solver path computed it: :func:`check_independent` refuses it for that
    series.
    """

    response: np.ndarray
    source: str
    description: str


def check_independent(ref: Reference, series: str) -> None:
    """Refuse a reference that the measured series itself produced."""
    if ref.source == series:
        raise RuntimeError(f"reference {ref.description!r} was computed by {series}, the series "
                           "it would measure: a method is never its own reference")


def reference_for(refs: list[Reference], series: str) -> Reference | None:
    """The first of a scene's references not produced by ``series`` (``None`` if every
    one was)."""
    return next((r for r in refs if r.source != series), None)


def scene_references(worker: Worker, key: str, quick: bool, probe: dict,
                     log) -> tuple[list[Reference], str, float]:
    """The scene's references (one exact one, or IDA on two different linear-solver
    paths), the report's sentence on them, and ``t_end``."""
    sc, t_eval, exact, note = build_scene(key, quick)
    if exact is not None:
        return [Reference(exact, "exact", note)], note, sc.t_end
    available = probe["ida_linsolvers"]
    paths = [p for p in REFERENCE_PATHS if p in available][:2] or [None]
    refs = []
    for path in paths:
        opts = {} if path is None else {"linsolver": path}
        ans = worker.call({"kind": "run", "scene": key, "method": "ida", "rtol": REF_RTOL,
                           "options": opts, "once": True}, timeout=1800)
        if ans is None or not ans["ok"]:
            raise RuntimeError(f"reference for {key} (IDA {opts}) failed: {ans and ans['error']}")
        name = f"ida/{path or 'default'}"
        log(f"  {key} reference {name} rtol={REF_RTOL:g}: {ans['value']['wall']:.2f} s")
        refs.append(Reference(ans["value"]["response"], name,
                              f"IDA linsolver={path or 'default'} at rtol={REF_RTOL:g}"))
    text = f"{refs[0].description} for every series but {refs[0].source}"
    if len(refs) > 1:
        text += (f", which is measured against {refs[1].description}; the two references "
                 f"differ by {error_of(refs[1].response, refs[0].response):.1e} (error metric)")
    else:
        text += ", which is not measured (no second linear-solver path in this build)"
    return refs, text + (f"; {note}" if note else ""), sc.t_end


def richardson_check(worker: Worker, key: str, ref: Reference, quick: bool) -> str:
    """Richardson-extrapolated recursion (second order) against the IDA reference."""
    dts = (0.05, 0.025) if quick else (0.0125, 0.00625)
    res = []
    for dt in dts:
        ans = worker.call({"kind": "run", "scene": key, "method": "recursion", "rtol": 1e-6,
                           "options": {"dt": dt}, "once": True}, timeout=600)
        if ans is None or not ans["ok"]:
            return f"Richardson check failed: {ans and ans['error']}"
        res.append(ans["value"]["response"])
    rich = (4 * res[1] - res[0]) / 3
    return (f"recursion dt={dts[1]:g}: error {error_of(res[1], ref.response):.2e} against "
            f"{ref.description}; Richardson-extrapolated ({dts[0]:g}, {dts[1]:g}): "
            f"{error_of(rich, ref.response):.2e}")


# ---------------------------------------------------------------------------------
# Summaries
# ---------------------------------------------------------------------------------
def time_to(rows: list[Row], eps: float) -> tuple[float, str]:
    """Wall time for ``error <= eps`` along one series: interpolated (log-log) between
    the bracketing runs, or measured; ``(nan, reason)`` if not reached."""
    ok = [r for r in rows if r.status == "ok" and np.isfinite(r.error) and r.error > 0]
    for r0, r1 in zip(ok, ok[1:]):
        if r0.error > eps >= r1.error:
            w = math.log(eps / r0.error) / math.log(r1.error / r0.error)
            t = math.exp(math.log(r0.wall_time) + w * math.log(r1.wall_time / r0.wall_time))
            return t, "interp."
    hits = [r.wall_time for r in ok if r.error <= eps]
    if hits:
        return min(hits), "measured"
    if any(r.status.startswith(">") for r in rows):
        return math.nan, f"> {CAP:g} s"
    if any(r.status == "failed" for r in rows):
        return math.nan, "failed (reason in the CSV)"
    if any(r.status == "not run" for r in rows):
        return math.nan, "not run"
    best = min((r.error for r in ok), default=math.nan)
    return math.nan, f"not reached (best {best:.1e})"


def machine_info() -> dict:
    info = {"date": _dt.datetime.now().strftime("%Y-%m-%d %H:%M"), "python": platform.python_version(),
            "platform": platform.platform()}
    try:
        lscpu = subprocess.run(["lscpu"], capture_output=True, text=True, timeout=10).stdout
        for line in lscpu.splitlines():
            k, _, v = line.partition(":")
            if k.strip() in ("Model name", "CPU(s)", "Thread(s) per core", "Core(s) per socket"):
                info[k.strip()] = v.strip()
    except (OSError, subprocess.SubprocessError):
        info["Model name"] = platform.processor() or "unknown"
    import numpy, scipy
    info["numpy"], info["scipy"] = numpy.__version__, scipy.__version__
    try:
        import sksundae
        info["scikit-sundae"] = sksundae.__version__
    except (ImportError, AttributeError):
        pass
    from benchmarks.casadi_peer import casadi_version
    info["casadi"] = casadi_version() or "not installed"
    import kelvinnet
    info["kelvinnet"] = str(Path(kelvinnet.__file__).resolve().parent)
    try:
        git = lambda *a: subprocess.run(["git", *a], capture_output=True, text=True, timeout=10,
                                        cwd=Path(__file__).parent).stdout.strip()
        info["commit"] = git("rev-parse", "--short", "HEAD") + (
            " (with uncommitted changes)" if git("status", "--porcelain", "--untracked-files=no") else "")
    except (OSError, subprocess.SubprocessError):
        pass
    return info


def plot_scene(key: str, rows: list[Row], path: Path, note: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(8.6, 5))
    series: dict[str, list[Row]] = {}
    for r in rows:
        series.setdefault(f"{r.method}/{r.variant}", []).append(r)
    markers = "os^vD<>ph*"
    for i, (name, rs) in enumerate(series.items()):
        ok = [r for r in rs if r.status == "ok" and r.error > 0]
        capped = [r for r in rs if r.status.startswith(">")]
        label = name + (" (some > cap)" if capped else "")
        if not ok:
            label = name + (f" : all {capped[0].status}" if capped else
                            f" : {rs[0].status}")
            ax.plot([], [], markers[i % len(markers)] + "-", label=label)
            continue
        ax.loglog([r.error for r in ok], [r.wall_time for r in ok],
                  markers[i % len(markers)] + "-", label=label,
                  lw=2.5 if name.startswith("ida") else 1.2)
    for eps in TARGETS:
        ax.axvline(eps, color="0.7", ls=":", lw=1)
    ax.set_xlabel("error  max|r - ref| / max|ref|")
    ax.set_ylabel("wall time (s), best of repeats")
    ax.set_title(f"{key}: work-precision  (reference: {note})", fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    # Outside the axes: inside, on S2, it hid part of the IDA curve.
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_scaling(points: list[dict], path: Path, slope: float, casadi=()) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    n = np.array([p["unknowns"] for p in points], dtype=float)
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
    a1.loglog(n, [p["wall"] for p in points], "o-", label="IDA")
    if casadi:
        nc = [p["unknowns"] for p in casadi]
        a1.loglog(nc, [p["wall"] for p in casadi], "s--", label="CasADi IDAS (solve)")
        a1.loglog(nc, [p["build"] for p in casadi], "^:", label="CasADi IDAS (build)")
        a1.legend()
    a1.set_xlabel("unknowns"); a1.set_ylabel("wall time (s)")
    a1.set_title(f"M2, rtol=1e-6: IDA's fitted exponent {slope:.2f}")
    a2.loglog(n, [p["peak_rss"] / 1e6 for p in points], "s-", label="peak RSS (IDA)")
    a2.loglog(n, [(p["peak_rss"] - p["baseline_rss"]) / 1e6 for p in points], "^-",
              label="RSS growth during the solve")
    a2.set_xlabel("unknowns"); a2.set_ylabel("MB (IDA's worker)"); a2.legend()
    for a in (a1, a2):
        a.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _fmt_t(t: float, how: str) -> str:
    if not np.isfinite(t):
        return how
    return f"{t:.3g} s" + (" (interp.)" if how == "interp." else "")


def write_markdown(path: Path, info: dict, scenes: dict, scaling: dict | None, probe: dict,
                   quick: bool, cap: float, analysis: Path | None = None,
                   appendices: tuple[Path, ...] = ()) -> dict:
    """Write the report; return the target verdicts.  ``appendices`` are markdown files
    (an A/B comparison from ``benchmarks.compare``) appended as they are."""
    L = ["# kelvinnet benchmarks: work-precision", ""]
    L.append(f"Generated by `python -m benchmarks{' --quick' if quick else ''}` on {info['date']}"
             + (" — **quick run: small lattices, short sweeps; not the reported benchmark**" if quick else "") + ".")
    if analysis is not None and analysis.exists():
        # Hand-written reading of the numbers (dated, with the run it refers to).
        L += ["", analysis.read_text().rstrip()]
    L += ["", "## Machine", ""]
    for k in ("Model name", "CPU(s)", "Core(s) per socket", "Thread(s) per core", "platform",
              "python", "numpy", "scipy", "scikit-sundae", "casadi", "kelvinnet", "commit"):
        if k in info:
            L.append(f"- {k}: {info[k]}")
    L += ["", "## Protocol", "",
          "- Error: `max_t |response - ref| / max_t |ref|` over the scene's output times.",
          "- Reference: exact where the scene has a closed form (M1, M2, S1); otherwise IDA at "
          f"rtol={REF_RTOL:g} on a linear-solver path other than the measured one (each scene "
          "names its references and how far apart they are). No series is ever measured against "
          "a reference it produced: the harness refuses one.",
          "- Wall time: best of 3 runs in one worker process for runs under 1 s, else one run; "
          "scene construction (sympy kernels) excluded, assembly included.",
          f"- A run past {cap:g} s is stopped and reported `> {cap:g} s`; once a setting of a series "
          "ends so, its tighter settings are not run. Explicit integrators on S1/S2 are probed for "
          "20 s and stopped when a linear projection of their (stability-bound) progress exceeds "
          f"10 x {cap:g} s; the projection is in the CSV note.",
          "- Time to an error: log-log interpolation between the two runs that bracket it "
          "(marked *interp.*), otherwise the fastest measured run below it.",
          "- Ratio = method time / IDA time at the same error (> 1: IDA faster).",
          "- `reduced/*`: scipy OdeSolver classes on the ODE in Q (linear strain: one prefactorized "
          "sparse LU solve per right-hand side; green strain: warm-started modified Newton). "
          "The implicit ones get the exact dense Jacobian of the reduced ODE (it is dense: K^-1 couples all links); "
          "they refuse to start (`failed`, the reason in the CSV note) when its storage would exceed 6 GB.",
          "- `volterra`: the extended-trapezoid hereditary integral (the paper's method), uniform dt on the "
          "mild scenes; on S1/S2 its own geometric grid restarted at each breakpoint (first step "
          f"{GRID_H0:g} s, ratio 10^(1/k) for k steps per decade).",
          "- `recursion`: Simo-Hughes/FEBio exponential recursion with modified Newton per step; outputs are "
          "inserted into its step grid (FEBio must points), so the coarsest M-scene grid is the 0.2 s output spacing.",
          f"- Methods available in this build: {', '.join(probe['methods'])}; IDA linear solvers: "
          f"{', '.join(str(x) for x in probe['ida_linsolvers'])}"
          + ("" if "volterra" in probe["methods"] else
             ". **Volterra (the paper's method) is not available in this build: not benchmarked.**"),
          ""]
    verdict: dict = {}
    for key, d in scenes.items():
        L += [f"## {key}", "", d["description"], "", f"Reference: {d['note']}."]
        if d.get("check"):
            L.append(f"Cross-check: {d['check']}.")
        L += ["", f"![{key}](wp_{key}.png)" if not d.get("png_rel") else f"![{key}]({d['png_rel']})", "",
              "| method | t(err 1e-6) | ratio | t(err 1e-8) | ratio | best error | runs |",
              "|---|---|---|---|---|---|---|"]
        ida = {eps: min((v[eps][0] for m, v in d["times"].items() if m.startswith("ida")
                         and np.isfinite(v[eps][0])), default=math.nan) for eps in TARGETS}
        for m, v in d["times"].items():
            cells = []
            for eps in TARGETS:
                t, how = v[eps]
                ratio = f"{t / ida[eps]:.3g}" if np.isfinite(t) and np.isfinite(ida[eps]) else "–"
                cells += [_fmt_t(t, how), ratio]
            L.append(f"| {m} | {' | '.join(cells)} | {v['best']:.1e} | {v['runs']} |")
        L.append("")
        d["ida_times"] = ida
    # Targets.
    L += ["## Targets", "",
          "IDA at least as fast as every peer on the 20 x 20 lattice (M2, M3) at error 1e-8, "
          "M3 to 1e-8 in under 0.2 s, at least 100x faster than every peer on the stiff scenes "
          "and than the paper's Volterra method on the mild ones, and wall time growing at most "
          "as unknowns^1.2 up to a 100 x 100 lattice solved in under 60 s and 4 GB.", ""]

    def peers_of(key):
        d = scenes.get(key)
        return {} if d is None else {m: v for m, v in d["times"].items() if not m.startswith("ida")}

    def ratio_line(key, eps, factor, only=None):
        d = scenes.get(key)
        if d is None:
            return None, f"{key}: not run"
        if only and not any(m.startswith(only) for m in peers_of(key)):
            return None, f"{key}: {only} not run (not in this build, or left out by --methods)"
        ida = d["ida_times"][eps]
        if not np.isfinite(ida):
            return False, f"{key}: IDA did not reach {eps:g}"
        worst, parts, ok = math.inf, [], True
        for m, v in peers_of(key).items():
            if only and not m.startswith(only):
                continue
            t, how = v[eps]
            if np.isfinite(t):
                worst = min(worst, t / ida)
                parts.append(f"{m} {t / ida:.3g}x")
                ok &= t / ida >= factor
            else:
                parts.append(f"{m} {how}")
        if only and not parts:
            return None, f"{key}: {only} not available"
        return ok, f"{key} (IDA {ida:.3g} s): " + ", ".join(parts)

    def add(name, items, vacuous=False, unmeasured=None):
        oks = [o for o, _ in items if o is not None]
        state = "not evaluated" if not oks else ("met" if all(oks) else "**missed**")
        if state == "met" and vacuous:
            state = "met only vacuously: no peer reached the error within the cap (see below)"
        if state == "met" and unmeasured:
            state = f"**not shown**: {unmeasured}"
        L.append(f"- {name}: {state}")
        for _, text in items:
            L.append(f"  - {text}")
        verdict[name] = state

    add("IDA at least as fast as every peer on M2 and M3 at error 1e-8",
        [ratio_line("M2", 1e-8, 1.0), ratio_line("M3", 1e-8, 1.0)])
    if any(m.startswith("casadi") for k in CASADI_SCENES for m in peers_of(k)):
        add("Against CasADi IDAS at error 1e-8 (solve time, build excluded): IDA >= 5x faster "
            "on M2 and M3, >= 20x on the 60 x 60 lattice",
            [ratio_line("M2", 1e-8, 5.0, only="casadi"), ratio_line("M3", 1e-8, 5.0, only="casadi")]
            + [ratio_line(k, 1e-8, 20.0, only="casadi") for k in LARGE_SCENES if k in scenes],
            vacuous=not any(np.isfinite(v[1e-8][0]) for k in CASADI_SCENES
                            for m, v in peers_of(k).items() if m.startswith("casadi")))
    m3 = scenes.get("M3", {}).get("ida_times", {}).get(1e-8, math.nan)
    add("M3 to error 1e-8 in under 0.2 s (IDA)",
        [(m3 < 0.2 if np.isfinite(m3) else False, f"measured {m3:.3g} s") if "M3" in scenes
         else (None, "M3: not run")])
    add("S1 and S2 at error 1e-6: IDA >= 100x faster than every peer that finishes",
        [ratio_line("S1", 1e-6, 100.0), ratio_line("S2", 1e-6, 100.0)],
        vacuous=not any(np.isfinite(v[1e-6][0]) for k in ("S1", "S2") for v in peers_of(k).values()))
    mild = [k for k in ("M1", "M2", "M3", "M4") if k in scenes]
    volterra_reached = any(np.isfinite(v[1e-8][0]) for k in mild
                           for m, v in peers_of(k).items() if m.startswith("volterra"))
    add("Mild scenes: IDA >= 100x faster than Volterra at error 1e-8",
        [ratio_line(k, 1e-8, 100.0, only="volterra") for k in mild],
        unmeasured=None if volterra_reached else
        "Volterra's dt sequence did not reach 1e-8, so no ratio at 1e-8 was measured "
        "(compare the tables at Volterra's finest error)")
    if scaling:
        pts = scaling["points"]
        last = pts[-1]
        items = [(scaling["slope"] <= 1.2, f"fitted exponent {scaling['slope']:.2f} "
                  f"(all sizes; {scaling['slope_large']:.2f} over the largest three)")]
        if last["n"] >= 100:
            items.append((last["wall"] < 60, f"100x100: {last['wall']:.1f} s"))
            items.append((last["peak_rss"] < 4e9, f"100x100 peak RSS {last['peak_rss'] / 1e9:.2f} GB"))
        else:
            items.append((False, f"largest lattice run: {last['n']}x{last['n']} "
                          f"({last['unknowns']} unknowns, {last['wall']:.1f} s); 100x100 not run"))
        add("Scaling: exponent <= 1.2, 100x100 < 60 s and < 4 GB", items)
        L += ["", "## Scaling (M2, IDA rtol=1e-6)", "", f"![scaling]({scaling.get('png_rel', 'scaling.png')})", "",
              "| lattice | unknowns | steps | wall (s, best of 3) | peak RSS (MB) | RSS growth in solve (MB) |",
              "|---|---|---|---|---|---|"]
        for p in pts:
            L.append(f"| {p['n']}x{p['n']} | {p['unknowns']} | {p['steps']} | {p['wall']:.3g} | "
                     f"{p['peak_rss'] / 1e6:.0f} | {(p['peak_rss'] - p['baseline_rss']) / 1e6:.0f} |")
        L.append(f"\nFitted wall ~ unknowns^{scaling['slope']:.2f} (least squares in log-log, all sizes).")
        cas = {p["n"]: p for p in scaling.get("casadi") or []}
        if cas:
            L += ["", "CasADi IDAS on the same scenes and rtol (fresh worker per size, solve best "
                  "of 3 under 20 s; its error at the same rtol is not IDA's: the work-precision "
                  "scenes compare at equal error):", "",
                  "| lattice | CasADi build (s) | CasADi solve (s) | steps | IDA (s) | solve ratio CasADi/IDA |",
                  "|---|---|---|---|---|---|"]
            for p in pts:
                c = cas.get(p["n"])
                if c is None:
                    L.append(f"| {p['n']}x{p['n']} | not run | not run | – | {p['wall']:.3g} | – |")
                    continue
                L.append(f"| {p['n']}x{p['n']} | {c['build']:.3g} | {c['wall']:.3g} | {c['steps']} | "
                         f"{p['wall']:.3g} | {c['wall'] / p['wall']:.3g} |")
    for extra in appendices:
        L += ["", extra.read_text().rstrip()]
    path.write_text("\n".join(L) + "\n")
    return verdict


DESCRIPTIONS = {
    "M1": "Device creep-recovery, paper spectrum (tau = 3^n, n = 1..6 s, gamma0 = 0.25), force 1 on [0, 40) s, to 80 s, 401 outputs.",
    "M2": "{n} x {n} lattice creep-recovery, linear strain, 0.02 per top node on [0, 40) s, to 80 s, 401 outputs.",
    "M3": "M2 with green strain.",
    "M4": "{n} x {n} lattice, green strain, triangle wave slope 0.01/(2 pi) per s, period 8 pi s (peak 0.01 per node), three cycles, 401 outputs.",
    "S1": "{n} x {n} lattice, linear strain, 13 relaxation times 1e-6 ... 1e6 s (one per decade, equal weights, gamma0 = 0.05), force on at 0, off at 1e7 s, to 1e8 s; outputs at 0 and 151 log-spaced times 1e-7 ... 1e8 s.",
    "S2": "S1 with green strain and a load giving a long-term link strain of about 10 %.",
    "M2_60": "M2 on a {n} x {n} lattice (only IDA's auto path and CasADi IDAS run here).",
    "M3_60": "M3 on a {n} x {n} lattice (only IDA's auto path and CasADi IDAS run here).",
}


def run_bench(out: Path, markdown: Path, quick: bool = False, scenes=SCENES, cap: float = CAP,
              scaling_sizes=None, log=print, analysis: Path | None = None,
              appendices: tuple[Path, ...] = (), methods=None) -> dict:
    """Run the benchmark and write CSV, PNGs and the markdown; return a summary dict.
    ``methods`` (names such as ``"ida"``, ``"casadi"``) keeps only those series."""
    out.mkdir(parents=True, exist_ok=True)
    info = machine_info()
    probe_wall = 1.0 if quick else 20.0
    if quick:
        cap = min(cap, 10.0)
    worker = Worker(quick)
    all_rows: list[Row] = []
    summary: dict = {}
    try:
        probe = worker.call({"kind": "probe"}, timeout=300)["value"]
        log(f"methods: {probe['methods']}; IDA linsolvers: {probe['ida_linsolvers']}; "
            f"casadi: {probe['casadi'] or 'not installed'}")
        for key in scenes:
            log(f"scene {key}")
            refs, note, t_end = scene_references(worker, key, quick, probe, log)
            check = richardson_check(worker, key, refs[0], quick) if key == "M3" else ""
            rows = []
            parent = INHERIT.get(key)
            capped_before = summary.get(parent, {}).get("capped_first", set())
            for s in plan(key, quick, probe):
                if methods is not None and s.method not in methods:
                    continue
                name = f"{s.method}/{s.variant}"
                if name in capped_before and not name.startswith("ida"):
                    rows += [Row(key, s.method, s.variant, s.knob, v, status=f"> {cap:g} s",
                                 note=f"not run: its loosest setting exceeded the cap on {parent} "
                                      "(same lattice; green strain or a longer load is no cheaper)")
                             for v in s.values]
                    continue
                ref = reference_for(refs, name)
                if ref is None:
                    rows += [Row(key, s.method, s.variant, s.knob, v, status="not run",
                                 note="no reference independent of this series")
                             for v in s.values]
                    continue
                rows += run_series(worker, key, s, ref, t_end, cap, probe_wall, log)
            all_rows += rows
            plot_scene(key, rows, out / f"wp_{key}.png", "exact" if refs[0].source == "exact"
                       else f"IDA on another linear-solver path, rtol={REF_RTOL:g}")
            times = {}
            for name in dict.fromkeys(f"{r.method}/{r.variant}" for r in rows):
                rs = [r for r in rows if f"{r.method}/{r.variant}" == name]
                oks = [r.error for r in rs if r.status == "ok"]
                times[name] = {eps: time_to(rs, eps) for eps in TARGETS}
                times[name]["best"] = min(oks) if oks else math.nan
                times[name]["runs"] = f"{len(oks)}/{len(rs)} ok"
                if name.startswith("casadi"):  # the same runs, its build time included
                    built = [Row(**{**r.__dict__, "wall_time": r.wall_time + r.build_time})
                             for r in rs]
                    times[name + " + build"] = {**{eps: time_to(built, eps) for eps in TARGETS},
                                                "best": times[name]["best"],
                                                "runs": times[name]["runs"]}
            n = _lattice_size(quick, key)
            summary[key] = {"times": times, "note": note, "check": check,
                            "png_rel": os.path.relpath(out / f"wp_{key}.png", markdown.parent),
                            "description": DESCRIPTIONS[key].format(n=n),
                            "capped_first": {f"{r.method}/{r.variant}" for r in rows
                                             if r.status.startswith(">") and
                                             r.knob_value == plan_first(rows, r)}}
        with open(out / "bench.csv", "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=CSV_COLUMNS)
            w.writeheader()
            for r in all_rows:
                w.writerow(r.as_dict())
    finally:
        worker.close()
    scaling = None
    sizes = scaling_sizes if scaling_sizes is not None else ([3, 5] if quick else [10, 20, 40, 70, 100])
    if sizes:
        with_casadi = bool(probe.get("casadi")) and (methods is None or "casadi" in methods)
        scaling = run_scaling(sizes, quick, out, cap_total=600.0, log=log, casadi=with_casadi)
    for d in summary.values():
        d.pop("capped_first", None)
    if scaling:
        scaling["png_rel"] = os.path.relpath(out / "scaling.png", markdown.parent)
    verdict = write_markdown(markdown, info, summary, scaling, probe, quick, cap, analysis,
                             appendices)
    return {"scenes": summary, "scaling": scaling, "verdict": verdict, "rows": len(all_rows)}


def plan_first(rows: list[Row], r: Row) -> float:
    """The loosest knob value of ``r``'s series."""
    return next(x.knob_value for x in rows if x.method == r.method and x.variant == r.variant)


def _scaling_points(kind: str, sizes, quick: bool, cap_total: float, log) -> list[dict]:
    """One scaling measurement per size, each in a fresh worker (peak RSS per size),
    until one fails or the time budget is spent."""
    points = []
    t_start = time.perf_counter()
    for n in sizes:
        left = cap_total - (time.perf_counter() - t_start)
        if left <= 0:
            log(f"{kind} {n}x{n}: time budget spent, not run")
            break
        w = Worker(quick)
        try:
            ans = w.call({"kind": kind, "n": n, "rtol": 1e-6}, timeout=min(CAP * 2, left) + 120)
        finally:
            w.close()
        if ans is None or not ans["ok"]:
            log(f"{kind} {n}x{n}: {'timeout' if ans is None else ans['error']}")
            break
        p = ans["value"]
        log(f"{kind} {n}x{n}: {p['unknowns']} unknowns, {p['wall']:.2f} s"
            + (f" (build {p['build']:.2f} s)" if "build" in p else "")
            + f", peak {p['peak_rss'] / 1e6:.0f} MB")
        points.append(p)
    return points


def run_scaling(sizes, quick: bool, out: Path, cap_total: float, log, casadi: bool = False) -> dict:
    """M2 at rtol=1e-6 on n x n lattices, IDA and (``casadi``) CasADi IDAS."""
    points = _scaling_points("scaling", sizes, quick, cap_total, log)
    if len(points) < 2:
        return None
    cas = _scaling_points("casadi_scaling", sizes, quick, cap_total, log) if casadi else []
    x = np.log([p["unknowns"] for p in points])
    y = np.log([p["wall"] for p in points])
    slope = float(np.polyfit(x, y, 1)[0])
    slope_large = float(np.polyfit(x[-3:], y[-3:], 1)[0]) if len(points) >= 3 else slope
    with open(out / "scaling.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["method", "n", "unknowns", "steps", "wall", "build",
                                          "peak_rss", "baseline_rss"])
        w.writeheader()
        for method, pts in (("ida", points), ("casadi", cas)):
            for p in pts:
                w.writerow({"method": method, "build": "", **p})
    plot_scaling(points, out / "scaling.png", slope, cas)
    return {"points": points, "slope": slope, "slope_large": slope_large, "casadi": cas}


def bench_main(argv: list[str] | None = None) -> int:
    """Entry point for ``python -m benchmarks`` and the ``kelvinnet bench`` command."""
    p = argparse.ArgumentParser(prog="kelvinnet bench", description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="small lattices and short sweeps (for tests)")
    p.add_argument("--out", default="benchmarks/results",
                   help="directory for every output: CSV, PNG and the report")
    p.add_argument("--markdown", default=None,
                   help="path of the report (default: OUT/BENCHMARKS.md); the run of record "
                        "writes the checkout's BENCHMARKS.md with --markdown BENCHMARKS.md")
    p.add_argument("--scenes", default=",".join(SCENES),
                   help="comma-separated subset of " + ",".join(ALL_SCENES)
                        + f" (default {','.join(SCENES)})")
    p.add_argument("--methods", default=None,
                   help="comma-separated methods to run (ida, recursion, volterra, reduced, "
                        "casadi); default: all available")
    p.add_argument("--no-scaling", action="store_true", help="skip the lattice-size scaling study")
    p.add_argument("--append", action="append", default=[], metavar="FILE",
                   help="markdown appended to the report, e.g. compare.md from "
                        "python -m benchmarks.compare (repeatable)")
    p.add_argument("--analysis", default=None,
                   help="hand-written reading of the numbers, copied to the top of the report "
                        "(default: benchmarks/analysis.md for a full run, none for --quick)")
    try:
        args = p.parse_args(argv)
    except SystemExit as exc:
        return int(exc.code or 0)
    scenes = [s.strip() for s in args.scenes.split(",") if s.strip()]
    bad = [s for s in scenes if s not in ALL_SCENES]
    methods = None
    if args.methods is not None:
        methods = {m.strip() for m in args.methods.split(",") if m.strip()}
        unknown = sorted(methods - set(METHOD_NAMES))
        if unknown or not methods:
            print(f"kelvinnet bench: error: --methods: unknown method(s) {unknown}; choose from "
                  f"{','.join(METHOD_NAMES)}", file=sys.stderr)
            return 2
    missing = [a for a in args.append if not Path(a).is_file()]
    if missing:
        print(f"kelvinnet bench: error: --append: no such file {missing[0]}", file=sys.stderr)
        return 2
    if bad or not scenes:
        print(f"kelvinnet bench: error: unknown scene(s) {bad}; choose from {','.join(ALL_SCENES)}",
              file=sys.stderr)
        return 2
    out = Path(args.out)
    markdown = Path(args.markdown) if args.markdown else out / "BENCHMARKS.md"
    if args.analysis:
        analysis = Path(args.analysis)
    else:  # the reading of the run of record does not belong atop a quick run's report
        analysis = None if args.quick else Path(__file__).resolve().parent / "analysis.md"
    t0 = time.perf_counter()
    res = run_bench(out, markdown, quick=args.quick, scenes=scenes,
                    scaling_sizes=[] if args.no_scaling else None,
                    log=lambda m: print(m, flush=True), analysis=analysis,
                    appendices=tuple(Path(a) for a in args.append), methods=methods)
    print(f"wrote {out / 'bench.csv'} and {markdown} ({res['rows']} runs, "
          f"{time.perf_counter() - t0:.0f} s)")
    for k, v in res["verdict"].items():
        print(f"  {v}: {k}")
    return 0


if __name__ == "__main__":
    # As a script, run the importable module's entry point, so that the worker processes
    # find their target as benchmarks.harness._worker.
    from benchmarks.harness import bench_main as _main
    sys.exit(_main())
