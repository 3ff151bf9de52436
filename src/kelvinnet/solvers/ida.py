"""SUNDIALS IDA (scikit-sundae, or the embedded driver) on the internal-variable DAE.

The DAE is integrated one load piece at a time (:class:`~.driver.Driver` owns the
loop, the outputs and the counters; this module supplies each path's integration over
one piece).  IDA's error test includes the
algebraic displacements and cannot be switched off, so stepping across a jump or a
kink would cost a cascade of failed steps and an inaccurate state: instead each piece
is a fresh solve on its own clock (``t - piece.start``) from a consistent state:
``Q`` carried over (it cannot jump), ``x(t+)`` from a Newton solve of the equilibrium
under the new piece's load, ``Q'`` from its ODE, ``x'`` from the differentiated
equilibrium, and a first step from the curvature of ``Q`` (:func:`_first_step`).
One exception, on the embedded driver only: a dynamic scene with a mass or a damping on
every free dof has no algebraic unknown, and where its load is continuous between two
short pieces with a small kink IDA carries on across the boundary instead (:class:`_Embedded`,
:func:`~.inertia.join_unavailable`); the scikit-sundae paths restart there too.

Within a piece IDA runs in normal mode with the stop time at the piece's end and
fills each output from its own interpolant, with no Python per step: all outputs in
one call for small systems, one call per output beyond (:data:`BULK_OUTPUT_LIMIT`);
only what the fields need (free displacements and arm sums) is kept.
Steps are counted from the times at which the residual is evaluated
(:class:`_StepCounter`; scikit-sundae exposes only ``nfev`` and ``njev``), which a
test checks against one-step mode.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

import numpy as np
import warnings

from ..assembly import Assembly
from ..assembly.factor import BandedCholesky
from ..assembly.memory import release_free_memory
from ..errors import FailureReason, SolverError
from ..model.keep import Kept
from ..model.loads import Piece
from ..model.scene import Scene
from ..solution import Solution
from .common import ZERO_STATE_STEP, load_at, rate_at, step_budget, tolerance_scales
from .driver import Driver, Method, Span
from .inertia import dynamic_restart, join_unavailable, joins, velocity_scales
from .newton import NewtonCounts, equilibrium, tangent_lu, tangent_parts
from .schur import SchurPreconditioner
from .sundials.embedded import (EmbeddedIDA, EmbeddedUnavailable, IDAFailure, NotPositiveDefinite,
                                embedded_unavailable)

if TYPE_CHECKING:
    from .sundials.sksundae import SafeIDA

__all__ = ["solve_ida"]

_MAX_STALLED = 50  # consecutive step attempts without progress before giving up
#: IDA's step budget per load piece, and per load cycle on a piece with a time scale
#: (:func:`kelvinnet.solvers.common.step_budget`), on both drivers
MAX_NUM_STEPS = 50_000


class _PieceClock:
    """The load piece being integrated; IDA's time is local, ``t - piece.start``."""

    def __init__(self, piece: Piece | None = None) -> None:
        self.piece = piece

    def value(self, t_local: float):
        return load_at(self.piece, self.piece.start + t_local)


class _Stalled(Exception):
    def __init__(self, t: float):
        self.t = t


class _StepLimit(Exception):
    """The piece's step budget ran out at local time ``t``."""

    def __init__(self, t: float, budget: int):
        self.t, self.budget = t, budget


class _StepCounter:
    """Counts IDA's accepted steps from the times at which it evaluates the residual.

    Every step attempt evaluates the residual at its new time ``t_n + h`` (the Newton
    iterations and difference-quotient products at that same time).  A failed attempt
    is retried from ``t_n`` with a smaller ``h``, so the next attempt time is *smaller*;
    after an accepted step it is *larger*.  scikit-sundae exposes no step counter, and
    this keeps IDA in normal mode (no Python per step).
    """

    def __init__(self) -> None:
        self.accepted = 0
        self._last = 0.0
        self._tiny = 0

    def start(self, t0: float, budget: int | None = None) -> None:
        """A new piece from local time ``t0``, allowed ``budget`` accepted steps."""
        self._last = t0
        self._pending = False
        self._tiny = 0
        self._budget = budget
        self._limit = np.inf if budget is None else self.accepted + budget

    def see(self, t: float) -> None:
        if t == self._last:
            return
        if self._pending and t > self._last:
            self.accepted += 1
            if self.accepted > self._limit:
                raise _StepLimit(self._last, self._budget)
        # Steps below the resolution of t: IDA can "succeed" forever near a limit point.
        if abs(t - self._last) <= 8 * np.finfo(float).eps * abs(t):
            self._tiny += 1
            if self._tiny > _MAX_STALLED:
                raise _Stalled(self._last)
        else:
            self._tiny = 0
        self._last, self._pending = t, True

    def finish(self) -> None:
        if self._pending:  # the piece's last attempt was accepted (the solve succeeded)
            self.accepted += 1
        self._pending = False


#: :func:`_consistent_rates` with a kept tangent: refinement steps before it factorizes
#: the tangent at ``x`` instead, and the relative size of the last correction that ends it.
RATES_REFINE_STEPS = 12
RATES_REFINE_TOL = 1e-13


def _consistent_rates(asm: Assembly, x: np.ndarray, Q: np.ndarray, piece: Piece,
                      t: float, lu=None, counts: NewtonCounts | None = None) -> np.ndarray:
    """``y'`` consistent with the equilibrium at ``(t, x, Q)``.  ``lu``: a factorized
    tangent near ``x`` (the restart's chord Newton's); the solve with the tangent at
    ``x`` is then iterative refinement with it (correction below
    :data:`RATES_REFINE_TOL` of the solution), or a fresh factorization when that does
    not converge in :data:`RATES_REFINE_STEPS` steps.  ``counts`` counts a fresh
    factorization."""
    value = load_at(piece, t)
    y = np.concatenate([x, Q.reshape(-1)])
    (sigma,) = asm.kernels.stress(*asm.link_args(asm.displacements(y, value), Q))
    Qp = asm.q_rate(sigma, Q)
    # d/dt R_x(x(t), Q(t), value(t)) = 0  =>  K x' = -(dR_x/dQ Q' + dR_x/dvalue value').
    # The right side is the derivative along (Q', value'), taken by a central difference:
    # it seeds IDA's predictor only and never enters the solution's accuracy.
    rate = rate_at(piece, t)
    h = 1e-6
    Rp = asm.equilibrium_residual(x, Q + h * Qp, value + h * rate)
    Rm = asm.equilibrium_residual(x, Q - h * Qp, value - h * rate)
    b = -(Rp - Rm) / (2 * h)
    xp = None if lu is None else _refined_solve(
        lu, asm.displacement_operator(tangent_parts(asm, x, Q, value)), b)
    if xp is None:
        xp = tangent_lu(asm, x, Q, value, counts, t=t).solve(b)
    return np.concatenate([xp, Qp.reshape(-1)])


#: Refinement steps (a solve and a product each) that cost about as much as one band
#: factorization with its tangent (measured on M3: docs/developer.md).
RATES_BAND_STEPS = 5


def _refinement_pays(lu, contraction: float) -> bool:
    """Whether ``y'`` by iterative refinement with the chord Newton's kept tangent
    ``lu`` costs less than factorizing the tangent at the converged state.  Off the
    band a factorization costs more than the refinement's limit
    (:data:`RATES_REFINE_STEPS`).  On the band the chord's last ``contraction`` (the
    ratio of its last two updates) predicts the steps, ``log(tol) / log(contraction)``:
    M3's unloading contracts by 0.02 a step, 8 steps against the
    :data:`RATES_BAND_STEPS` one factorization costs, while a small jump's tangent is
    close enough for two or three."""
    if lu.kind != BandedCholesky.kind:
        return True
    if not np.isfinite(contraction) or contraction <= 0.0:
        return True  # nan: factorized at the last iterate, one converged update from x
    if contraction >= 1.0:
        return False
    return np.log(RATES_REFINE_TOL) / np.log(contraction) <= RATES_BAND_STEPS


def _refined_solve(lu, K, b: np.ndarray) -> np.ndarray | None:
    """``K^-1 b`` by iterative refinement with ``lu``, a factorization of a matrix near
    ``K``; ``None`` when it does not converge in :data:`RATES_REFINE_STEPS` steps."""
    xp = lu.solve(b)
    for _ in range(RATES_REFINE_STEPS):
        d = lu.solve(b - K @ xp)
        if not np.all(np.isfinite(d)):
            return None
        xp += d
        if np.linalg.norm(d, np.inf) <= RATES_REFINE_TOL * np.linalg.norm(xp, np.inf):
            return xp
    return None


def _first_step(asm: Assembly, y0: np.ndarray, yp0: np.ndarray, piece: Piece,
                rtol: float, atol: np.ndarray) -> float:
    """Initial step from the second derivatives of ``Q`` and of the load's response.

    IDA's own estimate, ``0.5 / ||y'||``, assumes nothing about curvature; with ``Q``
    starting at zero its weights are pure ``atol`` and it proposes steps near
    ``1e-8 tau`` that then double a dozen times.  The first (order-1) step's local
    error is about ``h^2/2 ||y''||``, so ``h0 = 0.5 sqrt(2 / ||y''||)`` in IDA's
    weighted norm (max over components, to be conservative) sits safely inside its
    error test; IDA still controls every step, so this choice costs at most a
    rejected first step.  ``Q'' = (gamma_n sigma_e' - Q_n') / tau_n`` with
    ``sigma_e'`` along ``(x', value')`` by a central difference.  A load that is not
    affine moves the displacements on its own time scale (a cosine at ``omega = 1e6``
    bends ``x`` a million times faster than the slowest ``Q``): its part of ``x''``,
    ``-K^-1 dR_x/dvalue value''``, enters the norm too, and the step is capped at
    ``sqrt(rtol)`` times that time scale, where a formula whose curvature happens to
    vanish at the piece start still passes the error test by its third derivative.
    """
    nf = asm.n_free
    x, xp = y0[:nf], yp0[:nf]
    Q, Qp = asm.split(y0)[1], asm.split(yp0)[1]
    t0, h = piece.start, 1e-6
    value, rate = load_at(piece, t0), rate_at(piece, t0)

    def sigma(s: float) -> np.ndarray:
        u = asm.displacements(np.concatenate([x + s * xp, y0[nf:]]), value + s * rate)
        return asm.kernels.stress(*asm.link_args(u, Q))[0]

    sigma_rate = (sigma(h) - sigma(-h)) / (2 * h)
    Qpp = asm.q_rate(sigma_rate, Qp)
    weights = 1.0 / (rtol * np.abs(Q) + atol[nf:].reshape(Q.shape))
    curvature = float(np.max(np.abs(Qpp) * weights))
    cap = 0.1 * (piece.stop - piece.start)
    if np.isfinite(piece.time_scale):
        cap = min(cap, np.sqrt(rtol) * piece.time_scale)
        if nf:
            curvature = max(curvature, _load_curvature(asm, x, Q, piece, rtol, atol[:nf]))
    if not np.isfinite(curvature) or curvature == 0.0:
        # IDA's own estimate, within the load's time scale when it has one
        return cap if np.isfinite(piece.time_scale) else 0.0
    return min(0.5 * np.sqrt(2.0 / curvature), cap)


def _load_curvature(asm: Assembly, x: np.ndarray, Q: np.ndarray, piece: Piece,
                    rtol: float, atol_x: np.ndarray) -> float:
    """``||x''||`` in IDA's weighted norm for the part of ``x''`` the load's own
    curvature drives, ``K x'' = -dR_x/dvalue value''`` (``value''`` by a central
    difference of the rate on the load's time scale, ``dR_x/dvalue`` by one on the
    value: step sizing needs a few digits, not more)."""
    t0, d = piece.start, 1e-4 * piece.time_scale
    accel = (rate_at(piece, t0 + d) - rate_at(piece, t0 - d)) / (2 * d)
    if np.ndim(accel):  # load groups: the derivative along value'' itself
        return _group_load_curvature(asm, x, Q, piece, accel, rtol, atol_x)
    if accel == 0.0:
        return 0.0
    value = load_at(piece, t0)
    dv = 1e-6 * max(abs(value), asm.scene.load.peak, np.finfo(float).tiny)
    dR = (asm.equilibrium_residual(x, Q, value + dv)
          - asm.equilibrium_residual(x, Q, value - dv)) / (2 * dv)
    xpp = tangent_lu(asm, x, Q, value, t=t0).solve(-dR * accel)
    return float(np.max(np.abs(xpp) / (rtol * np.abs(x) + atol_x)))


def _group_load_curvature(asm: Assembly, x: np.ndarray, Q: np.ndarray, piece: Piece,
                          accel: np.ndarray, rtol: float, atol_x: np.ndarray) -> float:
    """:func:`_load_curvature` for load groups: ``dR_x/dvalue . value''`` by one
    central difference along ``value''``."""
    if not np.any(accel):
        return 0.0
    t0, value = piece.start, load_at(piece, piece.start)
    scale = max(float(np.max(np.abs(value))), float(np.max(asm.scene.load.peak)),
                np.finfo(float).tiny)
    h = 1e-6 * scale / float(np.max(np.abs(accel)))
    dR = (asm.equilibrium_residual(x, Q, value + h * accel)
          - asm.equilibrium_residual(x, Q, value - h * accel)) / (2 * h)
    xpp = tangent_lu(asm, x, Q, value, t=t0).solve(-dR)
    return float(np.max(np.abs(xpp) / (rtol * np.abs(x) + atol_x)))


#: Up to this many numbers (outputs x unknowns) in one piece, scikit-sundae's solve()
#: fills every output in one call, which saves a Python round trip per output on
#: small systems.  Beyond it the outputs come one call each: solve() returns y and y'
#: in full at every output (2 x 401 x 197k numbers on the 100 x 100 lattice), and in a
#: cold process writing that much fresh memory cost more than the integration.  The
#: timings behind both are in docs/developer.md.
BULK_OUTPUT_LIMIT = 1_000_000


def _bulk_outputs(n_times: int, n_y: int) -> bool:
    """All of a piece's outputs from one ``solve()`` call (else one ``step()`` each)."""
    return n_times * n_y <= BULK_OUTPUT_LIMIT

#: IDA's return flags (SUNDIALS' ida.h) by value, and the reason each one means.
_FLAG_NAMES = {-1: "IDA_TOO_MUCH_WORK", -2: "IDA_TOO_MUCH_ACC", -3: "IDA_ERR_FAIL",
               -4: "IDA_CONV_FAIL", -5: "IDA_LINIT_FAIL", -6: "IDA_LSETUP_FAIL",
               -7: "IDA_LSOLVE_FAIL", -8: "IDA_RES_FAIL", -9: "IDA_REP_RES_ERR",
               -12: "IDA_FIRST_RES_FAIL", -13: "IDA_LINESEARCH_FAIL", -14: "IDA_NO_RECOVERY",
               -17: "IDA_NLS_FAIL"}
_REASONS = {"IDA_TOO_MUCH_WORK": FailureReason.STEP_LIMIT,
            "IDA_TOO_MUCH_ACC": FailureReason.TOO_MUCH_ACCURACY,
            "IDA_ERR_FAIL": FailureReason.ERROR_TEST,
            "IDA_CONV_FAIL": FailureReason.NEWTON, "IDA_NLS_FAIL": FailureReason.NEWTON,
            "IDA_RES_FAIL": FailureReason.NON_FINITE, "IDA_REP_RES_ERR": FailureReason.NON_FINITE}


def failure_reason(flag_name: str) -> FailureReason:
    """The :class:`FailureReason` of an IDA return flag (by its SUNDIALS name)."""
    return _REASONS.get(flag_name, FailureReason.OTHER)


def _integrate_piece(solver: SafeIDA, y0: np.ndarray, yp0: np.ndarray,
                     times: np.ndarray, targets: np.ndarray, piece: Piece,
                     keep) -> tuple[np.ndarray, int, int]:
    """Integrate one piece from its start to ``times[-1]`` (its end; the piece's clock)
    in normal mode, stop time at the end, each output from IDA's own interpolant.
    The solution at ``times[i]`` is output ``targets[i]``, passed on as
    ``keep(targets[i], y)`` (or all rows at once); ``targets`` may be one shorter than
    ``times`` when the end belongs to the next piece.  Returns the final state and
    IDA's ``nfev``, ``njev``; a failure becomes a :class:`SolverError` naming the time
    reached and the cause."""
    t0, t1 = piece.start, piece.stop

    def guarded(call):
        try:
            r = call()
        except _Stalled as exc:
            t_stall = t0 + exc.t
            raise SolverError(
                f"IDA stalled at t={t_stall:.9g} (piece {t0:g}..{t1:g}): the step size "
                "fell below the resolution of t; the tangent stiffness is probably "
                "singular there (a limit point or loss of stability)", t_stall,
                FailureReason.STALL) from None
        except _StepLimit as exc:
            t_hit = t0 + exc.t
            raise SolverError(
                f"IDA failed at t={t_hit:.9g} (piece {t0:g}..{t1:g}): step budget of "
                f"{exc.budget} steps for this piece exhausted", t_hit,
                FailureReason.STEP_LIMIT) from None
        if not r.success:
            t_fail = t0 + float(np.max(r.t, initial=0.0))
            raise SolverError(f"IDA failed at t={t_fail:.9g} (piece {t0:g}..{t1:g}): "
                              f"{r.message}", t_fail, failure_reason(_FLAG_NAMES.get(r.status, "")))
        return r

    if _bulk_outputs(times.size, y0.size):
        # solve() needs three or more times to stay in normal mode.
        pad = times.size < 2
        tspan = np.concatenate([[0.0], [0.5 * times[-1]] if pad else [], times])
        r = guarded(lambda: solver.solve(tspan, y0, yp0))
        rows = r.y[2:] if pad else r.y[1:]
        keep(targets, rows[: targets.size])
        return rows[-1], r.nfev, r.njev
    solver.init_step(0.0, y0, yp0)
    for i, t in enumerate(times):
        r = guarded(lambda: solver.step(t, tstop=times[-1]))
        if i < targets.size:
            keep(targets[i], r.y)
    return r.y, r.nfev, r.njev


LINSOLVERS = ("auto", "embedded", "schur", "sparse")
# Below this many free displacements the Krylov path's Python per iteration costs more
# than SuperLU_MT on the whole (tiny) system (the device M1: docs/developer.md).
_AUTO_SCHUR_MIN_FREE = 64


def _linear_solver_options(asm: Assembly, linsolver: str, current,
                           pre: SchurPreconditioner | None = None) -> tuple[dict, object]:
    """IDA options for one linear-solver path, and the preconditioner (or None);
    ``pre`` is one already built for this assembly."""
    if linsolver == "sparse":
        def jacfn(t, y, yp, res, cj, JJ):
            JJ[:] = asm.jacobian_data(y, cj, current.value(t))
        return {"linsolver": "sparse", "sparsity": asm.sparsity, "jacfn": jacfn}, None
    pre = pre or SchurPreconditioner(asm)
    if pre.exact_for_any_cj:
        return _exact_krylov_options(asm, pre)

    def psetup(t, y, yp, res, cj):
        pre.setup(y, cj, current.value(t))

    def psolve(t, y, yp, res, rvec, zvec, cj, delta):
        pre.solve(rvec, zvec)

    import sksundae as sun  # here: the embedded driver does not need its Python layer
    return {"linsolver": "gmres", "krylov_dim": 10,
            "precond": sun.ida.IDAPrecond(psetup, psolve)}, pre


def _exact_krylov_options(asm: Assembly, pre: SchurPreconditioner) -> tuple[dict, object]:
    """Affine links: the preconditioner is ``J(cj)^-1`` exactly at IDA's current ``cj``.

    IDA's GMRES is left-preconditioned, so it works on ``P^-1 J``, here the identity.
    Its first preconditioner solve, ``z = J(cj)^-1 r``, is already the Newton
    correction; the one Krylov iteration that confirms it applies ``J`` to a vector
    ``v`` and at once ``P^-1`` to the product (SUNDIALS' SPGMR calls ``atimes`` and then
    ``psolve`` on its output, and uses the product for nothing else).  That composition
    is answered as what it is, the identity: the product callback passes ``v``
    through, and the solve right after it, on exactly that vector, returns it.  So
    ``J v`` is never formed.  Any other right side is solved.  What this rests on,
    ``P = J(cj)^-1`` at every ``cj``, is checked against the CSC Jacobian in the tests.

    There is no setup callback: the solve takes ``cj`` as it comes.  Without one IDA
    has no linear-solver setup to call, and so never resets its Newton convergence-rate
    estimate to the pessimistic 20 it assumes after each setup (whenever ``cj``
    leaves 0.6 ... 1.67 times its value at the last one).  That reset had cost a
    second Newton iteration on a sizeable share of the steps and saved none (the counts
    are in docs/developer.md).  One iteration is exact here: the corrector equation is
    linear and solved exactly.
    """
    passed = np.empty(asm.n_y)
    pending = [False]
    pre.identity_products = 0

    def jtimes(t, y, yp, res, v, Jv, cj):
        Jv[:] = v  # stands for J v; the solve that follows maps it back to v
        passed[:] = v
        pending[0] = True

    def psolve(t, y, yp, res, rvec, zvec, cj, delta):
        if pending[0] and np.array_equal(rvec, passed):
            zvec[:] = rvec
            pre.identity_products += 1
        else:
            pre.solve(rvec, zvec, cj)
        pending[0] = False

    import sksundae as sun  # here: the embedded driver does not need its Python layer
    return {"linsolver": "gmres", "krylov_dim": 10,
            "precond": sun.ida.IDAPrecond(None, psolve),
            "jactimes": sun.ida.IDAJacTimes(None, jtimes)}, pre



#: state-sized temporaries the set-up (tolerances, path, preconditioner) frees, about
_SETUP_STATE_VECTORS = 8


def _atol_vector(asm: Assembly, rtol: float, atol: float | None) -> np.ndarray:
    """IDA's absolute tolerance per unknown: ``atol``, or ``rtol`` times the scene's
    own magnitudes (displacements and each arm's ``Q`` separately)."""
    if atol is not None:
        return np.full(asm.n_y, float(atol))
    u_scale, q_scale = tolerance_scales(asm, keep_step=restart_keep(asm) > 0.0)
    per_q = rtol * q_scale if asm.blocks is not None else np.tile(rtol * q_scale, asm.n_links)
    parts = [np.full(asm.n_free, rtol * u_scale), per_q]
    if asm.n_v:  # velocities: the speed of each massed dof (solvers/inertia.py)
        parts.append(rtol * velocity_scales(asm, u_scale))
    return np.concatenate(parts)


#: The consistent restart's Newton for links whose tangent changes with the state: a
#: chord iteration that keeps its tangent while each update is at most this fraction of
#: the previous one (:func:`~.newton.damped_newton`'s ``keep``), to the same round-off
#: tolerance, and ``y'`` by iterative refinement with that tangent off the band.  A
#: factorization costs tens of solves and residuals on the supernodal sparse Cholesky
#: (at 20^3) and several on the band (M3; docs/developer.md has both), while a chord
#: iteration that contracts a hundredfold costs one residual and one solve: on M3's
#: restart from the loaded state 2 factorizations and 9 iterations against Newton's 5
#: and 5 (1 and 7 from :func:`_jump_guess`'s start).  There the refinement of ``y'``
#: would take about 8 steps, more than one band factorization costs, so the band
#: factorizes the tangent at the converged state for it instead
#: (:func:`_refinement_pays`).
RESTART_KEEP = 0.1


def restart_keep(asm: Assembly) -> float:
    """:func:`~.newton.damped_newton`'s ``keep`` for this assembly's restarts: ``0``
    (Newton) where the tangent is constant (factorized once) or there is nothing to
    solve, else :data:`RESTART_KEEP`."""
    if asm.kernels.constant_stiffness or asm.n_free == 0:
        return 0.0
    return RESTART_KEEP


def _jump_guess(asm: Assembly, x: np.ndarray, Q: np.ndarray, value, jumps: dict,
                guess: bool = True, counts: NewtonCounts | None = None) -> np.ndarray:
    """Where a restart's chord Newton starts (links whose tangent changes): ``x``, or ``x``
    plus the last restart's jump in ``x`` scaled to this jump (superposition, exact for
    a linear network, where the instantaneous response is linear in the load's jump and
    independent of the state), when that start's residual is smaller.  The scale is the
    least-squares ratio of the residual the jump leaves at ``x`` to the one the last
    jump left at its start (each the load's jump times the same force vector, for
    scalar loads).  On the 20^3 Green lattice's unloading at 40 s the first correction
    from the guess is 6 % of the jump, and the chord Newton converges with the one
    tangent factorized there instead of refreshing it (two factorizations of 0.3 s); on
    M3's (the 20 x 20 lattice, band Cholesky) it takes one factorization and 7
    iterations instead of 2 and 9.  ``jumps`` (the solve's) holds the last restart's
    starting residual and jump, and takes this one's (:func:`_restart`); ``guess``
    False only records the residual.  The guess only chooses where the Newton starts:
    it converges to the same round-off tolerance (on the 20^3 lattice the response
    agrees to 1e-16 with the same steps).  ``counts`` counts the residuals."""
    counts = NewtonCounts() if counts is None else counts
    counts.residual_evals += 1
    R = asm.equilibrium_residual(x, Q, value)
    jumps["start"] = R
    if not guess or "dx" not in jumps:
        return x
    R0 = jumps["R0"]
    den = float(R0 @ R0)
    if not den > 0.0:
        return x
    start = x + (float(R @ R0) / den) * jumps["dx"]
    counts.residual_evals += 1
    Rs = asm.equilibrium_residual(start, Q, value)
    if not np.linalg.norm(Rs, np.inf) < np.linalg.norm(R, np.inf):  # also not finite
        return x
    return start


def _restart(asm: Assembly, x: np.ndarray, Q: np.ndarray, piece: Piece, rtol: float,
             atol: np.ndarray, counts: NewtonCounts, v: np.ndarray | None = None,
             jumps: dict | None = None):
    """The consistent state at a piece's start: ``Q`` carried over, ``x(t+)`` by Newton,
    ``y'`` from the equations, and the first step; returns ``(x, y0, yp0, h0)``.  With
    mass or damping, velocities ``v`` and the differential displacements are carried
    over too (:func:`~.inertia.dynamic_restart`).

    From rest (``x = 0``, ``Q = 0``: every solve's first piece), an assembly kept for
    the next solve of its scene (:meth:`Assembly.shared`) remembers ``(x, y')``, the
    residual it started from (:func:`_jump_guess`'s) and the Newton's counts by the
    load's value and rate there (and how the Newton ran: ``keep``
    and whether it had the tolerance scales' first update): a later solve starts from the
    same state whatever its tolerance, so it takes them, bit for bit, and counts what
    the first solve did.  (Not for constant stiffness: there the Newton's one solve is
    also where a solve first uses, and counts, the constant factorization.)"""
    zero = asm.__dict__.pop(ZERO_STATE_STEP, None)  # the tolerance scales' solve
    if asm.inertia is not None:
        return dynamic_restart(asm, x, Q, v, piece, rtol, atol, counts)
    t0 = piece.start
    keep = restart_keep(asm)
    value = load_at(piece, t0)
    at_rest = not np.any(x) and not np.any(Q)
    dx0 = None
    if zero is not None and keep and at_rest and np.array_equal(zero[0], value):
        dx0 = zero[1]  # the Newton starts where that solve was made: its first update
    memo = asm.__dict__.get("restart_memo") if keep and at_rest else None
    x_before = x
    recording = jumps is not None and keep
    if memo is None:
        if recording:  # (where the first update is known, nothing to guess)
            x = _jump_guess(asm, x, Q, value, jumps, guess=dx0 is None, counts=counts)
        x, yp0 = _equilibrium_and_rates(asm, x, Q, piece, value, keep, dx0, counts)
    else:
        key = (np.asarray(value, dtype=float).tobytes(),
               np.asarray(rate_at(piece, t0), dtype=float).tobytes(), keep, dx0 is not None)
        kept = memo.get(key)
        if kept is None:
            own, start = NewtonCounts(), {}
            # the starting residual too, for the next restart's guess (_jump_guess)
            _jump_guess(asm, x, Q, value, start, guess=False, counts=own)
            x, yp0 = _equilibrium_and_rates(asm, x, Q, piece, value, keep, dx0, own)
            kept = (x.copy(), yp0.copy(), own, start.get("start"))
            memo.put(key, kept)
        x, yp0 = kept[0].copy(), kept[1].copy()
        counts.add(kept[2])
        if recording and kept[3] is not None:
            jumps["start"] = kept[3].copy()
    start = jumps.pop("start", None) if recording else None
    if start is not None:
        jumps["R0"], jumps["dx"] = start, x - x_before
    y0 = np.concatenate([x, Q.reshape(-1)])
    return x, y0, yp0, _first_step(asm, y0, yp0, piece, rtol, atol)


def _equilibrium_and_rates(asm: Assembly, x: np.ndarray, Q: np.ndarray, piece: Piece,
                           value, keep: float, dx0: np.ndarray | None,
                           counts: NewtonCounts) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_restart`'s ``x(t+)`` (the Newton from ``x`` with ``keep`` and ``dx0``)
    and ``y'``."""
    t0 = piece.start
    x, lu, contraction = equilibrium(asm, x, Q, value, t0, counts, keep=keep,
                                     return_tangent=True, dx0=dx0)
    # keep 0: constant stiffness, whose one factorization is exact everywhere
    refine = keep and lu is not None and _refinement_pays(lu, contraction)
    yp0 = _consistent_rates(asm, x, Q, piece, t0, lu=lu if refine else None, counts=counts)
    if keep and asm._factorizer.sparse_cholesky:
        # the freed tangents and their temporaries, tens of MB each: back to the kernel
        del lu
        release_free_memory()
    return x, yp0


def _choose_path(asm: Assembly, linsolver: str, pieces) -> tuple[str, SchurPreconditioner | None,
                                                                    str | None]:
    """The linear-solver path to try first, its preconditioner (built once), and under
    ``"auto"`` why the embedded driver cannot run (``None`` when it can)."""
    if linsolver not in ("auto", "embedded"):
        return linsolver, None, None
    pre = SchurPreconditioner(asm)
    why_not = embedded_unavailable(asm, pre, pieces)
    if why_not is None:
        return "embedded", pre, None
    if linsolver == "embedded":
        raise ValueError(f"linsolver 'embedded' cannot run this scene: {why_not}")
    return _auto_fallback(asm), pre, why_not


def _auto_fallback(asm: Assembly) -> str:
    return "schur" if asm.n_free >= _AUTO_SCHUR_MIN_FREE else "sparse"


def solve_ida(scene: Scene, t_eval: np.ndarray, rtol: float, atol: float | None,
              linsolver: str = "auto", keep: Kept | None = None) -> Solution:
    """Integrate ``scene`` with IDA, one load piece at a time (:class:`~.driver.Driver`).

    Parameters
    ----------
    scene : Scene
    t_eval : ndarray
        Sorted output times in ``[0, scene.t_end]``.
    rtol : float
        Relative tolerance.
    atol : float or None
        Absolute tolerance; ``None`` scales ``rtol`` by the instantaneous linear
        response to the load's peak (displacements and each arm's ``Q`` separately).
    linsolver : {"auto", "embedded", "schur", "sparse"}
        ``"embedded"``: the compiled-callback driver (:mod:`.sundials.embedded`).
        ``"schur"``: GMRES preconditioned by the exact block elimination of ``Q``
        (:mod:`kelvinnet.solvers.schur`), factorizing only the displacement system.
        ``"sparse"``: SuperLU_MT on the whole system with the analytic CSC Jacobian.
        ``"auto"`` (default): the embedded driver where it can run (every load formula
        of :mod:`kelvinnet.model.loads`; not a load whose pieces are plain callables,
        nor a band too wide for non-affine links), else ``"schur"``
        from 64 free displacements and ``"sparse"`` below; ``stats.extra["linsolver"]``
        says which ran and ``stats.extra["embedded_unavailable"]`` or
        ``stats.extra["embedded_retry"]`` why not the embedded one.
    keep : Kept, optional
        What to keep at the outputs (:func:`kelvinnet.model.keep.resolve_keep`);
        default every field.
    """
    wall0 = time.perf_counter()
    asm = Assembly.shared(scene)
    drv = Driver(asm, t_eval, wall0, kept=keep)
    if asm.n_q == 0 and asm.inertia is None:  # with mass: IDA on x and v
        return drv.run(_Static())
    atol_vec = _atol_vector(asm, rtol, atol)
    path, pre, why_not = _choose_path(asm, linsolver, drv.pieces)
    # the set-up's freed temporaries, before IDA's vectors: a few state-sized ones
    release_free_memory(_SETUP_STATE_VECTORS * 8 * asm.n_y)
    extra = {} if why_not is None else {"embedded_unavailable": why_not}
    if path == "embedded":
        try:
            return drv.run(_Embedded(pre, rtol, atol_vec))
        except EmbeddedUnavailable as exc:  # failed in its set-up, before integrating
            if linsolver == "embedded":
                raise ValueError(f"linsolver 'embedded' cannot run this scene: {exc}") from None
            extra["embedded_unavailable"] = str(exc)
            path, drv = _auto_fallback(asm), Driver(asm, t_eval, wall0, kept=keep)
        except _NotPositiveDefinite as exc:
            if linsolver == "embedded":
                raise
            # "auto": the Krylov path factorizes it by SuperLU; a fresh run, recorded
            extra["embedded_retry"] = str(exc)
            path, drv = _auto_fallback(asm), Driver(asm, t_eval, wall0, kept=keep)
    return drv.run(_ScikitIDA(asm, path, pre, rtol, atol_vec, extra))


class _ScikitIDA(Method):
    """IDA through scikit-sundae: one solver per piece, outputs from its interpolant."""

    name = "ida"

    def __init__(self, asm: Assembly, linsolver: str, pre: SchurPreconditioner | None,
                 rtol: float, atol: np.ndarray, extra: dict) -> None:
        self.linsolver, self.rtol, self.atol = linsolver, rtol, atol
        self.label = f"ida/{linsolver}"
        self.extra = extra
        self.current = _PieceClock()
        self.counter = _StepCounter()
        self.options, self.pre = _linear_solver_options(asm, linsolver, self.current, pre)
        self.newton = NewtonCounts()
        self.nfev = self.njev = 0

    def begin(self, drv: Driver) -> None:
        asm = drv.asm
        counter, current_value = self.counter, self.current.value

        def resfn(t, y, yp, res):
            counter.see(t)
            asm.residual(y, yp, current_value(t), res)

        self.resfn = resfn
        self.x = np.zeros(asm.n_free)
        self.Q = asm.q_zeros()
        self.v = np.zeros(asm.n_v)

    def _make_solver(self, drv: Driver, first_step: float, budget: int) -> SafeIDA:
        # One solver per piece: scikit-sundae applies first_step only when a solver
        # is set up, and each piece needs its own (construction is cheap next to a
        # piece's integration; docs/developer.md).
        from .sundials.sksundae import SafeIDA  # scikit-sundae's Python layer, on first use
        with warnings.catch_warnings():
            # scikit-sundae always warns that its own sparse approximation is unused
            # when jacfn is given; that is the intent here.
            warnings.filterwarnings("ignore", message="Custom sparse Jacobian")
            return SafeIDA(  # sksundae.ida.IDA, safe to free and quiet on stdout
                self.resfn, rtol=self.rtol, atol=self.atol,
                algebraic_idx=drv.asm.algebraic_idx.tolist(),
                # IDA counts per output; the counter enforces the piece's budget (IDA's
                # limit is a backstop above it: the two counts may differ by a step)
                max_num_steps=2 * budget + 10, first_step=first_step, **self.options,
            )

    def advance(self, drv: Driver, span: Span) -> None:
        asm = drv.asm
        self.current.piece = span.piece
        self.x, y0, yp0, h0 = _restart(asm, self.x, self.Q, span.piece, self.rtol, self.atol,
                                       self.newton, self.v)
        drv.keep_state(span.at_start, y0)
        if span.stop == span.start:  # the closing piece: the right limit at t_end only
            return
        budget = step_budget(span.piece, MAX_NUM_STEPS)
        solver = self._make_solver(drv, h0, budget)
        # Each piece runs on its own clock (t - t0): after a breakpoint at 1e7 s the
        # first steps of a 1e-6 s relaxation time are far below the resolution of t.
        times, targets = span.local_times(drv.t_eval)
        self.counter.start(0.0, budget)
        y_end, nfev, njev = _integrate_piece(solver, y0, yp0, times, targets, span.piece,
                                             drv.keep_state)
        self.counter.finish()
        self.nfev += nfev
        self.njev += njev
        self.x, self.Q = asm.split(y_end)
        self.v = y_end[asm.n_free + asm.n_q:]

    def finish(self, drv: Driver) -> None:
        pre, newton, c = self.pre, self.newton, drv.tally
        c.steps = self.counter.accepted
        c.residual_evals = self.nfev
        # Each non-affine preconditioner setup evaluates the link Jacobian.
        evaluating = pre.setups if pre is not None and not pre.exact_for_any_cj else 0
        c.jacobian_evals = self.njev + evaluating + newton.factorizations
        c.factorizations = (pre.factorizations if pre else self.njev) + newton.factorizations
        c.extra.update(self.extra, linsolver=self.linsolver,
                       restart_newton_iterations=newton.iterations,
                       preconditioner_setups=pre.setups if pre else 0,
                       krylov_identity_products=getattr(pre, "identity_products", 0))
        if self.linsolver == "sparse":  # the full pattern exists only on that path
            c.extra["jacobian_nnz"] = drv.asm.nnz
        elif getattr(pre, "lu", None) is not None:  # banded Cholesky or SuperLU (factor.py)
            c.extra["schur_factorization"] = pre.lu.kind
        _report_choice(drv.asm, c.extra)


def _report_choice(asm: Assembly, extra: dict) -> None:
    """``extra["factorization_choice"]``: band or sparse Cholesky for the displacement
    system, and why (:meth:`DisplacementFactorizer.band_or_sparse`), where it was asked."""
    fac = asm.__dict__.get("_factorizer")
    choice = None if fac is None else fac._choice
    if choice is not None:
        extra["factorization_choice"] = ("band: " if choice[0] else "sparse: ") + choice[1]


class _NotPositiveDefinite(SolverError):
    """The embedded driver met a displacement system its factorizations without pivoting
    cannot factorize; "auto" reruns the scene on the Krylov path (recorded in the stats)."""


#: Whether the embedded driver carries IDA on across the continuous load boundaries of
#: a dynamic scene that :func:`~.inertia.join_unavailable` admits (``False``: a restart
#: at every piece, as on the scikit-sundae paths and before; for comparisons).
JOIN_CONTINUOUS = True
#: ... where the next piece is short: at most this many steps at the mean step size IDA
#: took over the previous piece.  A restart costs a roughly fixed number of steps (the
#: climb back from order one and a small first step), which dominates a piece of a few
#: steps; over a piece of many steps it costs little, and across a kink of the load's
#: rate IDA's history is not smooth.  The device under 240 linear samples of 1/60 s:
#: where its pieces took 1-16 steps, joining took 12-80 % fewer steps, mostly for a
#: smaller error; the heavily damped device at rtol 1e-8 and 1e-9, 24-33 steps per
#: piece, took about as many and was 1.5-2.3 times less accurate (BENCHMARKS.md).  The
#: previous piece's steps include a restart's climb, so this errs towards restarting.
JOIN_MAX_STEPS = 24


class _Embedded(Method):
    """IDA on the embedded driver (:mod:`kelvinnet.solvers.sundials.embedded`): the same
    pieces, consistent states and first steps as :class:`_ScikitIDA`; IDA's own
    counters.  Python runs once per piece.

    On a dynamic scene that :func:`~.inertia.join_unavailable` admits (mass or damping
    on every free dof), a piece whose load starts from the value the previous one ended
    at with a small kink (:func:`~.inertia.joins`) and that is short
    (:data:`JOIN_MAX_STEPS`) does not restart IDA: it carries on, with its order, step
    size and history, under the new piece's formula to the new stop time
    (:meth:`EmbeddedIDA.continue_piece`), on the clock of the last restart, as
    :class:`kelvinnet.Stepper` carries on across continuous frames.  ``stats.extra``
    counts those boundaries (``"joined"``; ``stats.restarts`` the others) and says why
    a dynamic scene joins none (``"join_unavailable"``).  Scenes without mass or
    damping restart at every piece, as before.
    """

    name, label = "ida", "ida/embedded"

    def __init__(self, pre: SchurPreconditioner, rtol: float, atol: np.ndarray) -> None:
        self.pre, self.rtol, self.atol = pre, rtol, atol
        self.newton = NewtonCounts()
        self.totals: dict[str, int] = {}
        self.ida = None

    def begin(self, drv: Driver) -> None:
        asm = drv.asm
        self.jumps: dict = {}  # the restarts' starting guess (_jump_guess)
        self.ida = EmbeddedIDA(asm, self.pre, self.rtol, self.atol)
        self.schur_kind = self.ida.schur_kind
        self.schur_reason = self.ida.schur_reason
        self.linear_solver = self.ida.linear_solver
        self.vector_ops = self.ida.vector_ops
        self.compiled_code = self.ida.compiled_code
        self.x = np.zeros(asm.n_free)
        self.Q = asm.q_zeros()
        self.v = np.zeros(asm.n_v)
        # joining continuous pieces (dynamic scenes only; None: never)
        self.join_off = None if asm.inertia is None else join_unavailable(asm)
        self.joined = 0
        self.previous = None   # the last piece integrated (None: nothing to join)
        self.origin = 0.0      # the global time of IDA's local zero (its last restart)
        self.since_init: dict[str, int] = {}  # IDA's counters at the last piece's end
        self.previous_steps = 0  # the steps IDA took over the last piece

    def _joins(self, drv: Driver, piece) -> bool:
        prev = self.previous
        if not (JOIN_CONTINUOUS and self.join_off is None and drv.asm.inertia is not None
                and prev is not None and piece.stop > piece.start):
            return False
        # the steps the piece would take at the previous piece's mean step size
        expected = (piece.stop - piece.start) * self.previous_steps / (prev.stop - prev.start)
        return expected <= JOIN_MAX_STEPS and joins(prev, piece, drv.asm.scene.load.peak)

    def advance(self, drv: Driver, span: Span) -> None:
        asm, ida = drv.asm, self.ida
        t0, t1 = span.start, span.stop
        join = self._joins(drv, span.piece)
        if join:  # the state IDA ended the last piece at: nothing jumps
            drv.keep_state(span.at_start, ida.y.copy())
            origin = self.origin
        else:
            self.x, y0, yp0, h0 = _restart(asm, self.x, self.Q, span.piece, self.rtol,
                                           self.atol, self.newton, self.v, self.jumps)
            if asm.inertia is None:
                drv.keep(span.at_start, self.x, asm.arm_sum(self.Q))
            else:  # with the velocities
                drv.keep_state(span.at_start, y0)
            origin = t0
        if t1 == t0:  # the closing piece: the right limit at t_end only
            return
        times, targets = span.local_times(drv.t_eval)
        affine = span.piece.affine
        load0, slope = affine if affine is not None else (0.0, 0.0)
        budget = step_budget(span.piece, MAX_NUM_STEPS)
        try:
            if join:
                # on the last restart's clock, t - origin (the old stop time is t0 - origin)
                times = np.append(drv.t_eval[span.inner] - origin, t1 - origin)
                counts = ida.continue_piece(times, load0 - slope * (t0 - origin), slope,
                                            drv.outputs, targets, max_steps=budget,
                                            origin=origin,
                                            piece=None if affine is not None else span.piece)
            else:
                counts = ida.run_piece(y0, yp0, h0, times, load0, slope, drv.outputs,
                                       targets, max_steps=budget,
                                       piece=None if affine is not None else span.piece)
        except IDAFailure as exc:
            t_fail = origin + exc.t_local
            too_much = exc.flag_name == "IDA_TOO_MUCH_WORK"
            raise SolverError(f"IDA failed at t={t_fail:.9g} (piece {t0:g}..{t1:g}): "
                              f"{exc.flag_name}"
                              + (f" (step budget of {budget} steps for this piece)"
                                 if too_much else ""), t_fail,
                              failure_reason(exc.flag_name)) from None
        except NotPositiveDefinite as exc:
            t_fail = origin + exc.t_local
            raise _NotPositiveDefinite(
                f"IDA failed at t={t_fail:.9g} (piece {t0:g}..{t1:g}): the displacement "
                "system is no longer positive definite (a limit point or loss of "
                "stability), which the embedded driver's Cholesky factorizations (no "
                "pivoting) cannot factorize; linsolver='schur' factorizes it by SuperLU", t_fail,
                FailureReason.NOT_POSITIVE_DEFINITE) from None
        if join:
            self.joined += 1
            base = self.since_init
        else:
            base = {}
        for k, v in counts.items():  # IDA counts from its last (re-)initialization
            self.totals[k] = self.totals.get(k, 0) + v - base.get(k, 0)
        self.previous_steps = counts["steps"] - base.get("steps", 0)
        self.since_init = counts
        self.previous, self.origin = span.piece, origin
        self.x = ida.y[: asm.n_free].copy()
        self.Q = asm.split(ida.y)[1].copy()
        self.v = ida.y[asm.n_free + asm.n_q:].copy()

    def close(self) -> None:
        if self.ida is not None:
            self.ida.close()
            self.ida = None

    def finish(self, drv: Driver) -> None:
        pre, newton, c, totals = self.pre, self.newton, drv.tally, dict(self.totals)
        affine = pre.exact_for_any_cj
        # IDA's linear-solver setups (the GMRES preconditioner's or the direct solve's),
        # and the direct solve's own refactorizations at a Newton iterate
        setups = totals.pop("linear_setups", 0) + totals.get("direct_refreshes", 0)
        c.steps = totals.pop("steps", 0)
        c.residual_evals = totals.pop("residual_evals", 0)
        # Non-affine links: each setup evaluates the link Jacobian and refactorizes.
        c.jacobian_evals = (0 if affine else setups) + newton.factorizations
        c.factorizations = (pre.factorizations if affine else setups) + newton.factorizations
        c.extra.update(totals, linsolver="embedded", linear_setups=setups,
                       embedded_linear_solver=self.linear_solver,
                       restart_newton_iterations=newton.iterations,
                       schur_factorization=self.schur_kind, vector_ops=self.vector_ops,
                       compiled_code=self.compiled_code)
        if self.schur_reason is not None:
            c.extra["schur_factorization_reason"] = self.schur_reason
        if drv.asm.inertia is not None:
            c.joined = self.joined
            c.extra["joined"] = self.joined
            if self.join_off is not None:
                c.extra["join_unavailable"] = self.join_off
        _report_choice(drv.asm, c.extra)


class _Static(Method):
    """A purely elastic scene has no memory: equilibrium at each output time."""

    name, label = "ida", "ida/static"

    def begin(self, drv: Driver) -> None:
        self.newton = NewtonCounts()
        self.x = np.zeros(drv.asm.n_free)

    def advance(self, drv: Driver, span: Span) -> None:
        asm, Q = drv.asm, np.zeros((drv.asm.n_links, 0))
        for k in span.index:
            t = float(drv.t_eval[k])
            self.x = equilibrium(asm, self.x, Q, load_at(span.piece, t), t, self.newton)
            drv.keep(k, self.x, 0.0)

    def finish(self, drv: Driver) -> None:
        c, newton = drv.tally, self.newton
        c.residual_evals = newton.residual_evals
        c.jacobian_evals = c.factorizations = newton.factorizations
        c.extra.update(newton_iterations=newton.iterations, static=True)
