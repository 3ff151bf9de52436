"""Exact block elimination of the internal variables: the preconditioner of the Krylov path.

The Newton matrix of the DAE is

    J = [[K_xx, K_xq], [K_qx, D_q]],   D_q = diag(1 + cj tau_n)  (one entry per Q),

with ``K_xq = dR_x/dQ_n = dr/dS`` (the same for every arm) and
``K_qx = -gamma_n dsigma_e/dx``.  Eliminating ``Q`` leaves the Schur complement

    S = K_xx - K_xq D_q^-1 K_qx = K_xx + beta(cj) (dr/dS)(dsigma_e/dd)^T per link,
    beta(cj) = sum_n gamma_n / (1 + cj tau_n),

which has exactly the sparsity of ``K_xx`` (two unknowns per node in 2-D, one in 1-D):
the consistent "algorithmic tangent" of the viscoelastic links.  Factorizing ``S``
(SuperLU via scipy) and back-substituting solves ``J z = r`` exactly, so GMRES
converges in one iteration while IDA's ``cj`` is unchanged and in a few after.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sps
import scipy.sparse.linalg as spla

from ..assembly import Assembly

__all__ = ["SchurPreconditioner"]


class SchurPreconditioner:
    """Setup at ``(y, cj, value)``; then :meth:`solve` applies ``J^-1`` exactly."""

    def __init__(self, asm: Assembly) -> None:
        self.asm = asm
        # Link relative displacement from a free-dof vector: d = G z (dim blocks).
        self._gather = asm.scatter_free.T.tocsr()
        self.setups = 0
        self.solves = 0

    def schur(self, y: np.ndarray, cj: float, value: float) -> sps.csc_matrix:
        """``S(cj)`` at state ``y``; also keeps what :meth:`solve` needs."""
        asm = self.asm
        dim = asm.dim
        parts = asm.link_jacobian(y, value)
        self.f_dS = np.array(parts[dim * dim: dim * dim + dim])          # (dim, nl)
        self.sig_dd = np.array(parts[dim * dim + dim:])                  # (dim, nl)
        self.dq = 1.0 + cj * asm.taus                                    # (N,)
        return asm.displacement_matrix(parts, beta=float(np.sum(asm.gammas / self.dq)))

    def setup(self, y: np.ndarray, cj: float, value: float) -> None:
        self.lu = spla.splu(self.schur(y, cj, value))
        self.setups += 1

    def solve(self, r: np.ndarray, out: np.ndarray) -> None:
        """``out = J^-1 r`` with ``J`` as of the last :meth:`setup`."""
        asm = self.asm
        nf, nl, N, dim = asm.n_free, asm.n_links, asm.N, asm.dim
        r_x, r_q = r[:nf], r[nf:].reshape(nl, N)
        w = r_q / self.dq                                   # D_q^-1 r_q
        # K_xq w: every arm of a link pushes the nodes through the same dr/dS.
        kxq_w = asm.scatter_free @ (self.f_dS * w.sum(axis=1)).T.reshape(-1)
        z_x = self.lu.solve(r_x - kxq_w)
        d = (self._gather @ z_x).reshape(nl, dim).T        # link relative displacement
        kqx_z = -asm.gammas * np.einsum("in,in->n", self.sig_dd, d)[:, None]
        out[:nf] = z_x
        out[nf:] = ((r_q - kqx_z) / self.dq).reshape(-1)
        self.solves += 1
