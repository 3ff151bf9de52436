"""Exact block elimination of the internal variables: the preconditioner of the Krylov path.

The Newton matrix of the DAE is

    J = [[K_xx, K_xq], [K_qx, D_q]],   D_q = diag(1 + cj tau_n)  (one entry per Q),

with ``K_xq = dR_x/dQ_n = dr/dS`` (the same for every arm) and
``K_qx = -gamma_n dsigma_e/dx``.  Eliminating ``Q`` leaves the Schur complement

    S = K_xx - K_xq D_q^-1 K_qx = K_xx + beta(cj) (dr/dS)(dsigma_e/dd)^T per link,
    beta(cj) = sum_n gamma_n / (1 + cj tau_n),

which has exactly the sparsity of ``K_xx`` (two unknowns per node in 2-D, one in 1-D):
the consistent "algorithmic tangent" of the viscoelastic links.  Factorizing ``S``
(SuperLU via scipy) and back-substituting solves ``J z = r`` exactly (the two
elimination passes over the links are compiled: :mod:`kelvinnet.compiled`), so GMRES
converges in one iteration while IDA's ``cj`` is unchanged and in a few after.

When the links are affine (linear strain, quadratic energy) the correction term is a
fixed multiple of the stiffness block, ``(dr/dS)(dsigma_e/dd)^T = c dr/dd`` with one
``c`` for every link (``c = -1``: ``r = (sigma_e - S) n``), so that
``S(cj) = (1 + c beta(cj)) K_xx`` for *every* ``cj``.  Then ``K_xx`` is factorized
once per solve and each setup only rescales: IDA's ``cj`` changes every few steps,
and each change would otherwise cost a factorization.  The proportionality is checked
numerically on the actual links, never assumed from the strain measure's name.

With mass or damping (:mod:`kelvinnet.assembly.inertia`) the kinematic rows give
``z_v = cj z_x - r_v`` on each massed dof, and eliminating ``v`` too adds
``cj^2 m + cj c`` (``cj c`` on a massless damped dof) to the diagonal of ``S`` and
``(cj m + c) r_v`` to its right side: the same sparsity, still symmetric positive
definite.  That diagonal is not proportional to ``K_xx``, so the fixed-ratio shortcut
does not apply and every setup refactorizes.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sps

from ..assembly import Assembly
from ..assembly.compiled import schur_expand, schur_reduce
from .newton import tangent_lu

__all__ = ["SchurPreconditioner"]


class SchurPreconditioner:
    """Setup at ``(y, cj, value)``; then :meth:`solve` applies ``J^-1`` exactly."""

    def __init__(self, asm: Assembly) -> None:
        self.asm = asm
        self._w = np.empty(asm.n_links * asm.N)
        self._rhs = np.empty(asm.n_free)
        self.setups = 0
        self.factorizations = 0
        self.scale = 1.0
        self.cj = None  # the cj that D_q and the scale were last set for
        self._fixed_ratio = None  # c when S(cj) = (1 + c beta(cj)) K_xx for all cj
        self._diag_pos = None  # data positions of S's diagonal (mass and damping only)
        if asm.kernels.constant_stiffness and asm.inertia is None:
            parts = asm.link_jacobian(np.zeros(asm.n_y), 0.0)
            ratio = _correction_ratio(asm, parts)
            if ratio is not None:
                self._keep_link_derivatives(parts)
                # (through tangent_lu: a singular K_xx is a SolverError naming the motion)
                self.lu = tangent_lu(asm, np.zeros(asm.n_free), np.zeros((asm.n_links, asm.N)),
                                     0.0)
                self.factorizations += 1
                self._fixed_ratio = ratio

    def _keep_link_derivatives(self, parts: list[np.ndarray]) -> None:
        """The per-link derivatives behind the two off-diagonal blocks:
        ``K_xq = dr/dS`` (the same for every arm) and ``K_qx = -gamma_n dsigma_e/dd``,
        applied link by link in the two elimination passes around the factorized ``S``."""
        _, f_dS, sig_dd = self.asm.split_link_jacobian(parts)
        self.f_dS, self.sig_dd = (np.ascontiguousarray(v, dtype=float) for v in (f_dS, sig_dd))

    def schur(self, y: np.ndarray, cj: float, value: float) -> sps.csc_matrix:
        """``S(cj)`` at state ``y``; also keeps what :meth:`solve` needs."""
        asm = self.asm
        parts = asm.link_jacobian(y, value)
        self._keep_link_derivatives(parts)
        self._set_dq(cj)
        S = asm.displacement_matrix(parts, beta=self.beta)
        if asm.inertia is not None:
            self.cj = cj
            if self._diag_pos is None:
                self._diag_pos = _diagonal_positions(S)
            S.data[self._diag_pos] += asm.inertia.displacement_diagonal(cj, asm.n_free)
        return S

    @property
    def exact_for_any_cj(self) -> bool:
        """True when :meth:`solve` can apply ``J(cj)^-1`` exactly at any ``cj`` with no
        new setup (affine links: only the scale and ``D_q`` depend on ``cj``)."""
        return self._fixed_ratio is not None

    def _set_dq(self, cj: float) -> None:
        """``D_q = 1 + cj tau_n``, ``beta(cj) = sum_n gamma_n / D_q`` and the two per-arm
        factors the solve multiplies by."""
        self.dq = 1.0 + cj * self.asm.taus
        self.beta = float(np.sum(self.asm.gammas / self.dq))
        self._inv_dq = 1.0 / self.dq
        self._gamma_inv_dq = self.asm.gammas * self._inv_dq

    def _set_cj(self, cj: float) -> None:
        self.cj = cj
        self._set_dq(cj)
        self.scale = 1.0 + self._fixed_ratio * self.beta

    def setup(self, y: np.ndarray, cj: float, value: float) -> None:
        self.setups += 1
        if self._fixed_ratio is not None:
            self._set_cj(cj)
            return
        self.lu = self.asm.factorize(self.schur(y, cj, value))
        self.factorizations += 1

    def solve(self, r: np.ndarray, out: np.ndarray, cj: float | None = None) -> None:
        """``out = J^-1 r`` with ``J`` as of the last :meth:`setup`; on the
        :attr:`exact_for_any_cj` path, at ``cj`` when it is given."""
        if cj is not None and self._fixed_ratio is not None and cj != self.cj:
            self._set_cj(cj)
        asm = self.asm
        schur_reduce(r, asm.n_free, asm.N, self._inv_dq, self.f_dS, asm.a, asm.b, asm.dim,
                     asm.y_of_dof, self._w, self._rhs)
        inr = asm.inertia
        if inr is not None and inr.n_v:  # eliminate v: r_x += (cj m + c) r_v
            self._rhs[inr.massed] += (self.cj * inr.m + inr.c_massed) * r[inr.v_rows]
        z_x = self.lu.solve(self._rhs)
        if self.scale != 1.0:
            z_x /= self.scale
        schur_expand(z_x, asm.n_free, asm.N, self._gamma_inv_dq, self.sig_dd, asm.a, asm.b,
                     asm.dim, asm.y_of_dof, self._w, out)
        if inr is not None and inr.n_v:
            out[inr.v_rows] = self.cj * z_x[inr.massed] - r[inr.v_rows]


def _diagonal_positions(S: sps.csc_matrix) -> np.ndarray:
    """Index into ``S.data`` of each diagonal entry (every free dof has one: its own
    links' stiffness)."""
    cols = np.repeat(np.arange(S.shape[1]), np.diff(S.indptr))
    pos = np.flatnonzero(S.indices == cols)
    if pos.size != S.shape[0]:
        raise ValueError("the displacement system lacks a diagonal entry")
    return pos


def _correction_ratio(asm: Assembly, parts: list[np.ndarray],
                      rtol: float = 1e-13) -> float | None:
    """``c`` with ``(dr/dS)(dsigma_e/dd)^T = c dr/dd`` on every link, or ``None``."""
    local, f_dS, sig_dd = asm.split_link_jacobian(parts)
    corr = f_dS[:, None, :] * sig_dd[None, :, :]
    scale = float(np.sum(local * local))
    if scale == 0.0:
        return None
    c = float(np.sum(corr * local)) / scale
    if np.max(np.abs(corr - c * local)) > rtol * max(np.max(np.abs(local)), np.max(np.abs(corr))):
        return None
    return c

