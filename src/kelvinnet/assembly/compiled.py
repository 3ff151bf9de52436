"""Compiled (numba) linear algebra on the per-link derivatives: the block elimination of
the internal variables (Schur reduce/expand) and an in-place band Cholesky.

Nothing here depends on the link law; the law-specific loops are printed from sympy in
:mod:`kelvinnet.symbolic.loops`.
"""

from __future__ import annotations

import numba
import numpy as np

from ..cache import install

install()  # numba caches these under the user's cache directory (kelvinnet.cache)

__all__ = ["schur_reduce", "schur_expand", "link_coupling", "band_cholesky"]


@numba.njit(cache=True)
def schur_reduce(r, nf, N, inv_dq, f_dS, a, b, dim, y_of_dof, w, rhs):
    """``w = D_q^-1 r_q`` and ``rhs = r_x - K_xq (sum_n w_n)`` (block elimination of Q);
    ``inv_dq = 1 / (1 + cj tau_n)``."""
    # The same operations in the same order as the plain form (bit for bit); the copy
    # as a loop, the scaled arm in a local and the dof offsets hoisted cost a third
    # less on the 20 x 20 lattice (docs/developer.md).
    for i in range(nf):
        rhs[i] = r[i]
    for k in range(a.shape[0]):
        base = k * N
        t = 0.0
        for n in range(N):
            v = r[nf + base + n] * inv_dq[n]
            w[base + n] = v
            t += v
        bk, ak = b[k] * dim, a[k] * dim
        for i in range(dim):
            f = f_dS[i, k] * t
            j = y_of_dof[bk + i]
            if j >= 0:
                rhs[j] -= f
            j = y_of_dof[ak + i]
            if j >= 0:
                rhs[j] += f


@numba.njit(cache=True, inline="always")
def link_coupling(z_x, k, sig_dd, a, b, dim, y_of_dof):
    """``sum_i dsigma_e/dd_i (z_b - z_a)_i`` over link ``k``'s free dofs: what
    ``K_qx z_x`` is for each of the link's internal variables, but for ``-gamma``.
    Inlined into the numba IR of its callers (their machine code is as if written
    there)."""
    c = 0.0
    for i in range(dim):
        j = y_of_dof[b[k] * dim + i]
        if j >= 0:
            c += sig_dd[i, k] * z_x[j]
        j = y_of_dof[a[k] * dim + i]
        if j >= 0:
            c -= sig_dd[i, k] * z_x[j]
    return c


@numba.njit(cache=True)
def schur_expand(z_x, nf, N, gamma_inv_dq, sig_dd, a, b, dim, y_of_dof, w, out):
    """``out = [z_x, w - D_q^-1 K_qx z_x]`` with ``K_qx = -gamma_n dsigma_e/dx``;
    ``gamma_inv_dq = gamma_n / (1 + cj tau_n)``."""
    # One material: link k's Q at a fixed stride (nf + k N + n) and one gamma D_q^-1
    # per arm.  Several materials (callbacks.block_expand) put Q per link and gamma per
    # variable; one loop for both would read those index arrays here too, so only the
    # coupling is shared.
    out[:nf] = z_x
    for k in range(a.shape[0]):
        c = link_coupling(z_x, k, sig_dd, a, b, dim, y_of_dof)
        for n in range(N):
            out[nf + k * N + n] = w[k * N + n] + c * gamma_inv_dq[n]


@numba.njit(cache=True)
def band_cholesky(B, kd):
    """In-place Cholesky ``A = U^T U`` of a symmetric band matrix stored by rows of ``B``:
    ``B[j, kd + i - j] = A[i, j]`` for ``j - kd <= i <= j`` (the transpose of LAPACK's
    upper band storage, so ``B.T`` goes to ``dpbtrs`` as it is).  Returns 0, or the
    1-based column at which ``A`` is not positive definite.

    The same operations as LAPACK's ``dpbtrf`` in a different order; written here
    because at half-bandwidths of a few dozen ``dpbtrf`` runs its unblocked code, which
    was slower than this compiled loop (timings in docs/developer.md)."""
    n = B.shape[0]
    for j in range(n):
        i0 = max(0, j - kd)
        for i in range(i0, j + 1):
            s = B[j, kd + i - j]
            for p in range(max(i0, i - kd), i):
                s -= B[i, kd + p - i] * B[j, kd + p - j]
            if i < j:
                B[j, kd + i - j] = s / B[i, kd]
            elif s > 0.0:
                B[j, kd] = np.sqrt(s)
            else:
                return j + 1
    return 0
