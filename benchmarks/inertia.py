"""IDA against scipy's best peer on a scene with mass (DESIGN.md 9.3, the issue's benchmark).

``python -m benchmarks.inertia [--size 20] [--rtol 1e-8] [--linsolvers embedded,schur,sparse]
[--peers RK45,...] [--out DIR]`` (``--peers ""``: IDA only)

The scene: the paper's 20 x 20 lattice, paper spectrum, linear strain, creep-recovery
(0.02 per loaded node on 0 <= t < 40 s, off until 80 s), and the same mass ``m`` on
every node, chosen so that the lowest mode of the instantaneous lattice has a period
of about 25 s (a few oscillations over 80 s); no damping to ground (the arms damp).
Every free dof is massed, so the DAE is an ODE in ``z = [x, v, Q]`` with nothing to
eliminate: that is the peers' system, assembled here from the geometry alone (not by
:mod:`kelvinnet.assembly`) as one sparse matrix, ``z' = A z + b F(t)``, integrated
piece by piece across the load jump (as a user would), with the exact sparse Jacobian
``A`` for the implicit methods.  The reference is DOP853 on that ODE at rtol 1e-13 (no
IDA run enters it).  Error metric: DESIGN.md sec. 7 on the mean loaded-node displacement.
Each timing is the best of ``--repeats`` runs (default one: a run takes seconds) in
this process, IDA's after one warm-up solve per path (numba's compilation).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sps
import scipy.sparse.linalg as spla
from scipy.integrate import solve_ivp

PEERS = ("RK45", "DOP853", "LSODA", "BDF", "Radau")
PERIOD = 25.0  # target period (s) of the lowest instantaneous mode


def peer_system(net, spec, mass: float):
    """``(A, b, r, K)``: ``z' = A z + b F`` with ``z = [x, v, Q_1..Q_N]`` over the free
    dofs, the response weights ``r`` on ``z`` (mean loaded displacement along the load),
    and the instantaneous stiffness ``K`` of the free dofs."""
    X, links, dim = net.positions, net.links, net.dim
    free = ~np.asarray(net.fixed)
    idx = -np.ones(free.shape, dtype=int)
    idx[free] = np.arange(int(free.sum()))
    nf, nl = int(free.sum()), len(links)
    rows, cols, vals = [], [], []
    for k, (a, b) in enumerate(links):
        D = X[b] - X[a]
        L2 = D @ D
        for j in range(dim):
            for node, s in ((b, 1.0), (a, -1.0)):
                if idx[node, j] >= 0:
                    rows.append(k); cols.append(idx[node, j]); vals.append(s * D[j] / L2)
    G = sps.csr_matrix((vals, (rows, cols)), shape=(nl, nf))  # e = G x
    K = spec.modulus * (G.T @ G)
    taus, gammas = spec.taus, spec.gammas
    N = taus.size
    I_f = sps.identity(nf, format="csr")
    E = sps.hstack([sps.identity(nl)] * N, format="csr")  # S = E Q
    blocks = [[None, I_f, None],
              [-K / mass, None, (G.T @ E) / mass],
              [sps.vstack([(g / t) * spec.modulus * G for g, t in zip(gammas, taus)]), None,
               -sps.diags(np.repeat(1.0 / taus, nl))]]
    blocks[0][0] = sps.csr_matrix((nf, nf))
    blocks[1][1] = sps.csr_matrix((nf, nf))
    blocks[0][2] = sps.csr_matrix((nf, N * nl))
    blocks[2][1] = sps.csr_matrix((N * nl, nf))
    A = sps.bmat(blocks, format="csr")
    f, r = np.zeros(nf), np.zeros(nf)
    for node in net.loaded:
        for j in range(dim):
            if idx[node, j] >= 0:
                f[idx[node, j]] += net.direction[j]
                r[idx[node, j]] += net.direction[j] / len(net.loaded)
    b = np.zeros(A.shape[0])
    b[nf:2 * nf] = f / mass
    rz = np.zeros(A.shape[0])
    rz[:nf] = r
    return A, b, rz, K


def mass_for_period(K, period: float) -> float:
    """Nodal mass giving the instantaneous lattice's lowest mode the period ``period``."""
    lam = float(spla.eigsh(K.tocsc(), k=1, sigma=0.0, which="LM",
                           return_eigenvectors=False)[0])
    return lam / (2 * np.pi / period) ** 2


class OverCap(Exception):
    """A peer ran past the wall-time cap (checked in its right-hand side)."""


def run_peer(method: str, A, b, rz, segments, t_eval, rtol: float, atol,
             cap: float = np.inf) -> tuple[np.ndarray, dict]:
    """solve_ivp piece by piece; returns the response at ``t_eval`` and counters.
    Past ``cap`` seconds the right-hand side raises :class:`OverCap`."""
    start = time.perf_counter()
    z = np.zeros(A.shape[0])
    out = np.empty(t_eval.size)
    nfev = njev = 0
    for (t0, t1, F) in segments:
        last = t1 == t_eval[-1]
        own = (t_eval >= t0) & ((t_eval <= t1) if last else (t_eval < t1))
        ts = np.append(t_eval[own], t1) if not last else t_eval[own]
        rhs_b = b * F
        # BDF and Radau take the exact sparse Jacobian; LSODA accepts only a dense one
        # (8k x 8k here), so it gets none and differences it if it turns stiff
        kw = {"jac": A} if method in ("BDF", "Radau") else {}
        def rhs(t, y, rhs_b=rhs_b):
            if time.perf_counter() - start > cap:
                raise OverCap(f"over the {cap:g} s cap at t = {t:.4g}")
            return A @ y + rhs_b

        sol = solve_ivp(rhs, (t0, t1), z, method=method, t_eval=ts, rtol=rtol, atol=atol, **kw)
        if sol.status != 0:
            raise RuntimeError(f"{method} failed: {sol.message}")
        out[own] = rz @ sol.y[:, : int(own.sum())]
        z = sol.y[:, -1]
        nfev += sol.nfev
        njev += sol.njev
    return out, {"nfev": nfev, "njev": njev}


def main(argv=None) -> int:
    import kelvinnet as kn

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=20)
    ap.add_argument("--rtol", type=float, default=1e-8)
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--peers", default=",".join(PEERS))
    ap.add_argument("--linsolvers", default="embedded,schur,sparse",
                    help="IDA's linear-solver paths to time")
    ap.add_argument("--cap", type=float, default=300.0, help="wall-time cap per peer run (s)")
    ap.add_argument("--no-ida", action="store_true", help="time the peers only")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)

    spec = kn.Prony.paper()
    net = kn.lattice(args.size, args.size)
    amp, t_off, t_end = 0.02, 40.0, 80.0
    _, _, _, K = peer_system(net, spec, 1.0)
    mass = mass_for_period(K, PERIOD)
    A, b, rz, _ = peer_system(net, spec, mass)
    t_eval = np.linspace(0.0, t_end, 401)
    segments = [(0.0, t_off, amp), (t_off, t_end, 0.0)]
    n_f = net.n_nodes * net.dim - int(np.asarray(net.fixed).sum())
    ref_t0 = time.perf_counter()
    ref, _ = run_peer("DOP853", A, b, rz, segments, t_eval, 1e-13, 1e-16)
    ref_time = time.perf_counter() - ref_t0
    err = lambda r: float(np.max(np.abs(r - ref)) / np.max(np.abs(ref)))  # noqa: E731
    # the reference's own accuracy: against the same method at rtol 1e-12
    ref_check = err(run_peer("DOP853", A, b, rz, segments, t_eval, 1e-12, 1e-15)[0])
    print(f"mass {mass:.6g}, {A.shape[0]} unknowns, reference {ref_time:.1f} s, "
          f"reference vs rtol 1e-12: {ref_check:.2e}", flush=True)

    scene = kn.Scene(net, spec, kn.OnOff(amp, 0.0, t_off), t_end=t_end, mass=mass)
    rows = []

    def timed(fn):
        best, res = np.inf, None
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            res = fn()
            best = min(best, time.perf_counter() - t0)
        return best, res

    # IDA at rtol and two tighter ones: BDF's global error on an oscillating system
    # runs above its rtol, so the comparison is also made at matched error
    linsolvers = [] if args.no_ida else [p for p in args.linsolvers.split(",") if p]
    for linsolver in linsolvers:
        kn.solve(scene, rtol=1e-3, t_eval=t_eval, linsolver=linsolver)  # warm-up (numba)
    # the paths alternate at each rtol, so that a change of the machine's load hits all
    for rtol in ((args.rtol, args.rtol / 10, args.rtol / 100) if linsolvers else ()):
        for linsolver in linsolvers:
            wall, sol = timed(lambda: kn.solve(scene, rtol=rtol, t_eval=t_eval,
                                               linsolver=linsolver))
            rows.append({"method": sol.stats.method, "rtol": rtol, "time": wall,
                         "error": err(sol.response), "steps": sol.stats.steps,
                         "factorizations": sol.stats.factorizations,
                         "unknowns": sol.stats.unknowns,
                         "linear_solver": sol.stats.extra.get("embedded_linear_solver")})
            print(rows[-1], flush=True)
    # peers' atol: rtol times the typical magnitudes of x, v and Q (from the reference
    # state at t_off, the most loaded instant), the scaling IDA's atol=None applies
    z_scale = np.abs(_state_at(A, b, segments, t_off))
    for method in [p for p in args.peers.split(",") if p]:
        nv = A.shape[0]
        atol = args.rtol * np.maximum(_block_max(z_scale, n_f, nv), 1e-300)
        try:
            wall, (resp, counts) = timed(lambda: run_peer(method, A, b, rz, segments,
                                                          t_eval, args.rtol, atol, args.cap))
            rows.append({"method": f"solve_ivp/{method}", "rtol": args.rtol, "time": wall,
                         "error": err(resp), **counts})
        except Exception as exc:  # noqa: BLE001 (a peer failing is a result)
            rows.append({"method": f"solve_ivp/{method}", "time": np.nan, "error": np.nan,
                         "status": f"{type(exc).__name__}: {exc}"})
        print(rows[-1], flush=True)
    result = {"size": args.size, "rtol": args.rtol, "mass": mass, "period": PERIOD,
              "unknowns": A.shape[0], "reference": "DOP853 rtol 1e-13",
              "reference_time": ref_time, "reference_vs_rtol_1e-12": ref_check, "rows": rows}
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "inertia.json").write_text(json.dumps(result, indent=1, default=float))
    return 0


def _state_at(A, b, segments, t):
    z = np.zeros(A.shape[0])
    t0, t1, F = segments[0]
    sol = solve_ivp(lambda s, y: A @ y + b * F, (t0, t), z, method="DOP853", rtol=1e-6,
                    atol=1e-12)
    return sol.y[:, -1]


def _block_max(z, nf, n):
    """Per-component scale: the max over the displacement block, the velocity block and
    the Q block separately (one number per block, broadcast)."""
    out = np.empty(n)
    for s in (slice(0, nf), slice(nf, 2 * nf), slice(2 * nf, n)):
        out[s] = np.max(z[s]) if z[s].size else 1.0
    return out


if __name__ == "__main__":
    raise SystemExit(main())
