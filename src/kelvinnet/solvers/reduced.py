"""scipy ``solve_ivp`` integrators on the reduced ODE in the internal variables.

Eliminating the displacements turns the DAE into an ODE in ``Q`` alone:

    Q' = (gamma sigma_e(e(x(Q, t))) - Q) / tau,   R_x(x; Q, F(t)) = 0.

With constant link stiffness (linear strain, quadratic energy) ``x`` is affine in
``(Q, F)`` and comes from one prefactorized sparse LU solve per right-hand side;
otherwise from a warm-started modified Newton solve.  This is what a user does who
hands the problem to ``solve_ivp``.  The integrators are scipy's own ``OdeSolver``
classes, stepped here so that steps can be counted and a wall-clock budget checked,
one load piece at a time (each with its own load formula), outputs from the
integrator's dense output, as ``solve_ivp(t_eval=...)`` does.

The implicit integrators (BDF, Radau, LSODA) get the analytic Jacobian, which is
dense: ``dQ'/dQ = -diag(1/tau) (I + dR_Q/dx dx/dQ)`` with ``dx/dQ = -K^-1 dR_x/dQ``
couples every link to every other through ``K^-1``.  Its ``n_Q^2`` storage (times
the copies the integrator keeps) is refused beyond :data:`DENSE_LIMIT_BYTES`.
"""

from __future__ import annotations

import time

import numpy as np
import scipy.integrate as si
import scipy.sparse.linalg as spla

from ..assembly import Assembly
from ..errors import FailureReason, SolverError
from ..model.keep import Kept
from ..model.scene import Scene
from ..solution import Solution
from .common import load_at, tolerance_scales
from .driver import Driver, Method, Span
from .newton import ModifiedNewton

__all__ = ["solve_reduced", "INTEGRATORS", "DENSE_LIMIT_BYTES"]

INTEGRATORS = ("RK45", "DOP853", "LSODA", "BDF", "Radau")
_IMPLICIT = {"BDF": 3, "Radau": 5, "LSODA": 3}  # dense n_Q^2 arrays held (estimate)
#: refuse implicit integrators whose dense Jacobian storage would exceed this
DENSE_LIMIT_BYTES = 6e9


class _ReducedODE:
    """Right-hand side and dense Jacobian of the reduced ODE for one scene."""

    def __init__(self, asm: Assembly) -> None:
        self.asm = asm
        self.nf, self.nl, self.N = asm.n_free, asm.n_links, asm.N
        self.inv_tau = np.tile(1.0 / asm.taus, self.nl)
        self.linear = asm.kernels.constant_stiffness
        u_scale, _ = tolerance_scales(asm)
        self.newton = ModifiedNewton(asm, u_scale)
        self.x = np.zeros(self.nf)
        self.value = None  # the current piece's load value on its own clock (load_at)
        self.t_reached = 0.0
        self.check_wall = None  # the driver's budget check, on the piece's clock
        self._jac_const = None

    def displacements(self, Q: np.ndarray, value: float) -> np.ndarray:
        # Affine case: the modified Newton takes exactly one solve with the LU
        # factorized once at the first call (a prefactorized sparse solve).
        self.x = self.newton.solve(self.x, self.asm.arm_sum(Q), value, self.t_reached)  # local clock
        return self.x

    def rhs(self, t: float, q: np.ndarray) -> np.ndarray:
        self.check_wall(t)
        self.t_reached = t
        Q = q.reshape(self.nl, self.N)
        v = self.value(t)
        x = self.displacements(Q, v)
        u = self.asm.displacements(np.concatenate([x, q]), v)
        (sigma,) = self.asm.kernels.stress(*self.asm.link_args(u, Q))
        return ((self.asm.gammas * sigma[:, None] - Q) * (1.0 / self.asm.taus)).reshape(-1)

    def jacobian(self, t: float, q: np.ndarray) -> np.ndarray:
        if self.linear and self._jac_const is not None:
            return self._jac_const
        Q = q.reshape(self.nl, self.N)
        v = self.value(t)
        x = self.displacements(Q, v)
        J = self.asm.jacobian(np.concatenate([x, q]), 0.0, v)
        nf, N = self.nf, self.N
        Bs = J[:nf, nf::N].toarray()           # dR_x/dS (one column per link)
        Cq = J[nf:, :nf].tocsr()               # dR_Q/dx
        dxdS = -spla.splu(J[:nf, :nf].tocsc()).solve(Bs)         # dense nf x n_links
        out = np.repeat(np.asarray(Cq @ dxdS), N, axis=1)
        out[np.diag_indices_from(out)] += 1.0
        out *= -self.inv_tau[:, None]
        if self.linear:
            self._jac_const = out
        return out


def solve_reduced(scene: Scene, t_eval: np.ndarray, rtol: float, atol: float | None,
                  integrator: str = "RK45", max_wall: float | None = None,
                  keep: Kept | None = None) -> Solution:
    """Integrate the reduced ODE in ``Q`` with a scipy integrator.

    Parameters
    ----------
    scene : Scene
    t_eval : ndarray
        Output times (checked by :func:`kelvinnet.solve`).
    rtol : float
        Relative tolerance of the integrator.
    atol : float or None
        Absolute tolerance; ``None`` scales ``rtol`` by each arm's ``Q`` magnitude
        under the instantaneous response to the load's peak (as for IDA).
    integrator : {"RK45", "DOP853", "LSODA", "BDF", "Radau"}
    max_wall : float, optional
        Wall-clock budget (s); past it a :class:`SolverError` names the time reached.
    keep : Kept, optional
        What to keep at the outputs (:func:`kelvinnet.model.keep.resolve_keep`).  With
        affine links the displacements of every output come from one solve at the end,
        so this method holds every output's arm sums until then whatever is kept.

    Returns
    -------
    Solution
        ``stats``: residual_evals are right-hand sides (each one sparse solve or
        Newton solve), factorizations those of the integrator's iteration matrix and
        of the equilibrium inside the right-hand side (``stats.extra`` has both apart,
        and inner_newton_iterations), ``unknowns`` the number of ``Q``.
    """
    if not scene.uniform:
        raise ValueError("scene: method 'reduced' (the ODE peer) takes one-material scenes "
                         "only: its right-hand side carries one set of arms for every link")
    wall0 = time.perf_counter()
    asm = Assembly(scene)
    if asm.N == 0:
        raise ValueError("method 'reduced' needs a spectrum with at least one arm")
    nq = asm.n_links * asm.N
    if integrator in _IMPLICIT:
        need = _IMPLICIT[integrator] * 8.0 * nq * nq
        if need > DENSE_LIMIT_BYTES:
            raise SolverError(
                f"reduced/{integrator} not started (t=0): the dense Jacobian of the reduced "
                f"ODE (n_Q={nq}) needs about {need / 1e9:.1f} GB, over the "
                f"{DENSE_LIMIT_BYTES / 1e9:.0f} GB limit", 0.0, FailureReason.MEMORY_LIMIT)
    if atol is None:
        _, q_scale = tolerance_scales(asm)
        atol_arg = np.tile(rtol * q_scale, asm.n_links)
    else:
        atol_arg = float(atol)
    method = _Reduced(_ReducedODE(asm), integrator, rtol, atol_arg)
    return Driver(asm, t_eval, wall0, max_wall, kept=keep).run(method)


def _reason(message: str | None) -> FailureReason:
    """The reason behind a scipy ``OdeSolver`` failure (they report text only)."""
    text = (message or "").lower()
    if "spacing between numbers" in text:
        return FailureReason.STALL
    if "excess work" in text:
        return FailureReason.STEP_LIMIT
    return FailureReason.OTHER


class _Reduced(Method):
    """One scipy ``OdeSolver`` per load piece, stepped here, outputs from its dense
    output."""

    name = "reduced"

    def __init__(self, ode: _ReducedODE, integrator: str, rtol: float, atol) -> None:
        self.ode, self.integrator = ode, integrator
        self.name = self.label = f"reduced/{integrator}"
        self.cls = getattr(si, integrator)
        self.rtol, self.atol = rtol, atol
        self.q = np.zeros(ode.nl * ode.N)
        self.S = None  # affine links: the arm sums of every output, until finish
        self.steps = self.nfev = self.njev = self.nlu = 0

    def unknowns(self, drv: Driver) -> int:
        return self.q.size  # the internal variables: the displacements are eliminated

    def _record(self, drv: Driver, k: int, t: float, qk: np.ndarray) -> None:
        ode, asm = self.ode, drv.asm
        Q = qk.reshape(asm.n_links, asm.N)
        if ode.linear:  # every output's displacements at once, at the end (finish)
            if self.S is None:
                self.S = np.zeros((drv.t_eval.size, asm.n_links))
            self.S[k] = asm.arm_sum(Q)
            return
        drv.keep(k, ode.displacements(Q, ode.value(t)), asm.arm_sum(Q))

    def advance(self, drv: Driver, span: Span) -> None:
        ode, t_eval, who = self.ode, drv.t_eval, f"reduced/{self.integrator}"
        # Each piece runs in its own clock s = t - start: after a late jump the fast
        # modes need steps far below the spacing of doubles near the absolute time.
        t0 = span.start
        ode.value = lambda s, p=span.piece, t0=t0: load_at(p, t0 + s)
        ode.check_wall = lambda s: drv.check_wall(t0 + s, who)
        pending = list(span.index)
        while pending and t_eval[pending[0]] <= t0:
            self._record(drv, pending.pop(0), 0.0, self.q)
        if span.stop == t0:  # the closing piece: the right limit at t_end only
            return
        extra = {"jac": ode.jacobian} if self.integrator in _IMPLICIT else {}
        solver = self.cls(ode.rhs, 0.0, self.q, span.stop - t0, rtol=self.rtol, atol=self.atol,
                          **extra)
        while solver.status == "running":
            message = solver.step()
            if solver.status == "failed":
                raise SolverError(f"{who} failed at t={t0 + solver.t:.9g}: {message}",
                                  float(t0 + solver.t), _reason(message))
            self.steps += 1
            t_now = t0 + solver.t
            if pending and t_eval[pending[0]] <= t_now:
                dense = solver.dense_output()
                while pending and t_eval[pending[0]] <= t_now:
                    k = pending.pop(0)
                    s_k = float(t_eval[k]) - t0
                    self._record(drv, k, s_k, solver.y if s_k >= solver.t else dense(s_k))
        self.q = solver.y.copy()
        self.nfev += int(solver.nfev)
        self.njev += int(solver.njev)
        self.nlu += int(solver.nlu)

    def finish(self, drv: Driver) -> None:
        newton, c = self.ode.newton, drv.tally
        if self.ode.linear and self.S is not None:
            X = newton.solve_affine_many(self.S, drv.values, float(drv.t_eval[-1]))
            drv.keep(np.arange(drv.t_eval.size), X, self.S)
            self.S = None
        n = newton.count
        c.steps, c.residual_evals, c.jacobian_evals = self.steps, self.nfev, self.njev
        # every factorization: the integrator's iteration matrix and the equilibrium's
        c.factorizations = self.nlu + n.factorizations
        c.extra.update(integrator_factorizations=self.nlu, inner_factorizations=n.factorizations,
                       inner_newton_iterations=n.iterations)
