"""Scales shared by the solvers: the instantaneous linear response to the load's peak,
and the tolerance scales taken from it."""

from __future__ import annotations

import numpy as np

from ..assembly import Assembly
from ..model.loads import Piece
from .newton import tangent_lu

__all__ = ["tolerance_scales", "linear_response", "scene_pieces", "step_budget", "load_at",
           "rate_at"]


def load_at(piece: Piece, t: float):
    """The load value at one time: a float for one load, a 1-D array (one number per
    group) for load groups (:class:`~kelvinnet.model.groups.GroupPiece`)."""
    v = piece.value(t)
    return float(v) if np.ndim(v) == 0 else v


def rate_at(piece: Piece, t: float):
    """The load rate at one time (as :func:`load_at`)."""
    v = piece.rate(t)
    return float(v) if np.ndim(v) == 0 else v


#: Where :func:`linear_response` leaves ``(value, dx)`` in the assembly's ``__dict__``
#: when asked to (``keep_step``): the free displacements it solved for, which are the
#: first Newton update from the zero state under ``value`` (the tangent there solved with
#: minus the residual there), for the first restart's Newton, which starts there
#: (:func:`kelvinnet.solvers.ida._restart` takes it out).
ZERO_STATE_STEP = "_zero_state_step"


def linear_response(asm: Assembly, value: float, keep_step: bool = False) -> np.ndarray:
    """Full displacement of the instantaneous linearised response to load ``value``;
    ``keep_step`` leaves its free displacements at :data:`ZERO_STATE_STEP`."""
    Q = asm.q_zeros()
    x0 = np.zeros(asm.n_free)
    R = asm.equilibrium_residual(x0, Q, value)
    if not asm.n_free:
        return asm.displacements(np.concatenate([x0, Q.reshape(-1)]), value)
    x = tangent_lu(asm, x0, Q, value).solve(-R)
    if keep_step:
        asm.__dict__[ZERO_STATE_STEP] = (value, x.copy())
    return asm.displacements(np.concatenate([x, Q.reshape(-1)]), value)


def tolerance_scales(asm: Assembly, keep_step: bool = False) -> tuple[float, np.ndarray]:
    """Typical magnitudes ``(displacement, Q per arm)`` for absolute tolerances (``Q``
    per internal variable, ``n_q`` of them, for a multi-material assembly).

    Taken from the instantaneous linear response to the load's peak, so that
    ``atol = rtol * scale`` asks for the same relative accuracy whatever the units.
    ``keep_step``: as :func:`linear_response`'s.

    They depend on the scene alone: an assembly kept for the next solve of its scene
    (:meth:`Assembly.shared`, ``scales_memo``) remembers them, with the zero state's
    step, and a later solve takes the same numbers (and leaves the same step)."""
    memo = asm.__dict__.get("scales_memo")
    if memo is None:
        return _tolerance_scales(asm, keep_step)
    kept = memo.get(keep_step)
    if kept is None:
        u_scale, q_scale = _tolerance_scales(asm, keep_step)
        step = asm.__dict__.get(ZERO_STATE_STEP) if keep_step else None
        kept = (u_scale, q_scale.copy(), None if step is None else (step[0], step[1].copy()))
        memo.put(keep_step, kept)
    elif asm.kernels.constant_stiffness and asm.n_free:
        # as the linear response would: take the constant factorization into this
        # solve's assembly here, so that the solve counts it where a first solve does
        asm.constant_tangent_lu
    u_scale, q_scale, step = kept
    if step is not None:
        asm.__dict__[ZERO_STATE_STEP] = (step[0], step[1].copy())
    return u_scale, q_scale.copy()


def _tolerance_scales(asm: Assembly, keep_step: bool) -> tuple[float, np.ndarray]:
    peak = asm.scene.load.peak
    u = linear_response(asm, peak, keep_step)
    y = np.concatenate([u[asm.free_dofs], np.zeros(asm.n_q)])
    _, Q = asm.split(y)
    (e,) = asm.kernels.strain(*asm.link_args(u, Q))
    u_scale = float(np.max(np.abs(u))) or 1.0
    e_scale = float(np.max(np.abs(e))) or 1.0
    if asm.blocks is not None:
        return u_scale, asm.q_gamma * asm.q_modulus * e_scale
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
