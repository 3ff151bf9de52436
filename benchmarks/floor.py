"""Time per IDA step on the paper's 20 x 20 scenes against the floor of its own pieces.

``python -m benchmarks.floor [--repeats 7] [--rounds 1] [--rtols 1e-6,1e-8] [--size 20]
[--markdown PATH] [--trees TREE_A,TREE_B]``

In one process, on M2 (``--size`` x ``--size`` lattice, linear strain, paper spectrum,
``OnOff(0.02, 0, 40)``, ``t_end`` 80, 401 outputs) and M3 (the same, Green strain):

- **Time per step**: the wall time of one ``kn.solve`` call on its default path (the
  embedded driver) over ``stats.steps``, the median over ``--repeats`` solves after one
  warm-up solve (compilation excluded); the process's CPU time per step beside it, and
  the part of it spent in the compiled loop (``EmbeddedIDA.run_piece``: IDA's steps and
  the outputs; the rest is the solve's Python set-up, restarts and fields).
- **The floor**: the compiled pieces the driver calls, each timed alone in a tight
  compiled loop (the median over batches): the residual callback; the linear solver's
  solve (affine links: the matrix-embedded ``solve``, i.e. the block elimination
  around LAPACK's banded ``dpbtrs``; Green strain: the preconditioner solve ``psolve``,
  and its setup ``psetup``); and one operation on state-sized vectors (SUNDIALS'
  ``N_VLinearSum`` on the driver's serial vectors, with a compiled ``z = a x + b y``
  over numpy arrays of ``n_y`` beside it), and IDA's weighted RMS norm and a linear
  combination of six vectors (the predictor's and the interpolation's at order 5), the
  driver's own where it installs them.  They are called with a state the driver
  reached (its first piece integrated to ``t = 20``), through the same addresses
  SUNDIALS calls.

The floor is combined two ways: as the target states it (two solves, 30 vector
operations and three residuals per step), and with the per-step counts of the timed
solve (``stats``: residuals, including the difference-quotient products of GMRES, and
linear solves per step; Green strain also its setups per step: the GMRES
preconditioner's, or the direct solve's with its refreshes), still with 30 vector
operations.  The ratio step / floor is what the target bounds.  A second table takes
the minima instead of the medians (the fastest solve, each piece's fastest batch): on
a machine that other jobs load, the least disturbed reading of both.

It imports whichever ``kelvinnet`` the interpreter finds (``PYTHONPATH=TREE/src`` for
another tree) and prints where from.  Run it alone, with ``nice``; the numbers are only
comparable within one run.

``--trees TREE_A,TREE_B`` compares two source trees (each with ``src/kelvinnet``) in one
run: each round measures every scene once in a fresh process per tree (this file, with
``PYTHONPATH=TREE/src``), the trees alternating A, B, A, B, ..., so that a change of
the machine's load meets both alike; the tables are each tree's over all its rounds
(merged as ``--rounds`` merges them), with the ratios step / floor side by side.
"""

from __future__ import annotations

import argparse
import ctypes as C
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numba
import numpy as np
from numba import types
from numba.extending import intrinsic

from benchmarks import cli

__all__ = ["SCENES", "build", "FloorPieces", "measure_steps", "floors", "compare_trees",
           "main"]

SCENES = (("M2", "linear"), ("M3", "green"))
T_END, N_OUT = 80.0, 401
ISSUE_COUNTS = {"solves": 2.0, "vector_ops": 30.0, "residuals": 3.0}
LINCOMB_VECTORS = 6  # IDA's predictor and interpolation at order 5
STATE_TIME = 20.0  # where the pieces are timed: inside the first piece (the load on)


def build(strain: str, size: int = 20):
    """The harness's M2 (``strain="linear"``) or M3 (``"green"``) on a ``size`` lattice."""
    import kelvinnet as kn

    return kn.Scene(kn.lattice(size, size), kn.Prony.paper(), kn.OnOff(0.02, 0.0, 40.0),
                    strain=strain, t_end=T_END)


# -- calling C function pointers from a compiled loop -----------------------------------
def _codegen(sig, void=False):
    from kelvinnet.solvers.sundials.callbacks import _indirect
    return _indirect(sig, void)


@intrinsic
def _call_res(typingctx, fn, t, yy, yp, rr, ud):
    """``int res(double t, N_Vector yy, N_Vector yp, N_Vector rr, void* ud)``."""
    sig = types.int32(types.int64, types.float64, *([types.int64] * 4))
    return sig, _codegen(sig)


@intrinsic
def _call_solve(typingctx, fn, ls, A, x, b, tol):
    """``int solve(SUNLinearSolver ls, SUNMatrix A, N_Vector x, N_Vector b, double tol)``."""
    sig = types.int32(types.int64, types.int64, types.int64, types.int64, types.int64,
                      types.float64)
    return sig, _codegen(sig)


@intrinsic
def _call_psolve(typingctx, fn, t, yy, yp, rr, r, z, cj, delta, ud):
    """``int psolve(t, yy, yp, rr, r, z, double cj, double delta, void* ud)``."""
    sig = types.int32(types.int64, types.float64, *([types.int64] * 5), types.float64,
                      types.float64, types.int64)
    return sig, _codegen(sig)


@intrinsic
def _call_psetup(typingctx, fn, t, yy, yp, rr, cj, ud):
    """``int psetup(double t, yy, yp, rr, double cj, void* ud)``."""
    sig = types.int32(types.int64, types.float64, *([types.int64] * 3), types.float64,
                      types.int64)
    return sig, _codegen(sig)


@intrinsic
def _call_jacsetup(typingctx, fn, t, cj, yy, yp, rr, J, ud, t1, t2, t3):
    """``int IDALsJacFn(double t, double cj, yy, yp, rr, SUNMatrix J, void* ud, x 3)``,
    the direct solve's setup."""
    sig = types.int32(types.int64, types.float64, types.float64, *([types.int64] * 8))
    return sig, _codegen(sig)


@intrinsic
def _call_linsum(typingctx, fn, a, x, b, y, z):
    """``void N_VLinearSum(double a, N_Vector x, double b, N_Vector y, N_Vector z)``."""
    sig = types.none(types.int64, types.float64, types.int64, types.float64, types.int64,
                     types.int64)
    return sig, _codegen(sig, void=True)


@intrinsic
def _call_norm(typingctx, fn, x, w):
    """``double N_VWrmsNorm(N_Vector x, N_Vector w)``."""
    sig = types.float64(types.int64, types.int64, types.int64)
    return sig, _codegen(sig)


@intrinsic
def _call_lincomb(typingctx, fn, nvec, c, X, z):
    """``int N_VLinearCombination(int nvec, double* c, N_Vector* X, N_Vector z)``."""
    sig = types.int32(types.int64, types.int32, types.int64, types.int64, types.int64)
    return sig, _codegen(sig)


# Each loop calls its piece ``reps`` times; the pointers are opaque, so nothing is hoisted.
@numba.njit
def _loop_res(reps, fn, t, yy, yp, rr, ud):
    s = 0
    for _ in range(reps):
        s += _call_res(fn, t, yy, yp, rr, ud)
    return s


@numba.njit
def _loop_solve(reps, fn, ls, x, b):
    s = 0
    for _ in range(reps):
        s += _call_solve(fn, ls, 0, x, b, 0.0)
    return s


@numba.njit
def _loop_psolve(reps, fn, t, yy, yp, rr, r, z, cj, ud):
    s = 0
    for _ in range(reps):
        s += _call_psolve(fn, t, yy, yp, rr, r, z, cj, 0.0, ud)
    return s


@numba.njit
def _loop_psetup(reps, fn, t, yy, yp, rr, cj, ud):
    s = 0
    for _ in range(reps):
        s += _call_psetup(fn, t, yy, yp, rr, cj, ud)
    return s


@numba.njit
def _loop_jacsetup(reps, fn, t, cj, yy, yp, rr, ud):
    s = 0
    for _ in range(reps):
        s += _call_jacsetup(fn, t, cj, yy, yp, rr, 0, ud, yy, yy, yy)
    return s


@numba.njit
def _loop_linsum(reps, fn, x, y, z):
    for _ in range(reps):
        _call_linsum(fn, 1.0, x, -0.5, y, z)
    return 0


@numba.njit
def _loop_norm(reps, fn, x, w):
    s = 0.0
    for _ in range(reps):
        s += _call_norm(fn, x, w)
    return s


@numba.njit
def _loop_lincomb(reps, fn, nvec, c, X, z):
    s = 0
    for _ in range(reps):
        s += _call_lincomb(fn, np.int32(nvec), c, X, z)
    return s


@numba.njit
def _loop_numpy_linsum(reps, x, y, z):
    for _ in range(reps):
        for i in range(z.shape[0]):
            z[i] = x[i] - 0.5 * y[i]
    return 0


def _per_call(run, batch_seconds: float = 0.02,
              batches: int = 15) -> tuple[float, float, float, float]:
    """Wall and CPU seconds per call of ``run(reps)``: the median over ``batches``
    batches of about ``batch_seconds`` (``run(1)`` first, untimed, compiles and warms),
    then the minimum over them (wall, CPU)."""
    run(1)
    t0 = time.perf_counter()
    run(10)
    reps = max(10, int(batch_seconds / max((time.perf_counter() - t0) / 10, 1e-9)))
    walls, cpus = [], []
    for _ in range(batches):
        t0, c0 = time.perf_counter(), time.process_time()
        run(reps)
        walls.append((time.perf_counter() - t0) / reps)
        cpus.append((time.process_time() - c0) / reps)
    return statistics.median(walls), statistics.median(cpus), min(walls), min(cpus)


@dataclass
class FloorPieces:
    """The embedded driver of one scene, integrated to :data:`STATE_TIME`, and callers of
    its compiled pieces; :meth:`close` frees the SUNDIALS objects."""

    scene: object
    rtol: float = 1e-8
    affine: bool = field(init=False)

    def __post_init__(self) -> None:
        from kelvinnet.assembly import Assembly
        from kelvinnet.solvers import ida as ida_mod
        from kelvinnet.solvers.common import scene_pieces
        from kelvinnet.solvers.newton import NewtonCounts
        from kelvinnet.solvers.schur import SchurPreconditioner
        from kelvinnet.solvers.sundials import callbacks as cb
        from kelvinnet.solvers.sundials.embedded import EmbeddedIDA

        asm = self.asm = Assembly(self.scene)
        pre = SchurPreconditioner(asm)
        atol = ida_mod._atol_vector(asm, self.rtol, None)
        self.ida = drv = EmbeddedIDA(asm, pre, self.rtol, atol)
        self.affine = drv.affine
        piece = scene_pieces(self.scene)[0]
        x, y0, yp0, h0 = ida_mod._restart(asm, np.zeros(asm.n_free), asm.q_zeros(), piece,
                                          self.rtol, atol, NewtonCounts())
        affine = piece.affine
        drv.run_piece(y0, yp0, h0, np.array([STATE_TIME]), affine[0], affine[1], None,
                      np.empty(0, dtype=np.int64), max_steps=100000)
        lib, ny = drv.lib, asm.n_y
        self.ny = ny
        self._vecs = [lib.nvec.N_VNew_Serial(ny, drv.ctx) for _ in range(4)]
        for v in self._vecs:
            lib.nvec.N_VEnableFusedOps_Serial(v, 1)
        self.rr, self.b, self.x, self.z = self._vecs
        rng = np.random.default_rng(0)
        for v in self._vecs:
            drv._view(v)[:] = rng.standard_normal(ny) * 1e-3
        self.ud = int(drv.P.ctypes.data)
        self.yy, self.yp = int(drv.yy), int(drv.yp)
        self.residual = int(drv._residual_address)
        self.linsum = lib.address(lib.core, "N_VLinearSum")
        self.norm = lib.address(lib.core, "N_VWrmsNorm")
        self.lincomb = lib.address(lib.core, "N_VLinearCombination")
        # the predictor's and the interpolation's combination at order 5: six vectors
        self._comb = [lib.nvec.N_VNew_Serial(ny, drv.ctx) for _ in range(LINCOMB_VECTORS)]
        for v in self._comb:
            lib.nvec.N_VEnableFusedOps_Serial(v, 1)
            drv._view(v)[:] = rng.standard_normal(ny)
        ops = getattr(drv, "vector_ops", "sundials")  # the driver's own combination, if any
        if ops != "sundials":
            lib.replace_vector_op(self.z, "N_VLinearCombination_Serial",
                                  cb.combination_for(lib.index_t).address)
        if ops.endswith("+norm"):
            lib.replace_vector_op(self.x, "N_VWrmsNorm_Serial", cb.norm_for(lib.index_t).address)
        self.vector_ops = ops
        self._comb_ptrs = np.array([int(v) for v in self._comb], dtype=np.int64)
        self._comb_c = np.linspace(1.0, 0.1, LINCOMB_VECTORS)
        cj = C.c_double()
        lib.ida.IDAGetCurrentCj(drv.mem, C.byref(cj))
        self.cj = cj.value
        #: the driver's linear solve: "exact" (affine), "direct"/"lagged" (a direct solve
        #: through IDA's Jacobian callback), or "gmres" (its preconditioner's callbacks)
        self.mode = drv.linear_solver
        if self.mode == "exact":
            self.solve_fn = int(drv.compiled["solve"].address)
            self.ls = int(drv.ls)
        elif self.mode in ("direct", "lagged"):
            self.solve_fn = int(drv.compiled["solve"].address)
            self.ls = int(drv.ls)
            self.jac_fn = int(drv.P[cb._FN_JAC])
        else:
            self.psetup_fn, self.psolve_fn = (int(a) for a in drv._precond)
        self._np = [rng.standard_normal(ny) for _ in range(3)]

    # each takes a repetition count and runs the piece that many times
    def run_residual(self, reps: int) -> None:
        _loop_res(reps, self.residual, STATE_TIME, self.yy, self.yp, self.rr, self.ud)

    def run_solve(self, reps: int) -> None:
        if self.mode == "exact":
            flag = _loop_solve(reps, self.solve_fn, self.ls, self.x, self.b)
        elif self.mode in ("direct", "lagged"):
            from kelvinnet.solvers.sundials import callbacks as cb

            # the same right-hand side at the same time would look like a Newton
            # iteration that does not contract, and refactorize every call: a solve
            # alone is timed, without its refresh (counted in the stats apart)
            P, jac = self.ida.P, self.ida.P[cb._FN_JAC]
            P[cb._FN_JAC] = 0
            try:
                flag = _loop_solve(reps, self.solve_fn, self.ls, self.x, self.b)
            finally:
                P[cb._FN_JAC] = jac
        else:
            flag = _loop_psolve(reps, self.psolve_fn, STATE_TIME, self.yy, self.yp, self.rr,
                                self.b, self.x, self.cj, self.ud)
        if flag != 0:
            raise RuntimeError(f"the linear solve returned {flag}")

    def run_setup(self, reps: int) -> None:
        if self.affine:
            return
        if self.mode in ("direct", "lagged"):
            flag = _loop_jacsetup(reps, self.jac_fn, STATE_TIME, self.cj, self.yy, self.yp,
                                  self.rr, self.ud)
            if flag != 0:
                raise RuntimeError(f"the setup returned {flag}")
            return
        flag = _loop_psetup(reps, self.psetup_fn, STATE_TIME, self.yy, self.yp, self.rr,
                            self.cj, self.ud)
        if flag != 0:
            raise RuntimeError(f"the setup returned {flag}")

    def run_vector_op(self, reps: int) -> None:
        _loop_linsum(reps, self.linsum, self.x, self.b, self.z)

    def run_norm(self, reps: int) -> None:
        _loop_norm(reps, self.norm, self.x, self.b)

    def run_combination(self, reps: int) -> None:
        _loop_lincomb(reps, self.lincomb, LINCOMB_VECTORS, self._comb_c.ctypes.data,
                      self._comb_ptrs.ctypes.data, self.z)

    def run_numpy_vector_op(self, reps: int) -> None:
        _loop_numpy_linsum(reps, *self._np)

    def time_pieces(self) -> dict[str, tuple[float, float, float, float]]:
        """Wall and CPU seconds per call of each piece: medians, then minima."""
        out = {"residual": _per_call(self.run_residual), "solve": _per_call(self.run_solve),
               "vector_op": _per_call(self.run_vector_op),
               "numpy_vector_op": _per_call(self.run_numpy_vector_op),
               "norm": _per_call(self.run_norm), "combination": _per_call(self.run_combination)}
        out["setup"] = (0.0,) * 4 if self.affine else _per_call(self.run_setup, batches=7)
        return out

    def close(self) -> None:
        lib = self.ida.lib
        for v in self._vecs + self._comb:
            lib.core.N_VDestroy(v)
        self._vecs = self._comb = []
        self.ida.close()


def measure_steps(scene, rtol: float, repeats: int) -> dict:
    """Wall and CPU time per step of ``kn.solve`` on its default path (medians over
    ``repeats`` solves after one warm-up, and minima: keys ending ``_min``) and the
    per-step counts of its stats."""
    import kelvinnet as kn

    from kelvinnet.solvers.sundials import embedded

    t_eval = np.linspace(0.0, T_END, N_OUT)
    sol = kn.solve(scene, rtol=rtol, t_eval=t_eval)
    st = sol.stats
    walls, cpus, loops = [], [], []
    inside = [0.0, 0.0]
    real = embedded.EmbeddedIDA.run_piece

    def timed(self, *args, **kwargs):  # the compiled loop: IDA's steps and the outputs
        t0, c0 = time.perf_counter(), time.process_time()
        try:
            return real(self, *args, **kwargs)
        finally:
            inside[0] += time.perf_counter() - t0
            inside[1] += time.process_time() - c0

    embedded.EmbeddedIDA.run_piece = timed
    try:
        for _ in range(repeats):
            inside[:] = [0.0, 0.0]
            t0, c0 = time.perf_counter(), time.process_time()
            again = kn.solve(scene, rtol=rtol, t_eval=t_eval)
            walls.append(time.perf_counter() - t0)
            cpus.append(time.process_time() - c0)
            loops.append(tuple(inside))
            if again.stats.steps != st.steps:
                raise RuntimeError("a repeated solve took other steps")
    finally:
        embedded.EmbeddedIDA.run_piece = real
    ex, steps = st.extra, st.steps
    newton = ex.get("newton_iterations", 0)
    lin = ex.get("linear_iterations", 0)
    # the GMRES preconditioner's setups, or the direct solve's (its refreshes included)
    setups = max(ex.get("preconditioner_setups", 0), ex.get("linear_setups", 0))
    gmres = lin > 0 or ex.get("preconditioner_setups", 0) > 0
    return {"path": ex.get("linsolver"), "linear_solver": ex.get("embedded_linear_solver"),
            "steps": steps, "wall": statistics.median(walls) / steps,
            "cpu": statistics.median(cpus) / steps,
            "loop_wall": statistics.median(w for w, _ in loops) / steps,
            "loop_cpu": statistics.median(c for _, c in loops) / steps,
            "wall_min": min(walls) / steps, "cpu_min": min(cpus) / steps,
            "loop_wall_min": min(w for w, _ in loops) / steps,
            "loop_cpu_min": min(c for _, c in loops) / steps,
            "residuals": (st.residual_evals + ex.get("product_residual_evals", 0)) / steps,
            # matrix-embedded or direct: one solve per Newton iteration; left-preconditioned
            # GMRES: one preconditioner solve per Newton iteration and one per GMRES iteration
            "solves": (newton + lin if gmres else newton) / steps,
            "setups": setups / steps, "response": sol.response}


def floors(pieces: dict, counts: dict, k: int = 0) -> dict[str, float]:
    """The floor per step, as the target states it and with the measured counts, from
    the pieces' wall (``k = 0``) or CPU (``k = 1``) times, or their minima (``k = 2``,
    ``3``)."""
    p = {name: t[k] for name, t in pieces.items()}
    vec = ISSUE_COUNTS["vector_ops"] * p["vector_op"]
    issue = ISSUE_COUNTS["solves"] * p["solve"] + vec + ISSUE_COUNTS["residuals"] * p["residual"]
    measured = (counts["solves"] * p["solve"] + vec + counts["residuals"] * p["residual"]
                + counts["setups"] * p["setup"])
    return {"issue": issue, "measured": measured}


def _commit() -> str:
    import kelvinnet as kn

    here = Path(kn.__file__).resolve().parent
    try:
        out = subprocess.run(["git", "-C", str(here), "rev-parse", "--short", "HEAD"],
                             capture_output=True, text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(here), "status", "--porcelain", "."],
                               capture_output=True, text=True, check=True).stdout.strip()
        return out + ("+dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def _merge_pieces(rounds: list[dict]) -> dict:
    """Per piece: the median of the rounds' medians and the minimum of their minima."""
    return {name: (statistics.median(r[name][0] for r in rounds),
                   statistics.median(r[name][1] for r in rounds),
                   min(r[name][2] for r in rounds), min(r[name][3] for r in rounds))
            for name in rounds[0]}


def _merge_counts(rounds: list[dict]) -> dict:
    """The rounds' step timings: medians of their medians, minima of their minima (the
    counts are the same in every round: the solves take the same steps)."""
    out = dict(rounds[0])
    for key in ("wall", "cpu", "loop_wall", "loop_cpu"):
        out[key] = statistics.median(r[key] for r in rounds)
        out[key + "_min"] = min(r[key + "_min"] for r in rounds)
    if any(r["steps"] != out["steps"] for r in rounds):
        raise RuntimeError("the rounds' solves took other steps")
    return out


def run(rtols, repeats: int, size: int, rounds: int = 1) -> list[dict]:
    """Per scene, ``rounds`` times in turn: the pieces, then the steps at every rtol, so
    that a change of the machine's load meets both alike."""
    rows = []
    for name, strain in SCENES:
        scene = build(strain, size)
        fp = FloorPieces(scene)
        timed, counted = [], {rtol: [] for rtol in rtols}
        try:
            for _ in range(rounds):
                timed.append(fp.time_pieces())
                for rtol in rtols:
                    counted[rtol].append(measure_steps(scene, rtol, repeats))
        finally:
            fp.close()
        pieces = _merge_pieces(timed)
        for rtol in rtols:
            counts = _merge_counts(counted[rtol])
            fl = tuple(floors(pieces, counts, k) for k in range(4))
            rows.append(dict(scene=name, strain=strain, rtol=rtol, ny=fp.ny, pieces=pieces,
                             counts=counts, floor=fl))
    return rows


def report(rows: list[dict], repeats: int, size: int, rounds: int = 1) -> str:
    import os

    import kelvinnet as kn

    pair = lambda t: f"{_us(t[0])} / {_us(t[1])}"
    lines = [f"- kelvinnet from `{Path(kn.__file__).resolve().parent}` (commit {_commit()}); "
             f"{platform.machine()}, python {platform.python_version()}; load average "
             f"{', '.join(f'{x:.2f}' for x in os.getloadavg())} at the end; {size} x {size} "
             f"lattice, {N_OUT} outputs; step times: median of {repeats} solves"
             + (f", pieces and steps in turn {rounds} times (medians of the rounds' medians)"
                if rounds > 1 else "") + "; every cell wall / CPU time",
             "",
             "Pieces (microseconds per call, median over batches in a compiled loop; the "
             "vector op is SUNDIALS' N_VLinearSum on n_y, the numpy column a compiled "
             "z = x - 0.5 y on n_y):",
             "",
             "| scene | n_y | residual | solve | setup | vector op | (numpy loop) | WRMS norm | "
             f"combination of {LINCOMB_VECTORS} |",
             "|---|---|---|---|---|---|---|---|---|"]
    seen = set()
    for r in rows:
        if r["scene"] in seen:
            continue
        seen.add(r["scene"])
        p = r["pieces"]
        lines.append(f"| {r['scene']} | {r['ny']} | {pair(p['residual'])} | {pair(p['solve'])} | "
                     f"{pair(p['setup']) if p['setup'][0] else '-'} | {pair(p['vector_op'])} | "
                     f"{pair(p['numpy_vector_op'])} | {pair(p['norm'])} | "
                     f"{pair(p['combination'])} |")
    lines += ["",
              "Per step (microseconds; floor as the target states it: 2 solves + 30 vector "
              "ops + 3 residuals; with the measured counts: residuals/step x residual + "
              "solves/step x solve + setups/step x setup + 30 vector ops):",
              "",
              "| scene | rtol | path | steps | time / step | of it in the compiled loop | "
              "residuals, solves, setups per step | floor (target) | ratio | floor (counts) "
              "| ratio | compiled loop / floor (counts) |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        c, (fw, fc, _, _) = r["counts"], r["floor"]
        times, floors = _against_floor(c, fw, fc, "")
        lines.append(f"| {r['scene']} | {r['rtol']:g} | {_path(c)} | {c['steps']} | {times} | "
                     f"{c['residuals']:.2f}, {c['solves']:.2f}, {c['setups']:.2f} | {floors}")
    lines += ["",
              "Best (the least disturbed reading on a loaded machine): the minimum time per "
              f"step over the {repeats * rounds} solves against the floor from each piece's minimum "
              "over its batches (microseconds, wall / CPU):",
              "",
              "| scene | rtol | path | time / step | of it in the compiled loop | floor (target) "
              "| ratio | floor (counts) | ratio | compiled loop / floor (counts) |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        c, (_, _, fw, fc) = r["counts"], r["floor"]
        times, floors = _against_floor(c, fw, fc, "_min")
        lines.append(f"| {r['scene']} | {r['rtol']:g} | {_path(c)} | {times} | {floors}")
    return "\n".join(lines)


def _us(seconds: float) -> str:
    return f"{1e6 * seconds:.1f}"


def _against_floor(c: dict, fw: dict, fc: dict, which: str) -> tuple[str, str]:
    """A step row's cells (wall / CPU) for the step times ``which`` (``""`` the medians,
    ``"_min"`` the minima) against the floors ``fw`` and ``fc``: the time per step and
    its share in the compiled loop; the floor as the target states it, the ratio, the
    floor from the counts, the ratio and the compiled loop's ratio."""
    wall, cpu = c["wall" + which], c["cpu" + which]
    lwall, lcpu = c["loop_wall" + which], c["loop_cpu" + which]
    times = f"{_us(wall)} / {_us(cpu)} | {_us(lwall)} / {_us(lcpu)}"
    floors = (f"{_us(fw['issue'])} / {_us(fc['issue'])} | {wall / fw['issue']:.2f} / "
              f"{cpu / fc['issue']:.2f} | {_us(fw['measured'])} / {_us(fc['measured'])} | "
              f"{wall / fw['measured']:.2f} / {cpu / fc['measured']:.2f} | "
              f"{lwall / fw['measured']:.2f} / {lcpu / fc['measured']:.2f} |")
    return times, floors


def _path(c: dict) -> str:
    return c["path"] + (f" ({c['linear_solver']})" if c.get("linear_solver") else "")


def _rows_json(rows: list[dict]) -> list[dict]:
    """``run``'s rows without the responses, for a parent process (:func:`compare_trees`)."""
    out = []
    for r in rows:
        counts = {k: v for k, v in r["counts"].items() if k != "response"}
        out.append(dict(r, counts=counts, pieces={k: list(v) for k, v in r["pieces"].items()},
                        floor=list(r["floor"])))
    return out


def compare_trees(trees: list[str], rtols, repeats: int, size: int, rounds: int) -> str:
    """Each tree's pieces and steps, measured in fresh processes alternating between the
    trees for ``rounds`` rounds; markdown: per tree the best and median ratios step /
    floor (the target's), and the steps."""
    runs = {tree: [] for tree in trees}
    loads = []
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(rounds):
            for i, tree in enumerate(trees):
                src = Path(tree).resolve() / "src"
                if not (src / "kelvinnet").is_dir():
                    raise SystemExit(f"--trees: {tree} has no src/kelvinnet")
                out = Path(tmp) / f"{i}-{k}.json"
                # the tree's kelvinnet first; this checkout's benchmarks package after it
                env = dict(os.environ, PYTHONPATH=os.pathsep.join(
                    [str(src), str(Path(__file__).resolve().parent.parent)]))
                subprocess.run([sys.executable, "-m", "benchmarks.floor", "--child-json",
                                str(out), "--repeats", str(repeats), "--size", str(size),
                                "--rtols", ",".join(f"{r:g}" for r in rtols)],
                               env=env, check=True)
                child = json.loads(out.read_text(encoding="utf-8"))
                if Path(child["kelvinnet"]).resolve() != (src / "kelvinnet").resolve():
                    raise SystemExit(f"--trees: the child imported {child['kelvinnet']}, "
                                     f"not {src / 'kelvinnet'}")
                runs[tree].append(child)
                loads.append(os.getloadavg()[0])
    merged = {}
    for tree, children in runs.items():
        for j, row in enumerate(children[0]["rows"]):
            pieces = _merge_pieces([{n: tuple(v) for n, v in c["rows"][j]["pieces"].items()}
                                    for c in children])
            counts = _merge_counts([c["rows"][j]["counts"] for c in children])
            fl = tuple(floors(pieces, counts, k) for k in range(4))
            merged[(tree, row["scene"], row["rtol"])] = dict(row, pieces=pieces, counts=counts,
                                                             floor=fl)
    commits = ", ".join(f"{t} ({runs[t][0]['commit']})" for t in trees)
    lines = [f"- trees {commits}; {platform.machine()}, python {platform.python_version()}; "
             f"{rounds} rounds, each tree's processes in turn; load average (1 min) after each "
             f"process {', '.join(f'{x:.2f}' for x in loads)}; {size} x {size} lattice, "
             f"{N_OUT} outputs; step times per process: median (and minimum) of {repeats} "
             "solves; pieces and steps merged over the rounds as ``--rounds`` merges them",
             "",
             "Time per step over the floor as the target states it (2 solves + 30 vector ops "
             "+ 3 residuals), CPU: the best ratio (the fastest solve against each piece's "
             "fastest batch, both in microseconds per step here) and the median one:",
             "",
             "| scene | rtol | tree | steps | time / step, best | floor, best | ratio, best | "
             "ratio, median | compiled loop / floor, best |",
             "|---|---|---|---|---|---|---|---|---|"]
    keys = sorted({(scene, rtol) for _, scene, rtol in merged},
                  key=lambda k: ([name for name, _ in SCENES].index(k[0]), -k[1]))
    for scene, rtol in keys:
        for tree in trees:
            r = merged[(tree, scene, rtol)]
            c, f = r["counts"], r["floor"]
            lines.append(f"| {scene} | {rtol:g} | {tree} | {c['steps']} | {_us(c['cpu_min'])} | "
                         f"{_us(f[3]['issue'])} | {c['cpu_min'] / f[3]['issue']:.2f} | "
                         f"{c['cpu'] / f[1]['issue']:.2f} | "
                         f"{c['loop_cpu_min'] / f[3]['issue']:.2f} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = cli.parser(__doc__)
    ap.add_argument("--rtols", default="1e-6,1e-8", help="comma-separated")
    ap.add_argument("--size", type=int, default=20)
    ap.add_argument("--rounds", type=int, default=1,
                    help="pieces and steps measured in turn this many times per scene")
    ap.add_argument("--trees", help="TREE_A,TREE_B: compare two source trees in one run")
    ap.add_argument("--child-json", type=Path, help=argparse.SUPPRESS)
    args = cli.parse(ap, argv, "also write the tables to this file")
    if args.size < 2:
        ap.error("--size must be at least 2")
    rtols = [float(s) for s in args.rtols.split(",") if s.strip()]
    if args.rounds < 1:
        ap.error("--rounds must be at least 1")
    if args.child_json is not None:  # one round of one tree, for compare_trees
        import kelvinnet as kn

        rows = run(rtols, args.repeats, args.size, 1)
        args.child_json.write_text(json.dumps(
            {"kelvinnet": str(Path(kn.__file__).resolve().parent), "commit": _commit(),
             "rows": _rows_json(rows)}), encoding="utf-8")
        return 0
    if args.trees is not None:
        trees = [t for t in args.trees.split(",") if t.strip()]
        if len(trees) < 2:
            ap.error("--trees needs two or more trees, comma-separated")
        return cli.emit(compare_trees(trees, rtols, args.repeats, args.size, args.rounds),
                        args.markdown)
    rows = run(rtols, args.repeats, args.size, args.rounds)
    return cli.emit(report(rows, args.repeats, args.size, args.rounds), args.markdown)


if __name__ == "__main__":
    sys.exit(main())
