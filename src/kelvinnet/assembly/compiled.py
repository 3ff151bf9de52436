"""Compiled (numba) linear algebra on the per-link derivatives: the block elimination of
the internal variables (Schur reduce/expand), an in-place band Cholesky, and the product
of :class:`kelvinnet.assembly.csr.CSR` with a matrix.

Nothing here depends on the link law; the law-specific loops are printed from sympy in
:mod:`kelvinnet.symbolic.loops`.
"""

from __future__ import annotations

import numba
import numpy as np

from ..cache import install
from .sparse_ldl import _call9  # void fn(void* x 9) at an address (Fortran LAPACK)

install()  # numba caches these under the user's cache directory (kelvinnet.cache)

__all__ = ["schur_reduce", "schur_expand", "link_coupling", "band_cholesky", "band_solve",
           "csr_matmat"]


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
    # coupling is shared.  The copy is a loop: a slice assignment compiles numba's
    # shape-mismatch error, whose message formatting cost about 3 s of an empty-cache
    # first solve (docs/developer.md).
    for i in range(nf):
        out[i] = z_x[i]
    for k in range(a.shape[0]):
        c = link_coupling(z_x, k, sig_dd, a, b, dim, y_of_dof)
        for n in range(N):
            out[nf + k * N + n] = w[k * N + n] + c * gamma_inv_dq[n]


# Indices of the band loops as unsigned integers: numba checks a signed index for a
# negative value and wraps it at every access, which kept the loops from running at the
# speed of their loads (docs/developer.md has the timings).  Each index is computed as
# a signed number and is never negative where it is read.
_u = numba.uint64


@numba.njit(cache=True)
def _band_entry(B, kd, i, r):
    """Entry ``(i, r)`` (``i <= r``) of :func:`band_cholesky`'s factor, from the
    finished entries before it in rows ``i`` and ``r``; ``False`` when it is the
    diagonal and not positive."""
    s = B[_u(r), _u(kd + i - r)]
    for p in range(max(0, r - kd, i - kd), i):
        s -= B[_u(i), _u(kd + p - i)] * B[_u(r), _u(kd + p - r)]
    if i < r:
        B[_u(r), _u(kd + i - r)] = s / B[_u(i), _u(kd)]
        return True
    if s > 0.0:
        B[_u(r), _u(kd)] = np.sqrt(s)
        return True
    return False


@numba.njit(cache=True)
def band_cholesky(B, kd):
    """In-place Cholesky ``A = U^T U`` of a symmetric band matrix stored by rows of ``B``:
    ``B[j, kd + i - j] = A[i, j]`` for ``j - kd <= i <= j`` (the transpose of LAPACK's
    upper band storage, so ``B.T`` goes to ``dpbtrs`` as it is).  Returns 0, or the
    1-based column at which ``A`` is not positive definite.

    The same operations as LAPACK's ``dpbtrf`` in a different order; written here
    because at half-bandwidths of a few dozen ``dpbtrf`` runs its unblocked code, which
    was slower than this compiled loop (timings in docs/developer.md).

    Each entry ``U[i, r]`` is ``(A[i, r] - sum_p U[p, i] U[p, r]) / U[i, i]``, summed
    over ``p`` in ascending order; one row's sum waits on each subtraction before the
    next, so a row at a time runs at the latency of a subtraction.  Four rows at a
    time share the loads of row ``i`` and run four independent sums, each still in
    ascending ``p``: every entry is computed by the same operations in the same order
    as one row at a time, so the factor is the same to the bit (and 1.6 times faster
    at the 20 x 20 lattice's half-bandwidth of 41)."""
    n = B.shape[0]
    for j in range(0, n, 4):
        m = min(j + 4, n)
        for i in range(max(0, j - kd), m):
            r_lo, r_hi = max(j, i), min(m, i + kd + 1)
            if i < j and r_lo == j and r_hi == j + 4:  # four entries (i, j..j+3)
                r0, r1, r2, r3 = j, j + 1, j + 2, j + 3
                lo1 = max(r1 - kd, i - kd, 0)
                lo2 = max(r2 - kd, i - kd, 0)
                lo3 = max(r3 - kd, i - kd, 0)
                s0 = B[_u(r0), _u(kd + i - r0)]
                s1 = B[_u(r1), _u(kd + i - r1)]
                s2 = B[_u(r2), _u(kd + i - r2)]
                s3 = B[_u(r3), _u(kd + i - r3)]
                for p in range(max(r0 - kd, i - kd, 0), lo3):  # the rows' first terms
                    u = B[_u(i), _u(kd + p - i)]
                    s0 -= u * B[_u(r0), _u(kd + p - r0)]
                    if p >= lo1:
                        s1 -= u * B[_u(r1), _u(kd + p - r1)]
                    if p >= lo2:
                        s2 -= u * B[_u(r2), _u(kd + p - r2)]
                for p in range(lo3, i):
                    u = B[_u(i), _u(kd + p - i)]
                    s0 -= u * B[_u(r0), _u(kd + p - r0)]
                    s1 -= u * B[_u(r1), _u(kd + p - r1)]
                    s2 -= u * B[_u(r2), _u(kd + p - r2)]
                    s3 -= u * B[_u(r3), _u(kd + p - r3)]
                pivot = B[_u(i), _u(kd)]
                B[_u(r0), _u(kd + i - r0)] = s0 / pivot
                B[_u(r1), _u(kd + i - r1)] = s1 / pivot
                B[_u(r2), _u(kd + i - r2)] = s2 / pivot
                B[_u(r3), _u(kd + i - r3)] = s3 / pivot
            else:  # inside the block of rows, near the band's edge or the end
                for r in range(r_lo, r_hi):
                    if not _band_entry(B, kd, i, r):
                        return r + 1
    return 0


@numba.njit(cache=True)
def band_solve(fn, factor, perm, ints, uplo, b, x, out):
    """``out = K^-1 b`` from ``P K P^T = U^T U`` (``factor``: ``U`` as an ``(n, kd + 1)``
    C-ordered array, LAPACK's upper band layout transposed; ``perm``: ``P``) by LAPACK's
    ``dpbtrs`` at the address ``fn``, every argument by reference (``ints``: int32
    ``n, kd, 1, kd + 1, n, info``; ``uplo``: ``"U"``); ``x`` is scratch.  Returns
    ``info``."""
    n = perm.shape[0]
    for i in range(n):
        x[i] = b[perm[i]]
    ints[5] = 0
    at = ints.ctypes.data
    _call9(fn, uplo.ctypes.data, at, at + 4, at + 8, factor.ctypes.data, at + 12,
           x.ctypes.data, at + 16, at + 20)
    for i in range(n):
        out[perm[i]] = x[i]
    return ints[5]


@numba.njit(cache=True)
def csr_matmat(data, indices, indptr, x, out):
    """``out = A x`` for ``A`` in CSR form and a matrix ``x``: each row's entries in
    storage order into zeros, as scipy's ``csr_matvecs`` does (the same bits), with no
    temporary of entries x columns."""
    m = x.shape[1]
    for i in range(indptr.shape[0] - 1):
        for k in range(m):
            out[i, k] = 0.0
        for jj in range(indptr[i], indptr[i + 1]):
            a, j = data[jj], indices[jj]
            for k in range(m):
                out[i, k] += a * x[j, k]
