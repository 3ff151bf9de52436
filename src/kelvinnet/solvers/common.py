"""Pieces shared by the solvers: static equilibrium by Newton, tolerance scales,
and the split of output times over load pieces."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from ..assembly import Assembly
from ..assembly.factor import MECHANISM_RATIO, SingularMatrix, weakest_motion
from ..errors import FailureReason
from ..model.loads import Piece
from ..solution import SolverError

__all__ = ["equilibrium", "tolerance_scales", "outputs_per_piece", "scene_pieces", "step_budget",
           "NewtonStats"]


@dataclass
class NewtonStats:
    solves: int = 0
    iterations: int = 0
    factorizations: int = 0


def stiffness(asm: Assembly, x: np.ndarray, Q: np.ndarray, value: float):
    """Tangent stiffness ``dR_x/dx`` (CSC) at ``(x, Q)``."""
    return asm.displacement_matrix(asm.link_jacobian(np.concatenate([x, Q.reshape(-1)]), value))


def mechanism_hint(asm: Assembly, motion: np.ndarray, limit: int = 6) -> str:
    """Which free degrees of freedom carry the motion ``motion`` (one entry per free
    displacement): the nodes where it is largest, and how many take part."""
    big = np.flatnonzero(np.abs(motion) >= 0.5 * np.max(np.abs(motion)))
    big = big[np.argsort(-np.abs(motion[big]), kind="stable")]
    dofs = asm.free_dofs[big]
    axes = "xyz"
    names = [f"node {d // asm.dim}" + (f" {axes[d % asm.dim]}" if asm.dim > 1 else "")
             for d in dofs[:limit]]
    more = f" and {dofs.size - limit} more" if dofs.size > limit else ""
    return (f"the motion it cannot resist moves {dofs.size} free degree(s) of freedom: "
            f"{', '.join(names)}{more}")


def singular_tangent_error(asm: Assembly, t: float, motion: np.ndarray, ratio: float,
                           where: str = "") -> SolverError:
    """The :class:`SolverError` for a tangent stiffness singular at ``t``."""
    return SolverError(
        f"{where}singular tangent stiffness at t={t:.9g} (|K v| = {ratio:.1e} |K| for its "
        "weakest motion v): the network is a mechanism there, able to move without "
        f"straining any link (missing supports or links); {mechanism_hint(asm, motion)}",
        t, reason=FailureReason.SINGULAR)


def tangent_lu(asm: Assembly, x: np.ndarray, Q: np.ndarray, value: float,
               stats: NewtonStats | None = None, t: float = 0.0):
    """LU of the tangent stiffness at ``(x, Q)``; for affine links the assembly's one
    constant factorization (counted once, when it is made).  A singular tangent is a
    :class:`SolverError` (reason ``SINGULAR``) at ``t`` naming the weakest motion."""
    try:
        return _tangent_lu(asm, x, Q, value, stats)
    except SingularMatrix as exc:
        raise singular_tangent_error(asm, t, exc.motion, exc.ratio) from None


def _tangent_lu(asm, x, Q, value, stats):
    if asm.kernels.constant_stiffness:
        made = "constant_tangent_lu" not in asm.__dict__
        lu = asm.constant_tangent_lu
    else:
        made, lu = True, asm.factorize(stiffness(asm, x, Q, value))
    if stats is not None and made:
        stats.factorizations += 1
    return lu


def equilibrium(asm: Assembly, x0: np.ndarray, Q: np.ndarray, value: float, t: float,
                stats: NewtonStats | None = None, max_iter: int = 50) -> np.ndarray:
    """Solve ``R_x(x; Q, value) = 0`` for the free displacements by damped Newton.

    Converged when the Newton update is below ``1e-13`` of the displacement scale
    (after the residual has stopped falling), i.e. at round-off for the problem size.
    Raises :class:`SolverError` naming ``t`` and the residual norm on failure.
    """
    x = np.array(x0, dtype=float)
    R = asm.equilibrium_residual(x, Q, value)
    norm = np.linalg.norm(R, np.inf)
    # Absolute floors: the solution may be (near) zero, e.g. after a prescribed
    # displacement is released, where a purely relative test can never be met.
    x_ref = np.linalg.norm(x, np.inf)
    r_ref = max(norm, abs(value) * np.linalg.norm(asm.force_vector, np.inf))
    for it in range(1, max_iter + 1):
        lu = tangent_lu(asm, x, Q, value, stats, t=t)
        if stats is not None:
            stats.iterations += 1
        dx = lu.solve(-R)
        if not np.all(np.isfinite(dx)):
            raise_if_mechanism(asm, x, Q, value, t)
            raise SolverError(f"Newton at t={t:.6g}: non-finite update; residual norm {norm:.3e}",
                              t, reason=FailureReason.NON_FINITE)
        # At the round-off floor the residual cannot fall by the Armijo factor, so
        # backtracking would shrink a converged step forever: accept it first.
        if np.linalg.norm(dx, np.inf) <= 1e-13 * max(np.linalg.norm(x, np.inf), x_ref, 1e-300):
            x = x + dx
            break
        lam = 1.0
        while True:  # backtracking keeps large load jumps on nonlinear laws in range
            x_new = x + lam * dx
            R_new = asm.equilibrium_residual(x_new, Q, value)
            norm_new = np.linalg.norm(R_new, np.inf)
            if np.isfinite(norm_new) and (norm_new <= (1 - 1e-4 * lam) * norm or lam < 1e-3):
                break
            lam *= 0.5
        if lam < 1e-3 and norm <= 1e-10 * r_ref:
            # No descent left and the residual 1e10 below the load: the round-off floor
            # of the link-force sums.  Converged as far as the arithmetic allows.
            break
        x, R, norm = x_new, R_new, norm_new
        if norm <= 1e-15 * r_ref:
            break
    else:
        raise_if_mechanism(asm, x0, Q, value, t)
        raise SolverError(f"Newton at t={t:.6g} did not converge in {max_iter} iterations; "
                          f"residual norm {norm:.3e}", t, reason=FailureReason.NEWTON)
    if stats is not None:
        stats.solves += 1
    return x


def raise_if_mechanism(asm: Assembly, x: np.ndarray, Q: np.ndarray, value: float,
                        t: float) -> None:
    """After a failed Newton solve: if the tangent where it started is singular to
    working precision (a mechanism whose pivots are round-off, not exact zeros), say so.
    ``Q`` may be the arm sums alone (one column), as the fixed-step solvers keep them."""
    if Q.shape[1] != asm.N:  # only the sum enters the tangent: spread it over the arms
        Q = np.repeat(Q.sum(axis=1, keepdims=True) / max(asm.N, 1), asm.N, axis=1)
    with np.errstate(all="ignore"):
        K = stiffness(asm, x, Q, value)
        if not np.all(np.isfinite(K.data)):
            return
        ratio, motion = weakest_motion(K)
    if ratio < MECHANISM_RATIO:
        raise singular_tangent_error(asm, t, motion, ratio, where="Newton failed: ")


def linear_response(asm: Assembly, value: float) -> np.ndarray:
    """Full displacement of the instantaneous linearised response to load ``value``."""
    Q = np.zeros((asm.n_links, asm.N))
    x0 = np.zeros(asm.n_free)
    R = asm.equilibrium_residual(x0, Q, value)
    x = tangent_lu(asm, x0, Q, value, t=0.0).solve(-R) if asm.n_free else x0
    return asm.displacements(np.concatenate([x, Q.reshape(-1)]), value)


def tolerance_scales(asm: Assembly) -> tuple[float, np.ndarray]:
    """Typical magnitudes ``(displacement, Q per arm)`` for absolute tolerances.

    Taken from the instantaneous linear response to the load's peak, so that
    ``atol = rtol * scale`` asks for the same relative accuracy whatever the units.
    """
    peak = asm.scene.load.peak
    u = linear_response(asm, peak)
    y = np.concatenate([u[asm.free_dofs], np.zeros(asm.n_links * asm.N)])
    _, Q = asm.split(y)
    (e,) = asm.kernels.strain(*asm.link_args(u, Q))
    u_scale = float(np.max(np.abs(u))) or 1.0
    e_scale = float(np.max(np.abs(e))) or 1.0
    return u_scale, asm.gammas * asm.scene.spec.modulus * e_scale


def step_budget(piece: Piece, per_cycle: int) -> int:
    """Steps an adaptive integrator may take on ``piece``: ``per_cycle`` for an affine
    piece, and as many again for every cycle (``2 pi time_scale``) of a load with its
    own time scale.  The budget guards against runaway stepping and must not fail a
    well-posed run: it depends on the load, never on the output grid (IDA's own
    limit counts the steps between two outputs, so sparse outputs over a long cosine
    used to end a valid run)."""
    cycles = 0.0
    if np.isfinite(piece.time_scale):
        cycles = (piece.stop - piece.start) / (2 * np.pi * piece.time_scale)
    return int(min(per_cycle * (1.0 + np.ceil(cycles)), 2.0**60))


def scene_pieces(scene) -> list[Piece]:
    """The load pieces a solver integrates: those of ``[0, t_end]``, and a zero-length
    closing piece when the load jumps exactly at ``t_end`` (it owns the output at
    ``t_end``, which then reports the right limit like any breakpoint; a solver only
    re-equilibrates there, with ``Q`` carried over)."""
    pieces = scene.load.pieces(scene.t_end)
    closing = scene.load.closing_piece(scene.t_end)
    return pieces + [closing] if closing is not None else pieces


def outputs_per_piece(pieces: list[Piece], t_eval: np.ndarray) -> list[np.ndarray]:
    """Indices of ``t_eval`` owned by each piece: ``start <= t < stop``, the last
    piece also owning ``t_end``.  An output at a breakpoint reports the right limit."""
    owned = []
    for i, p in enumerate(pieces):
        last = i == len(pieces) - 1
        mask = (t_eval >= p.start) & ((t_eval <= p.stop) if last else (t_eval < p.stop))
        owned.append(np.flatnonzero(mask))
    return owned
