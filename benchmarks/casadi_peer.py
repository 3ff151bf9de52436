"""CasADi's IDAS as a benchmark peer: the same DAE, written as a careful CasADi user would.

CasADi is an optional benchmark dependency (``pip install '.[bench]'``); nothing in the
package or its tests needs it, and :func:`casadi_available` says whether it is there.

The DAE is built here from the scene's data alone (reference positions, links, clamped
and loaded degrees of freedom, the spectrum, the elastic law), not from the package's
assembly, so that the peer shares no residual code with the method it is measured
against.  What it shares on purpose is the *input*: the per-component absolute
tolerances are the ones ``kn.solve(..., method="ida")`` uses (``rtol`` times the scene's
own displacement and per-arm ``Q`` magnitudes), so both integrators are asked the same
question.

The options are the fastest set measured for this DAE (the design notes, section 10):
SX expressions (one scalar graph, no MX call overhead), IDAS with the sparse direct
``"csparse"`` linear solver on the symbolic sparse Jacobian, ``newton_scheme="direct"``,
per-component ``abstolv``, a large ``max_num_steps``, and ``calc_ic`` for the consistent
algebraic state.  A single IDAS run across a load jump fails (too much work at the
jump), so the load is integrated piece by piece with a restart at each breakpoint:
``Q`` carried over, the displacements recomputed by IDACalcIC from the previous ones.
rtol is fixed when an integrator is built, and so is its output grid: one integrator
per tolerance and per piece-relative output grid (the creep-recovery pieces share one).
Its construction (the SX graph, the Jacobian's sparsity and code, IDAS setup) is the
*build* time; integrating is the *solve* time; the two are reported apart.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

__all__ = ["casadi_available", "casadi_version", "CasadiPeer", "CasadiResult", "OPTIONS"]

OPTIONS = {
    "linear_solver": "csparse",
    "newton_scheme": "direct",
    "calc_ic": True,
    "max_num_steps": 10**7,
    "disable_internal_warnings": True,
}


def casadi_available() -> bool:
    """Whether ``import casadi`` works in this interpreter."""
    try:
        import casadi  # noqa: F401
    except ImportError:
        return False
    return True


def casadi_version() -> str | None:
    try:
        import casadi
    except ImportError:
        return None
    return casadi.__version__


@dataclass
class CasadiStats:
    """Counters in the names the harness reads from a :class:`kelvinnet.SolveStats`."""

    steps: int = 0
    residual_evals: int = 0
    jacobian_evals: int = 0
    factorizations: int = 0
    unknowns: int = 0
    extra: dict = field(default_factory=dict)


@dataclass
class CasadiResult:
    t: np.ndarray
    response: np.ndarray
    build_time: float
    solve_time: float
    stats: CasadiStats


def _sigma(scene):
    """``sigma_e(e)`` of the scene's elastic law as a function of a CasADi expression."""
    import casadi as ca
    import sympy as sp

    from kelvinnet.model.elastic import symbols

    E, _ = symbols()
    stress = sp.diff(scene.energy.for_modulus(scene.spec.modulus), E)
    funcs = {"exp": ca.exp, "log": ca.log, "sqrt": ca.sqrt, "sinh": ca.sinh, "cosh": ca.cosh,
             "tanh": ca.tanh, "Abs": ca.fabs}
    return sp.lambdify(E, stress, modules=[funcs])


class CasadiPeer:
    """CasADi IDAS integrator(s) for one scene and one ``rtol``.

    Parameters
    ----------
    scene : kelvinnet.Scene
        Force control, every load piece affine in ``t`` (the benchmark's creep-recovery
        scenes); anything else is a ``ValueError`` before any work.
    t_eval : array_like
        Output times in ``[0, scene.t_end]``, increasing.
    rtol : float
        IDAS's relative tolerance; the absolute ones are ``rtol`` times the package's
        tolerance scales (see the module docstring).
    """

    def __init__(self, scene, t_eval, rtol: float) -> None:
        import casadi as ca

        if scene.control != "force":
            raise ValueError("control: the CasADi peer runs force-controlled scenes only")
        self.pieces = scene.load.pieces(scene.t_end)
        if scene.load.closing_piece(scene.t_end) is not None:
            raise ValueError("load: the CasADi peer does not handle a jump exactly at t_end")
        if any(p.affine is None for p in self.pieces):
            raise ValueError("load: the CasADi peer needs every load piece affine in t")
        self.scene, self.rtol = scene, float(rtol)
        self.t_eval = np.asarray(t_eval, dtype=float)
        # The tolerances are an input (the package's, see the module docstring): not
        # part of the build a CasADi user pays for.
        self.atol = self._abstol()
        t0 = time.perf_counter()
        self._build_dae(ca)
        self._integrators: dict[tuple, object] = {}
        self._grids = [self._piece_grid(i) for i in range(len(self.pieces))]
        for rel, _, _ in self._grids:
            self._integrator(ca, rel)
        self.build_time = time.perf_counter() - t0

    # -- the DAE -----------------------------------------------------------------
    def _build_dae(self, ca) -> None:
        sc = self.scene
        net = sc.net
        X, links = net.positions, net.links
        n_nodes, dim = X.shape
        n_links = links.shape[0]
        taus = np.asarray(sc.spec.taus, dtype=float)
        gammas = np.asarray(sc.spec.gammas, dtype=float)
        active = gammas > 0
        taus, gammas = taus[active], gammas[active]
        N = taus.size
        free = np.flatnonzero(~net.fixed.reshape(-1))
        n_dofs = n_nodes * dim

        z = ca.SX.sym("x", free.size)
        Q = ca.SX.sym("Q", n_links * N)
        t = ca.SX.sym("t")
        p = ca.SX.sym("p", 2)  # the piece's load: p[0] + p[1] * (t - t_piece)

        u = ca.SX.zeros(n_dofs)
        u[free.tolist()] = z
        a, b = links[:, 0], links[:, 1]
        D = X[b] - X[a]
        L2 = np.sum(D * D, axis=1)
        du = [u[(b * dim + c).tolist()] - u[(a * dim + c).tolist()] for c in range(dim)]
        if sc.strain == "linear":
            e = sum(ca.DM(D[:, c] / L2) * du[c] for c in range(dim))
            grad = [ca.DM(D[:, c] / L2) for c in range(dim)]          # de/d(u_b)
        elif sc.strain == "green":
            d = [ca.DM(D[:, c]) + du[c] for c in range(dim)]
            e = (sum(dc * dc for dc in d) - ca.DM(L2)) / ca.DM(2 * L2)
            grad = [dc / ca.DM(L2) for dc in d]
        else:  # stretch
            d = [ca.DM(D[:, c]) + du[c] for c in range(dim)]
            ell = ca.sqrt(sum(dc * dc for dc in d))
            L = np.sqrt(L2)
            e = ell / ca.DM(L) - 1
            grad = [dc / (ell * ca.DM(L)) for dc in d]
        sig = _sigma(sc)(e)
        Qm = ca.reshape(Q, N, n_links)                   # column k: link k's arms
        s = sig - ca.sum1(Qm).T                          # link stress
        rates = (ca.mtimes(ca.DM(gammas), sig.T) - Qm) / ca.repmat(ca.DM(taus), 1, n_links)
        # Nodal internal force: + s de/du_b at node b, - at node a, per component.
        rows, cols, vals = [], [], []
        for c in range(dim):
            k = np.arange(n_links)
            rows += [b * dim + c, a * dim + c]
            cols += [c * n_links + k, c * n_links + k]
            vals += [np.ones(n_links), -np.ones(n_links)]
        rows, cols, vals = map(np.concatenate, (rows, cols, vals))
        row_free = np.full(n_dofs, -1)
        row_free[free] = np.arange(free.size)
        keep = row_free[rows] >= 0
        S = ca.DM.triplet(row_free[rows[keep]].tolist(), cols[keep].tolist(),
                          ca.DM(vals[keep]), free.size, dim * n_links)
        r = ca.vertcat(*[s * g for g in grad])
        fvec = np.zeros(n_dofs)
        for c in range(dim):
            fvec[net.loaded * dim + c] = net.direction[c]
        load = p[0] + p[1] * t
        alg = ca.mtimes(S, r) - load * ca.DM(fvec[free])
        self.dae = {"x": Q, "z": z, "p": p, "t": t, "ode": ca.vec(rates), "alg": alg}
        self.n_free, self.n_q = free.size, n_links * N
        w = np.zeros(n_dofs)
        for c in range(dim):
            w[net.loaded * dim + c] = net.direction[c]
        self.response_weights = w[free] / net.loaded.size

    def _abstol(self) -> np.ndarray:
        """The package's IDA absolute tolerances, reordered to CasADi's ``[x; z]`` =
        ``[Q; displacements]`` (both orders are link-major, arm-minor for ``Q``)."""
        from kelvinnet.assembly import Assembly
        from kelvinnet.solvers.common import tolerance_scales

        asm = Assembly(self.scene)
        u_scale, q_scale = tolerance_scales(asm)
        return np.concatenate([np.tile(self.rtol * q_scale, asm.n_links),
                               np.full(asm.n_free, self.rtol * u_scale)])

    def _piece_grid(self, i: int) -> tuple[tuple, np.ndarray, np.ndarray]:
        """The piece's output grid relative to its start (always ending at its stop,
        where the next piece takes over), the indices of ``t_eval`` it reports, and
        their places in the grid."""
        p = self.pieces[i]
        last = i == len(self.pieces) - 1
        mask = (self.t_eval >= p.start) & ((self.t_eval <= p.stop) if last else (self.t_eval < p.stop))
        # Rounded so that pieces whose grids differ only by rounding share an integrator.
        wanted = np.round(self.t_eval[mask] - p.start, 12)
        rel = np.unique(np.concatenate([wanted, [round(p.stop - p.start, 12)]]))
        return tuple(rel.tolist()), np.flatnonzero(mask), np.searchsorted(rel, wanted)

    def _integrator(self, ca, rel: tuple):
        if rel not in self._integrators:
            opts = dict(OPTIONS, reltol=self.rtol, abstolv=self.atol.tolist())
            self._integrators[rel] = ca.integrator("idas", "idas", self.dae, 0.0, list(rel), opts)
        return self._integrators[rel]

    # -- solving -----------------------------------------------------------------
    def solve(self) -> CasadiResult:
        """Integrate the scene once with the integrators built at construction."""
        import casadi as ca

        t0 = time.perf_counter()
        out = np.full(self.t_eval.size, np.nan)
        Q = np.zeros(self.n_q)
        x = np.zeros(self.n_free)
        stats = CasadiStats(unknowns=self.n_q + self.n_free)
        for piece, (rel, idx, pos) in zip(self.pieces, self._grids):
            f0, slope = piece.affine
            F = self._integrator(ca, rel)
            res = F(x0=Q, z0=x, p=[f0, slope])
            xf, zf = np.asarray(res["xf"]), np.asarray(res["zf"])
            out[idx] = self.response_weights @ zf[:, pos]
            Q, x = xf[:, -1].copy(), zf[:, -1].copy()
            st = F.stats()
            stats.steps += int(st.get("nsteps", 0))
            stats.residual_evals += int(st.get("nfevals", 0))
            stats.jacobian_evals += int(st.get("n_call_jacF", 0))
            stats.factorizations += int(st.get("nlinsetups", 0))
        solve_time = time.perf_counter() - t0
        stats.extra = {"build_time": self.build_time, "integrators": len(self._integrators)}
        return CasadiResult(self.t_eval.copy(), out, self.build_time, solve_time, stats)
