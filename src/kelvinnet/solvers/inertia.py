"""IDA's consistent restart, rates, first step and tolerances for scenes with mass or
damping (the rows of :mod:`kelvinnet.assembly.inertia`; DESIGN.md 9.3).

At a breakpoint ``Q`` cannot jump (as without mass), and neither can the displacement
of a massed or damped dof nor a velocity: under a force jump only the *massless
undamped* displacements (the algebraic unknowns) jump, re-solved by Newton with the
differential ones held.  Prescribed dofs carry no mass, so a prescribed displacement
jump moves the prescribed dofs and, through the links, the algebraic ones at once,
while the massed and damped dofs follow continuously: nothing new to do there.
Rates: ``x' = v`` on a massed dof, ``v'`` from its equation of motion, ``x'`` from
``c x' = F - f_int`` on a massless damped one, ``Q'`` from its ODE, and ``x'`` of the
algebraic dofs from the differentiated equilibrium with the others' rates given.
"""

from __future__ import annotations

import numpy as np

from ..assembly import Assembly
from ..model.loads import Piece
from .common import load_at, rate_at
from .newton import NewtonCounts, damped_newton, stiffness

__all__ = ["dynamic_restart", "dynamic_rates", "dynamic_first_step", "velocity_scales",
           "join_unavailable", "joins", "JOIN_TOLERANCE", "JOIN_KINK"]

#: :func:`joins`: the largest difference between a boundary's two load values, relative
#: to the load's peak, that is no jump (the round-off of evaluating one linear table
#: interval's formula at the next sample, a few ulps; a jump that small moves nothing
#: an error test at any rtol sees).
JOIN_TOLERANCE = 64 * float(np.finfo(float).eps)


def join_unavailable(asm: Assembly) -> str | None:
    """Why :func:`kelvinnet.solve` on the embedded driver restarts IDA at every load
    piece of this dynamic scene, even where the load is continuous (``None``: it carries
    on across those boundaries, :func:`joins`).

    Across a boundary where the load's value is continuous (its slope or curvature may
    change), ``Q`` and every differential unknown keep a continuous first derivative:
    ``v' = (F - f_int - c v)/m``, ``x' = (F - f_int)/c`` on a massless damped dof and
    ``Q'`` depend on the load's value, not on its rate.  IDA can step on, with its
    order and step size, where a restart begins again at order one from a small first
    step at every sample (on the 20 x 20 lattice under a 600-sample linear table at rtol
    1e-6, 2.8 times the steps and nine times the error, BENCHMARKS.md).  Only the algebraic (massless
    undamped) displacements, which follow the load, have a kink in ``x'`` there, and
    ``kn.solve`` keeps them in IDA's error test (the :class:`kelvinnet.Stepper` leaves
    them out and can join anyway): with them in, IDA would resolve the kink by small
    steps and failed error tests, what the restart is for.  Measured with joining
    forced on a 5 x 5 lattice with algebraic, massed and damped nodes: fewer steps at
    rtol 1e-5 and 1e-6 only, from 1e-7 on 13-15 % more (330-480 error-test failures
    against 17-29) and a larger error.  So a scene joins only when no free dof is
    algebraic: mass or damping on every free dof.  Only the embedded
    driver joins; the scikit-sundae paths restart at every piece."""
    alg = asm.inertia.algebraic.size
    if alg:
        return (f"{alg} free degree(s) of freedom without mass or damping (algebraic, in "
                "the error test: their x' has a kink at every boundary)")
    return None


#: :func:`joins`: the largest kink IDA steps across, as the change of the load's rate
#: there times the next piece's length, relative to the load's peak: a history sampled
#: finely enough to be smooth (a kink of ``F'' dt^2``, some 1e-3 of the peak on a cosine
#: sampled 120 times per period), not a ramp that starts from a constant.  Across a
#: large kink BDF's history is far from the solution's and the error test lets part of
#: that through: the device with a ramp of the size of its peak after a constant, both
#: 0.25 s long, came out five times less accurate at rtol 1e-8 (5.8e-7 against 1.1e-7).
JOIN_KINK = 0.05


def joins(previous: Piece, piece: Piece, peak) -> bool:
    """Whether ``piece`` starts from the value ``previous`` ended at (every group's,
    under load groups), to :data:`JOIN_TOLERANCE` times the load's ``peak``, with a
    small kink (:data:`JOIN_KINK`): a finely sampled linear table, a pchip table's
    pieces, not a jump (an :class:`OnOff`'s switch, a staircase's step) nor a coarse
    protocol's corner."""
    t = piece.start
    if previous.stop != t:
        return False
    left = np.asarray(previous.value(t), dtype=float)
    right = np.asarray(piece.value(t), dtype=float)
    # per group: a force and a displacement group have their own units
    top = np.maximum(np.maximum(np.abs(np.asarray(peak, dtype=float)), np.abs(left)),
                     np.maximum(np.abs(right), np.finfo(float).tiny))
    if not np.all(np.abs(left - right) <= JOIN_TOLERANCE * top):
        return False
    kink = np.abs(np.asarray(piece.rate(t), dtype=float)
                  - np.asarray(previous.rate(t), dtype=float))
    return bool(np.all(kink * (piece.stop - piece.start) <= JOIN_KINK * top))


def _algebraic_lu(asm: Assembly, x: np.ndarray, Q: np.ndarray, value: float):
    """LU of the tangent restricted to the algebraic dofs (the others held)."""
    alg = asm.inertia.algebraic
    import scipy.sparse.linalg as spla  # here: scenes without mass never need it (import time)

    K = stiffness(asm, x, Q, value).tocsc()[alg][:, alg].tocsc()
    return spla.splu(K)


def _hold_equilibrium(asm: Assembly, x: np.ndarray, Q: np.ndarray, value: float, t: float,
                      counts: NewtonCounts) -> np.ndarray:
    """``x`` with its algebraic entries in equilibrium at ``(Q, value)`` and the
    differential ones held, by :func:`~.newton.damped_newton` to round-off."""
    alg = asm.inertia.algebraic
    x = np.array(x, dtype=float)
    if alg.size == 0:
        return x

    def full(xa):
        z = x.copy()
        z[alg] = xa
        return z

    def residual(xa):
        counts.residual_evals += 1
        return asm.equilibrium_residual(full(xa), Q, value)[alg]

    def factor(xa):
        counts.factorizations += 1
        return _algebraic_lu(asm, full(xa), Q, value)

    r_ref = asm.force_scale(value)
    x0 = x[alg]
    x[alg] = damped_newton(residual, factor, x0, t, tol=1e-13,
                           scale=max(float(np.linalg.norm(x, np.inf)), 1e-300),
                           r_ref=r_ref, counts=counts, max_iter=50,
                           who="Newton (restart of the massless dofs)")
    return x


def dynamic_rates(asm: Assembly, x: np.ndarray, Q: np.ndarray, v: np.ndarray,
                  piece: Piece, t: float, counts: NewtonCounts | None = None) -> np.ndarray:
    """``y'`` consistent with the DAE at ``(t, x, Q, v)`` (``x`` in equilibrium on the
    algebraic dofs); the factorization it makes is added to ``counts``."""
    inr, nf = asm.inertia, asm.n_free
    value, rate = load_at(piece, t), rate_at(piece, t)
    y = np.concatenate([x, Q.reshape(-1), v])
    (sigma,) = asm.kernels.stress(*asm.link_args(asm.displacements(y, value), Q))
    Qp = asm.q_rate(sigma, Q)
    R = asm.equilibrium_residual(x, Q, value)  # f_int - F on every free dof
    xp = np.zeros(nf)
    xp[inr.massed] = v
    vp = -(R[inr.massed] + inr.c_massed * v) / inr.m
    xp[inr.damped] = -R[inr.damped] / inr.c_damped
    alg = inr.algebraic
    if alg.size:
        # d/dt R_a = 0 with the differential rates given: K_aa x_a' = -(dR_a along
        # (x_d', Q', value')), by a central difference (it seeds IDA's predictor only)
        h = 1e-6
        Rp = asm.equilibrium_residual(x + h * xp, Q + h * Qp, value + h * rate)[alg]
        Rm = asm.equilibrium_residual(x - h * xp, Q - h * Qp, value - h * rate)[alg]
        xp[alg] = _algebraic_lu(asm, x, Q, value).solve(-(Rp - Rm) / (2 * h))
        if counts is not None:
            counts.factorizations += 1
    return np.concatenate([xp, Qp.reshape(-1), vp])


def dynamic_restart(asm: Assembly, x: np.ndarray, Q: np.ndarray, v: np.ndarray, piece: Piece,
                    rtol: float, atol: np.ndarray, counts: NewtonCounts):
    """The consistent state at a piece's start; returns ``(x, y0, yp0, h0)``."""
    t0 = piece.start
    x = _hold_equilibrium(asm, x, Q, load_at(piece, t0), t0, counts)
    y0 = np.concatenate([x, Q.reshape(-1), v])
    yp0 = dynamic_rates(asm, x, Q, v, piece, t0, counts)
    return x, y0, yp0, dynamic_first_step(asm, y0, yp0, piece, rtol, atol)


def dynamic_first_step(asm: Assembly, y0: np.ndarray, yp0: np.ndarray, piece: Piece,
                       rtol: float, atol: np.ndarray) -> float:
    """Initial step ``0.5 sqrt(2 / ||y''||)`` in IDA's weighted norm over the
    differential unknowns (``Q``, the massed and damped displacements, ``v``), as
    :func:`kelvinnet.solvers.ida._first_step` does for ``Q`` alone.  ``y''`` follows
    from differentiating the rate equations along ``(x', Q', value')`` by central
    differences: step sizing needs a few digits, and IDA still controls every step.

    A load that is not affine (a cosine, a pchip piece) drives the differential rows
    through ``value`` itself, not through its curvature: ``value'`` already enters
    ``y''`` (a mass's ``v''``), and ``value''`` only ``y'''``.  Its part of the first
    step's local error, ``h^3/6 ||y'''||`` (:func:`_load_jerk`), bounds the step by
    ``0.5 (6 / ||y'''||)^(1/3)``.  Not by ``sqrt(rtol)`` times the load's time scale
    as without mass, where ``x`` follows ``value`` and ``value''`` enters ``x''``: on
    a pchip piece (time scale its interval over ``2 pi``) that cap started every
    sample interval at 1.6e-4 of it at rtol 1e-6, and IDA spent some seven more steps
    per interval (15 against 8) growing back to the step its error test allows.  The
    cap remains for a piece where both derivatives vanish at its start."""
    inr, nf, nq = asm.inertia, asm.n_free, asm.n_q
    x, xp = y0[:nf], yp0[:nf]
    Q, Qp = asm.split(y0)[1], asm.split(yp0)[1]
    vp = yp0[nf + nq:]
    t0, h = piece.start, 1e-6
    value, rate = load_at(piece, t0), rate_at(piece, t0)

    def sigma(s: float) -> np.ndarray:
        u = asm.displacements(np.concatenate([x + s * xp, Q.reshape(-1)]), value + s * rate)
        return asm.kernels.stress(*asm.link_args(u, Q))[0]

    Qpp = asm.q_rate((sigma(h) - sigma(-h)) / (2 * h), Qp)
    dR = (asm.equilibrium_residual(x + h * xp, Q + h * Qp, value + h * rate)
          - asm.equilibrium_residual(x - h * xp, Q - h * Qp, value - h * rate)) / (2 * h)
    ypp = np.zeros_like(y0)
    ypp[nf: nf + nq] = Qpp.reshape(-1)
    ypp[inr.massed] = vp
    ypp[nf + nq:] = -(dR[inr.massed] + inr.c_massed * vp) / inr.m
    ypp[inr.damped] = -dR[inr.damped] / inr.c_damped
    weights = 1.0 / (rtol * np.abs(y0) + atol)
    curvature = float(np.max(np.abs(ypp) * weights, initial=0.0))
    cap = 0.1 * (piece.stop - piece.start)
    h0 = 0.5 * np.sqrt(2.0 / curvature) if np.isfinite(curvature) and curvature else np.inf
    if np.isfinite(piece.time_scale):
        jerk = _load_jerk(asm, y0, piece, weights)
        if np.isfinite(jerk) and jerk > 0.0:
            h0 = min(h0, 0.5 * (6.0 / jerk) ** (1.0 / 3.0))
        elif not np.isfinite(h0):  # nothing to size it by: within the load's time scale
            return min(cap, np.sqrt(rtol) * piece.time_scale)
    return min(h0, cap) if np.isfinite(h0) else 0.0


def _load_jerk(asm: Assembly, y0: np.ndarray, piece: Piece, weights: np.ndarray) -> float:
    """``||y'''||`` in IDA's weighted norm for the part the load's curvature drives:
    ``-dR/dvalue value''`` over ``m`` on a massed velocity, over ``c`` on a massless
    damped displacement (``value''`` by a central difference of the rate on the load's
    time scale, ``dR/dvalue`` by one along ``value''``: a few digits size a step)."""
    inr, nf, nq = asm.inertia, asm.n_free, asm.n_q
    t0, d = piece.start, 1e-4 * piece.time_scale
    accel = (np.asarray(rate_at(piece, t0 + d), dtype=float)
             - np.asarray(rate_at(piece, t0 - d), dtype=float)) / (2 * d)
    if not np.any(accel):
        return 0.0
    value = np.asarray(load_at(piece, t0), dtype=float)
    scale = max(float(np.max(np.abs(value))), float(np.max(asm.scene.load.peak)),
                np.finfo(float).tiny)
    s = 1e-6 * scale / float(np.max(np.abs(accel)))
    x, Q = y0[:nf], asm.split(y0)[1]
    if value.ndim == 0:
        value, accel = float(value), float(accel)
    dR = (asm.equilibrium_residual(x, Q, value + s * accel)
          - asm.equilibrium_residual(x, Q, value - s * accel)) / (2 * s)
    yppp = np.zeros_like(y0)
    yppp[nf + nq:] = -dR[inr.massed] / inr.m
    yppp[inr.damped] = -dR[inr.damped] / inr.c_damped
    return float(np.max(np.abs(yppp) * weights, initial=0.0))


def velocity_scales(asm: Assembly, u_scale: float) -> np.ndarray:
    """Typical speed of the massed dofs, for their absolute tolerance: ``u_scale / t_v``
    with ``t_v = sqrt(m/k) + c/k`` from Rayleigh quotients along the instantaneous
    linear response ``u`` to the load's peak (``k = u^T K u``, ``m = u^T M u``,
    ``c = u^T C u``, each over ``|u|_inf^2``).  That is ``u omega`` when underdamped and
    ``u k / c`` when overdamped, ``omega`` the frequency of the mode the load excites
    (the lowest, on a lattice under a uniform load), where one dof's own
    ``sqrt(k_ii/m_i)`` overstates it many times."""
    from .common import linear_response
    inr = asm.inertia
    u = linear_response(asm, asm.scene.load.peak)[asm.free_dofs]
    top = float(np.max(np.abs(u), initial=0.0))
    if top == 0.0:
        return np.full(inr.n_v, u_scale)
    u = u / top
    K = stiffness(asm, np.zeros(asm.n_free), asm.q_zeros(), 0.0)
    k = float(u @ (K @ u))
    w = u[inr.massed] ** 2
    m, c = float(w @ inr.m), float(w @ inr.c_massed)
    t_v = np.sqrt(m / k) + c / k if k > 0 else 0.0
    speed = u_scale / t_v if np.isfinite(t_v) and t_v > 0 else u_scale
    return np.full(inr.n_v, speed)
