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

from typing import TYPE_CHECKING

import numpy as np

from .. import native
from ..assembly import Assembly
from .newton import tangent_lu

if TYPE_CHECKING:
    import scipy.sparse as sps

__all__ = ["SchurPreconditioner"]


def _compiled(name: str):
    def build():
        from ..assembly import compiled  # here: it imports numba (import time)
        return getattr(compiled, name)
    return build


# The two elimination passes of :mod:`kelvinnet.assembly.compiled`, from their shared
# libraries when cached (:mod:`kelvinnet.native`): no numba in a process with its code
# cached.
schur_reduce = native.kernel("schur_reduce", (), "f8[:] i8 i8 f8[:] f8[:,:] i8[:] i8[:] i8 "
                             "i8[:] f8[:] f8[:]", "none", _compiled("schur_reduce"))
schur_expand = native.kernel("schur_expand", (), "f8[:] i8 i8 f8[:] f8[:,:] i8[:] i8[:] i8 "
                             "i8[:] f8[:] f8[:]", "none", _compiled("schur_expand"))


class SchurPreconditioner:
    """Setup at ``(y, cj, value)``; then :meth:`solve` applies ``J^-1`` exactly.

    For a multi-material assembly this is a :class:`BlockSchurPreconditioner`.
    """

    def __new__(cls, asm: Assembly):
        if cls is SchurPreconditioner and asm.blocks is not None:
            cls = BlockSchurPreconditioner
        return super().__new__(cls)

    def __init__(self, asm: Assembly) -> None:
        self.asm = asm
        self._w = np.empty(asm.n_q)
        self._rhs = np.empty(asm.n_free)
        self.setups = 0
        self.factorizations = 0
        self.scale = 1.0
        self.cj = None  # the cj that D_q and the scale were last set for
        self._fixed_ratio = None  # c when S(cj) = (1 + c beta(cj)) K_xx for all cj
        self._diag_pos = None  # data positions of S's diagonal (mass and damping only)
        if asm.kernels.constant_stiffness and asm.inertia is None:
            parts = asm.link_jacobian(np.zeros(asm.n_y), 0.0)
            ratio = self._ratio(parts)
            if ratio is not None:
                self._keep_link_derivatives(parts)
                # (through tangent_lu: a singular K_xx is a SolverError naming the motion)
                self.lu = tangent_lu(asm, np.zeros(asm.n_free), asm.q_zeros(), 0.0)
                self.factorizations += 1
                self._fixed_ratio = ratio

    def _ratio(self, parts: list[np.ndarray]) -> float | None:
        return _correction_ratio(self.asm, parts)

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


class BlockSchurPreconditioner(SchurPreconditioner):
    """The same elimination for links of several materials (flat ``Q``, one ``tau_n``
    and ``gamma_n`` per internal variable, ``beta(cj)`` per link).  The affine
    "fixed ratio" path applies only when every block has the same arms (then
    ``beta(cj)`` is one number); otherwise each setup factorizes ``S(cj)``."""

    def _ratio(self, parts: list[np.ndarray]) -> float | None:
        return _correction_ratio(self.asm, parts) if self.asm.shared_arms else None

    def _set_dq(self, cj: float) -> None:
        asm = self.asm
        self.dq = 1.0 + cj * asm.q_tau
        self._inv_dq = 1.0 / self.dq
        self._gamma_inv_dq = asm.q_gamma * self._inv_dq
        beta = np.bincount(asm.q_link, self._gamma_inv_dq, minlength=asm.n_links)
        # shared arms: every link's beta is the same number (the fixed-ratio scale)
        self.beta = float(beta[0]) if self._shared else beta

    @property
    def _shared(self) -> bool:
        return self.asm.shared_arms

    def solve(self, r: np.ndarray, out: np.ndarray, cj: float | None = None) -> None:
        if cj is not None and self._fixed_ratio is not None and cj != self.cj:
            self._set_cj(cj)
        asm = self.asm
        nf, nq = asm.n_free, asm.n_q
        w = r[nf: nf + nq] * self._inv_dq
        T = np.bincount(asm.q_link, w, minlength=asm.n_links)
        rhs = r[:nf] - asm.scatter_free @ (self.f_dS * T).T.reshape(-1)
        inr = asm.inertia
        if inr is not None and inr.n_v:  # eliminate v: r_x += (cj m + c) r_v
            rhs[inr.massed] += (self.cj * inr.m + inr.c_massed) * r[inr.v_rows]
        z_x = self.lu.solve(rhs)
        if self.scale != 1.0:
            z_x = z_x / self.scale
        z = np.zeros(asm.n_nodes * asm.dim)
        z[asm.free_dofs] = z_x
        d = (asm.gather_full @ z).reshape(asm.n_links, asm.dim)
        c = np.einsum("ik,ki->k", self.sig_dd, d)
        out[:nf] = z_x
        out[nf: nf + nq] = w + c[asm.q_link] * self._gamma_inv_dq
        if inr is not None and inr.n_v:
            out[inr.v_rows] = self.cj * z_x[inr.massed] - r[inr.v_rows]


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

