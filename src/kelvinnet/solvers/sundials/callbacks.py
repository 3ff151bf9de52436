"""The C callbacks of the embedded IDA driver (:mod:`kelvinnet.solvers.embedded`).

Everything here is numba code that SUNDIALS calls directly, or that calls SUNDIALS.
It sees the model only through one *parameter block*: an int64 array of sizes and
addresses (``P``, laid out by the ``_*`` slot constants below) with a small float64
block (``F``) for what changes during a solve (the piece's load formula, the ``cj`` the
elimination is set for).  The foreign functions it calls (N_VGetArrayPointer,
IDAGetCurrentCj, IDASolve, LAPACK's dpbtrs) are called through addresses held in the
block, never baked into the machine code, so that they are compiled once per machine
and cached on disk (``cache=True``, in the user's cache directory:
:mod:`kelvinnet.cache`).  The two that depend on the link law, the residual and the
setup of non-affine links (:func:`residual_callback`, :func:`setup_callback`), are printed
into a source file named by its hash, and cached the same way, around the link loops of
:mod:`kelvinnet.symbolic.loops`, which they import from the loops' own printed modules
(one compiled loop serves the Python side and the callback).

Nothing is compiled when this module is imported: each callback is compiled (or
loaded from the disk cache) on its first request, for one case (:func:`solve_callback`:
the linear solver, the factorization kind and the layout, constants at compile time),
so a scene compiles only the code it calls; the driver asks for its callbacks at
set-up (:func:`kelvinnet.solvers.sundials.embedded.factor_kind`).
"""

from __future__ import annotations

import inspect
import sys
from functools import lru_cache

import numba
import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic, overload

from ...assembly.compiled import band_cholesky, link_coupling, schur_expand, schur_reduce
from ...assembly.sparse_ldl import _call9, _voidptr, supernodal_factor, supernodal_solve
from ...cache import install, printed_module
from ...symbolic.loops import jacobian_loop, residual_loop
from .binding import DIRECT, IDA_ONE_STEP, IDA_TOO_MUCH_WORK, IDA_TSTOP_RETURN, MATRIX_EMBEDDED

# The parameter block's slots and codes, compiled in as constants.
from .layout import (  # noqa: F401 (the printed callbacks import them from here)
    _MEM, _FLOATS, _NF, _N, _NL, _DIM, _NDOF, _NPRE, _KD, _FORCE, _U, _FREE, _PRE, _A,
    _B, _D, _TAUS, _GAMMAS, _YOF, _FVEC, _FDS, _SIGDD, _W, _RHS, _INVDQ, _GINVDQ,
    _FACTOR, _PERM, _TMP, _LAPI, _UPLO, _KIND, _LP, _LI, _LX, _UP, _UI, _UX, _PERMR,
    _PERMC, _LNNZ, _UNNZ, _LOCAL, _NUP, _UFLAT, _SCP, _SCI, _SCX, _SCNNZ, _PIV,
    _FN_DATA, _FN_CJ, _FN_DPBTRS, _FN_SOLVE, _FN_DKY, _MAXSTEPS, _FN_CLOCK, _TIMESPEC,
    _SLICE_NS, _FORMULA, _CUBX, _CUBC, _CUBM, _LDLWORK, _FSIZE, _CJFIT, _FN_JAC,
    _FN_TIME, _FN_Y, _PTR, _NY, _NBLK, _BLKTAB, _QSTART, _QCOUNT, _QTAU, _QGAMMA, _NQ,
    _LBETA, _NG, _GINT, _GFLT, _GVAL, _PREGRP, _PRECOEF, _FNNZ, _FROW, _FGRP, _FCOEF,
    _NV, _VSTART, _MIDX, _MM, _MC, _MPOS, _NDAMP, _DIDX, _DC, _DPOS, _FN_LOAD, _NP, _BA,
    _BB, _BD, _BTAUS, _BGAMMAS, _BQ0, _BNL, _BN, _BLINKS, _BLOCAL, _BFDS, _BSIGDD, _BW,
    _GIW, _GC0, _GC1, _GT0, _GHA, _GHW, _GHP, _GHC, _GFW, _C0, _C1, _SIGN, _RATIO, _CJ,
    _SCALE, _CJOUT, _NOTPD, _T0, _HA, _HW, _HP, _HC, _CJ0, _S0, _CJIDA, _TLAST, _NLAST,
    _REFRESH, _TNOW, _REFRESHES, _NFL, _BAND, _LU, _LDL, _SPLDL, _AFFINE, _HARMONIC,
    _CUBIC, _LS_FAIL, PAUSED, CLOCK_MONOTONIC)

install()  # before the first cache=True decorator: the cache lives in the user's cache dir


# -- pointers ---------------------------------------------------------------------------
def _indirect(sig, void=False):
    """Codegen calling the function at address ``args[0]`` with the other arguments."""
    def codegen(context, builder, signature, args):
        ret = ir.VoidType() if void else context.get_value_type(sig.return_type)
        fnty = ir.FunctionType(ret, [context.get_value_type(a) for a in sig.args[1:]])
        out = builder.call(builder.inttoptr(args[0], fnty.as_pointer()), args[1:])
        return context.get_dummy_value() if void else out
    return codegen


@intrinsic
def _call_p_p(typingctx, fn, a):
    """``void* fn(void*)`` (N_VGetArrayPointer)."""
    sig = types.voidptr(types.int64, types.voidptr)
    return sig, _indirect(sig)


@intrinsic
def _call_i_pp(typingctx, fn, a, b):
    """``int fn(void*, void*)`` (IDAGetCurrentCj)."""
    sig = types.int32(types.int64, types.voidptr, types.voidptr)
    return sig, _indirect(sig)


@intrinsic
def _call_jac(typingctx, fn, t, cj, y, yp, r, J, ud, t1, t2, t3):
    """``int IDALsJacFn(double t, double cj, N_Vector y, yp, r, SUNMatrix, void*, N_Vector x 3)``."""
    sig = types.int32(types.int64, types.float64, types.float64, *([types.voidptr] * 8))
    return sig, _indirect(sig)


@intrinsic
def _call_idasolve(typingctx, fn, mem, tout, tret, yy, yp, itask):
    """``int IDASolve(void* mem, double tout, double* tret, N_Vector, N_Vector, int)``."""
    sig = types.int32(types.int64, types.voidptr, types.float64, types.voidptr,
                      types.voidptr, types.voidptr, types.int32)
    return sig, _indirect(sig)


@intrinsic
def _call_getdky(typingctx, fn, mem, t, k, dky):
    """``int IDAGetDky(void* mem, double t, int k, N_Vector dky)``."""
    sig = types.int32(types.int64, types.voidptr, types.float64, types.int32, types.voidptr)
    return sig, _indirect(sig)


@intrinsic
def _call_d_ppd(typingctx, fn, a, b, t):
    """``double fn(void*, void*, double)`` (:func:`other_load`)."""
    sig = types.float64(types.int64, types.voidptr, types.voidptr, types.float64)
    return sig, _indirect(sig)


@intrinsic
def _call_i_ip(typingctx, fn, a, b):
    """``int fn(int, void*)`` (clock_gettime)."""
    sig = types.int32(types.int64, types.int32, types.voidptr)
    return sig, _indirect(sig)


@numba.njit(inline="always")
def _now_ns(P):
    """A monotonic clock, in nanoseconds (clock_gettime into the block's timespec)."""
    _call_i_ip(P[_FN_CLOCK], np.int32(CLOCK_MONOTONIC), _voidptr(P[_TIMESPEC]))
    ts = numba.carray(_voidptr(P[_TIMESPEC]), (2,), np.int64)
    return ts[0] * 1_000_000_000 + ts[1]


@numba.njit(inline="always")
def _f64(addr, n):
    return numba.carray(_voidptr(addr), (n,), np.float64)


@numba.njit(inline="always")
def _i64(addr, n):
    return numba.carray(_voidptr(addr), (n,), np.int64)


@numba.njit(inline="always")
def _i32(addr, n):
    return numba.carray(_voidptr(addr), (n,), np.int32)


@numba.njit(inline="always")
def _int_block(addr):
    """The sparse Cholesky's integer block (its length is its first slot)."""
    return numba.carray(_voidptr(addr), (numba.carray(_voidptr(addr), (1,), np.int64)[0],),
                        np.int64)


@numba.njit(inline="always")
def _vec(P, nvec, n):
    """The data of a serial N_Vector of length ``n``."""
    return numba.carray(_call_p_p(P[_FN_DATA], nvec), (n,), np.float64)


@numba.njit(inline="always")
def _block(ud):
    return numba.carray(ud, (_NP,), np.int64)


@numba.njit(inline="always")
def _content(ls):
    """A SUNLinearSolver's content pointer (its first field): the parameter block."""
    return numba.carray(_voidptr(numba.carray(ls, (1,), np.int64)[0]), (_NP,), np.int64)


# -- pieces shared by the callbacks --------------------------------------------------
@numba.njit(cache=True)
def lu_solve(Lp, Li, Lx, Up, Ui, Ux, perm_r, perm_c, b, work, out):
    """``out = A^-1 b`` from SuperLU's factors ``Pr A Pc = L U`` (CSC, sorted indices,
    ``L`` unit lower, ``U`` upper): ``L U z = Pr b``, ``out = Pc z``."""
    n = b.shape[0]
    for i in range(n):
        work[perm_r[i]] = b[i]
    for j in range(n):  # L has its unit diagonal first in each column
        yj = work[j]
        for p in range(Lp[j] + 1, Lp[j + 1]):
            work[Li[p]] -= Lx[p] * yj
    for j in range(n - 1, -1, -1):  # U has its diagonal last in each column
        yj = work[j] / Ux[Up[j + 1] - 1]
        work[j] = yj
        for p in range(Up[j], Up[j + 1] - 1):
            work[Ui[p]] -= Ux[p] * yj
    for i in range(n):
        out[i] = work[perm_c[i]]


@numba.njit(cache=True)
def ldl_solve(Lp, Li, Lx, d, perm, b, work, out):
    """``out = K^-1 b`` from ``P^T K P = L D L^T`` (``L`` CSC, sorted indices, unit
    diagonal first in each column; ``perm`` as SuperLU's ``perm_c``): ``L`` is read
    twice, by columns forward and as ``L^T`` by dot products backward."""
    n = b.shape[0]
    for i in range(n):
        work[perm[i]] = b[i]
    for j in range(n):
        yj = work[j]
        for p in range(Lp[j] + 1, Lp[j + 1]):
            work[Li[p]] -= Lx[p] * yj
    for j in range(n - 1, -1, -1):
        s = work[j] / d[j]
        for p in range(Lp[j] + 1, Lp[j + 1]):
            s -= Lx[p] * work[Li[p]]
        work[j] = s
    for i in range(n):
        out[i] = work[perm[i]]


@numba.njit(cache=True)
def keep_output(y, nf, N, x_row, s_row):
    """What the output fields need from a state: the free displacements and the arm
    sums."""
    for i in range(nf):  # a loop, not a slice copy: as in compiled.schur_expand
        x_row[i] = y[i]
    for k in range(s_row.shape[0]):
        acc = 0.0
        for n in range(N):
            acc += y[nf + k * N + n]
        s_row[k] = acc


@numba.njit(cache=True)
def keep_selected(y, nf, N, cols, links, x_row, s_row):
    """:func:`keep_output` for the state columns ``cols`` and links ``links`` only (the
    same sums, in the same order)."""
    for j in range(cols.shape[0]):
        x_row[j] = y[cols[j]]
    for j in range(links.shape[0]):
        base = nf + links[j] * N
        acc = 0.0
        for n in range(N):
            acc += y[base + n]
        s_row[j] = acc


@numba.njit(cache=True)
def keep_selected_q(y, qstart, qcount, cols, links, x_row, s_row):
    """:func:`keep_selected` where each link's internal variables are
    ``y[qstart[k]: qstart[k] + qcount[k]]`` (several materials)."""
    for j in range(cols.shape[0]):
        x_row[j] = y[cols[j]]
    for j in range(links.shape[0]):
        k = links[j]
        acc = 0.0
        for q in range(qstart[k], qstart[k] + qcount[k]):
            acc += y[q]
        s_row[j] = acc


@numba.njit(cache=True)
def cubic_value(x, c, s):
    """A piecewise cubic (scipy's PPoly layout, ``c`` of shape ``(4, m)``) at ``s``, with
    scipy's arithmetic: the interval by bisection (``x[i] <= s < x[i + 1]``, the first
    and last intervals extended beyond the breaks), then ``sum_k c[3 - k, i] ds^k``
    summed from the constant term up."""
    m = c.shape[1]
    if s >= x[m]:
        i = m - 1
    elif s < x[0]:
        i = 0
    else:
        lo, hi = 0, m
        while hi - lo > 1:
            mid = (lo + hi) // 2
            if s < x[mid]:
                hi = mid
            else:
                lo = mid
        i = lo
    ds = s - x[i]
    res, z = 0.0, 1.0
    for k in range(4):
        res = res + c[3 - k, i] * z
        if k < 3:
            z *= ds
    return res


@numba.njit(cache=True)
def load_value(P, F, t):
    """The piece's load at IDA's (local) time ``t``: ``c0 + c1 t`` for an affine piece,
    as it always was; the other formulas, and load groups, by :func:`other_load`, called
    through its address ``P[_FN_LOAD]`` (:func:`other_load_cfunc`): compiled in, its
    groups, harmonic and cubic arms would be compiled and optimized again inside every
    residual and setup callback, scenes with affine loads only included."""
    if P[_NG] == 0 and P[_FORMULA] == _AFFINE:
        return F[_C0] + F[_C1] * t
    if P[_FN_LOAD] == 0:  # not set: a NaN residual IDA reports, not a call to address 0
        return np.nan
    return _call_d_ppd(P[_FN_LOAD], _voidptr(P.ctypes.data), _voidptr(F.ctypes.data), t)


@numba.njit(cache=True)
def _other_load(P, F, t):
    """:func:`load_value` for load groups (each group's value into ``P[_GVAL]``; returns
    0) and for the formulas other than ``c0 + c1 t``, on the global clock ``start + t``,
    with the arithmetic of their numpy evaluation (:mod:`kelvinnet.model.loads`)."""
    if P[_NG] > 0:
        group_values(P, t)
        return 0.0
    kind = P[_FORMULA]
    if kind == _AFFINE:
        return F[_C0] + F[_C1] * t
    s = F[_T0] + t
    if kind == _HARMONIC:
        return F[_HA] * np.cos(F[_HW] * s + F[_HP]) + F[_HC]
    m = P[_CUBM]
    return cubic_value(_f64(P[_CUBX], m + 1),
                       numba.carray(_voidptr(P[_CUBC]), (4, m), np.float64), s)


@numba.njit(cache=True)
def group_values(P, t):
    """Load groups: each group's value at IDA's (local) time ``t`` into ``P[_GVAL]``,
    each by its own formula with :func:`load_value`'s arithmetic."""
    ng = P[_NG]
    gi = numba.carray(_voidptr(P[_GINT]), (ng, _GIW), np.int64)
    gf = numba.carray(_voidptr(P[_GFLT]), (ng, _GFW), np.float64)
    out = _f64(P[_GVAL], ng)
    for g in range(ng):
        kind = gi[g, 0]
        if kind == _AFFINE:
            out[g] = gf[g, _GC0] + gf[g, _GC1] * t
            continue
        s = gf[g, _GT0] + t
        if kind == _HARMONIC:
            out[g] = gf[g, _GHA] * np.cos(gf[g, _GHW] * s + gf[g, _GHP]) + gf[g, _GHC]
        else:
            m = gi[g, 3]
            out[g] = cubic_value(_f64(gi[g, 1], m + 1),
                                 numba.carray(_voidptr(gi[g, 2]), (4, m), np.float64), s)


_OtherLoadFn = types.float64(types.voidptr, types.voidptr, types.float64)


@lru_cache(maxsize=None)
def other_load_cfunc():
    @numba.cfunc(_OtherLoadFn, nopython=True, cache=True)
    def other_load(p, f, t):
        """The loads :func:`load_value` does not evaluate itself (:func:`_other_load`),
        for the parameter block at ``p`` and the float block at ``f``."""
        return _other_load(numba.carray(p, (_NP,), np.int64),
                           numba.carray(f, (_NFL,), np.float64), t)

    return other_load


@numba.njit(cache=True)
def subtract_load(P, value, out):
    """``R_x -= F(value)`` (force control): the force vector times the one load, or
    under load groups the force matrix times the group values."""
    nf = P[_NF]
    if P[_NG] > 0:
        nnz = P[_FNNZ]
        rows, grp = _i64(P[_FROW], nnz), _i64(P[_FGRP], nnz)
        coef, gval = _f64(P[_FCOEF], nnz), _f64(P[_GVAL], P[_NG])
        for e in range(nnz):
            out[rows[e]] -= coef[e] * gval[grp[e]]
    elif P[_FORCE]:
        fvec = _f64(P[_FVEC], nf)
        for i in range(nf):
            out[i] -= value * fvec[i]


@numba.njit(cache=True)
def add_inertia(P, y, ydot, out):
    """The mass and damping terms of the residual (after the links' forces and the
    load), as :meth:`kelvinnet.assembly.inertia.Inertia.add_residual` adds them:
    ``m v' + c v`` on a massed dof's row and its kinematic row ``x' - v``, ``c x'`` on a
    massless damped dof's row."""
    nv = P[_NV]
    if nv > 0:
        vs = P[_VSTART]
        idx, m, c = _i64(P[_MIDX], nv), _f64(P[_MM], nv), _f64(P[_MC], nv)
        for j in range(nv):
            i = idx[j]
            out[i] += m[j] * ydot[vs + j] + c[j] * y[vs + j]
            out[vs + j] = ydot[i] - y[vs + j]
    nd = P[_NDAMP]
    if nd > 0:
        idx, c = _i64(P[_DIDX], nd), _f64(P[_DC], nd)
        for k in range(nd):
            out[idx[k]] += c[k] * ydot[idx[k]]


@numba.njit(cache=True)
def nodal(P, F, y, value):
    """Full nodal displacements (prescribed ones from the load) into the block's ``u``."""
    u = _f64(P[_U], P[_NDOF])
    free = _i64(P[_FREE], P[_NF])
    for i in range(P[_NF]):
        u[free[i]] = y[i]
    pre = _i64(P[_PRE], P[_NPRE])
    if P[_NG] > 0:  # each prescribed dof: its coefficient times its group's value
        grp, coef = _i64(P[_PREGRP], P[_NPRE]), _f64(P[_PRECOEF], P[_NPRE])
        gval = _f64(P[_GVAL], P[_NG])
        for i in range(P[_NPRE]):
            u[pre[i]] = coef[i] * gval[grp[i]]
        return u
    for i in range(P[_NPRE]):
        u[pre[i]] = F[_SIGN] * value
    return u


@numba.njit(cache=True)
def set_cj(P, F, cj, ratio):
    """``D_q^-1 = 1 / (1 + cj tau_n)``, ``gamma_n D_q^-1`` and the scale
    ``1 + ratio beta(cj)`` of the displacement system (affine links; 1 otherwise)."""
    N = P[_N]
    taus, gammas = _f64(P[_TAUS], N), _f64(P[_GAMMAS], N)
    inv_dq, g_inv_dq = _f64(P[_INVDQ], N), _f64(P[_GINVDQ], N)
    beta = 0.0
    for n in range(N):
        inv_dq[n] = 1.0 / (1.0 + cj * taus[n])
        g_inv_dq[n] = gammas[n] * inv_dq[n]
        beta += g_inv_dq[n]
    F[_CJ] = cj
    F[_SCALE] = 1.0 + ratio * beta
    return beta


@numba.njit(cache=True)
def set_cj_blocks(P, F, cj, ratio):
    """:func:`set_cj` for several materials: ``D_q^-1`` and ``gamma D_q^-1`` per internal
    variable, ``beta(cj)`` per link (``P[_LBETA]``), and the scale from the first
    link's beta (affine links: every block has the same arms, so one beta)."""
    nq, nl = P[_NQ], P[_NL]
    taus, gammas = _f64(P[_QTAU], nq), _f64(P[_QGAMMA], nq)
    inv_dq, g_inv_dq = _f64(P[_INVDQ], nq), _f64(P[_GINVDQ], nq)
    for q in range(nq):
        inv_dq[q] = 1.0 / (1.0 + cj * taus[q])
        g_inv_dq[q] = gammas[q] * inv_dq[q]
    qstart, qcount = _i64(P[_QSTART], nl), _i64(P[_QCOUNT], nl)
    beta = _f64(P[_LBETA], nl)
    nf = P[_NF]
    for k in range(nl):
        acc = 0.0
        for q in range(qstart[k] - nf, qstart[k] - nf + qcount[k]):
            acc += g_inv_dq[q]
        beta[k] = acc
    F[_CJ] = cj
    F[_SCALE] = 1.0 + ratio * (beta[0] if nl > 0 else 0.0)


@numba.njit(cache=True)
def block_reduce(r, nf, qstart, qcount, inv_dq, f_dS, a, b, dim, y_of_dof, w, rhs):
    """:func:`~kelvinnet.assembly.compiled.schur_reduce` with each link's internal
    variables at ``y[qstart[k]: qstart[k] + qcount[k]]`` and ``D_q^-1`` per variable."""
    for i in range(nf):  # loops, not slice copies: as in compiled.schur_expand
        rhs[i] = r[i]
    for k in range(a.shape[0]):
        t = 0.0
        for q in range(qstart[k] - nf, qstart[k] - nf + qcount[k]):
            w[q] = r[nf + q] * inv_dq[q]
            t += w[q]
        for i in range(dim):
            j = y_of_dof[b[k] * dim + i]
            if j >= 0:
                rhs[j] -= f_dS[i, k] * t
            j = y_of_dof[a[k] * dim + i]
            if j >= 0:
                rhs[j] += f_dS[i, k] * t


@numba.njit(cache=True)
def block_expand(z_x, nf, qstart, qcount, gamma_inv_dq, sig_dd, a, b, dim, y_of_dof, w, out):
    """:func:`~kelvinnet.assembly.compiled.schur_expand` in the layout of
    :func:`block_reduce`."""
    # Its own loop over Q, not schur_expand's: that one's fixed stride and per-arm gamma
    # keep index arrays off the one-material path; the coupling is the shared kernel.
    for i in range(nf):
        out[i] = z_x[i]
    for k in range(a.shape[0]):
        c = link_coupling(z_x, k, sig_dd, a, b, dim, y_of_dof)
        for q in range(qstart[k] - nf, qstart[k] - nf + qcount[k]):
            out[nf + q] = w[q] + c * gamma_inv_dq[q]


def _literal_dispatch(stub):
    """Register ``make(KIND, BLOCKS)`` (decorated) as the compiled body of ``stub``, a
    Python stub whose last two arguments are the factorization kind and the layout:
    numba's ``overload`` with literal typing, so each literal pair compiles to the
    closure ``make`` returns for it (cached: one function object a pair) and a call
    with non-literal ones fails to type.  The typing function takes ``stub``'s own
    signature, which numba checks the closure against."""
    def register(make):
        make = lru_cache(maxsize=None)(make)

        def typed(*args):
            kind, blocks = args[-2:]
            if isinstance(kind, types.IntegerLiteral) and isinstance(blocks, types.IntegerLiteral):
                return make(kind.literal_value, blocks.literal_value)
            return None

        typed.__signature__ = inspect.signature(stub)
        overload(stub, prefer_literal=True)(typed)
        return make
    return register


def apply_inverse(P, F, bv, xv, kind, blocks):
    """``xv = J^-1 bv`` by block elimination, with ``D_q`` and the factorization as
    last set (:func:`set_cj`; the constant ``K_xx`` or the last setup).  ``kind`` (how
    the displacement system is factorized, as ``P[_KIND]``) and ``blocks`` (1 for
    several materials, ``P[_NBLK] > 0``) are compile-time constants in the caller: each
    pair compiles to its own code, which holds that factorization's solve and no other
    (:func:`_apply_inverse_impl`).  Compiled code only."""
    raise TypeError("apply_inverse runs in compiled code only")


@_literal_dispatch(apply_inverse)
def _apply_inverse_impl(KIND: int, BLOCKS: int):
    """:func:`apply_inverse` for one kind and layout.  numba prunes the branches on the
    two closure constants before typing, so the other kinds' solves are not compiled."""
    def apply_inverse_impl(P, F, bv, xv, kind, blocks):
        nf, N, nl, dim = P[_NF], P[_N], P[_NL], P[_DIM]
        nd = P[_NQ] if BLOCKS else N  # D_q^-1: per internal variable, or per arm
        inv_dq, g_inv_dq = _f64(P[_INVDQ], nd), _f64(P[_GINVDQ], nd)
        a, b = _i64(P[_A], nl), _i64(P[_B], nl)
        yof = _i64(P[_YOF], P[_NDOF])
        f_dS = numba.carray(_voidptr(P[_FDS]), (dim, nl), np.float64)
        sig_dd = numba.carray(_voidptr(P[_SIGDD]), (dim, nl), np.float64)
        w, rhs = _f64(P[_W], P[_NY] - nf), _f64(P[_RHS], nf)
        if BLOCKS:
            qstart, qcount = _i64(P[_QSTART], nl), _i64(P[_QCOUNT], nl)
            block_reduce(bv, nf, qstart, qcount, inv_dq, f_dS, a, b, dim, yof, w, rhs)
        else:
            schur_reduce(bv, nf, N, inv_dq, f_dS, a, b, dim, yof, w, rhs)
        nv = P[_NV]
        if nv > 0:  # eliminate v (kinematic rows z_v = cj z_x - r_v): r_x += (cj m + c) r_v
            vs, cj = P[_VSTART], F[_CJ]
            midx, mm, mc = _i64(P[_MIDX], nv), _f64(P[_MM], nv), _f64(P[_MC], nv)
            for j in range(nv):
                rhs[midx[j]] += (cj * mm[j] + mc[j]) * bv[vs + j]
        tmp = _f64(P[_TMP], nf)
        inv_scale = 1.0 / F[_SCALE]
        if KIND == _BAND:
            perm = _i64(P[_PERM], nf)
            for i in range(nf):
                tmp[i] = rhs[perm[i]]
            lap = P[_LAPI]  # int32 n, kd, nrhs, ldab, ldb, info
            _call9(P[_FN_DPBTRS], P[_UPLO], lap, lap + 4, lap + 8, P[_FACTOR], lap + 12,
                   P[_TMP], lap + 16, lap + 20)  # dpbtrs, every argument by reference
            if numba.carray(_voidptr(lap + 20), (1,), np.int32)[0] != 0:
                return -1
            for i in range(nf):
                rhs[perm[i]] = tmp[i] * inv_scale
        elif KIND == _SPLDL:
            supernodal_solve(_int_block(P[_LDLWORK]), _f64(P[_FACTOR], P[_FSIZE]), rhs, rhs)
            for i in range(nf):
                rhs[i] *= inv_scale
        else:
            lnz = P[_LNNZ]
            if KIND == _LDL:
                ldl_solve(_i32(P[_LP], nf + 1), _i32(P[_LI], lnz), _f64(P[_LX], lnz),
                          _f64(P[_PIV], nf), _i64(P[_PERMC], nf), rhs, tmp, rhs)
            else:
                unz = P[_UNNZ]
                lu_solve(_i64(P[_LP], nf + 1), _i64(P[_LI], lnz), _f64(P[_LX], lnz),
                         _i64(P[_UP], nf + 1), _i64(P[_UI], unz), _f64(P[_UX], unz),
                         _i64(P[_PERMR], nf), _i64(P[_PERMC], nf), rhs, tmp, rhs)
            for i in range(nf):
                rhs[i] *= inv_scale
        if BLOCKS:
            block_expand(rhs, nf, qstart, qcount, g_inv_dq, sig_dd, a, b, dim, yof, w, xv)
        else:
            schur_expand(rhs, nf, N, g_inv_dq, sig_dd, a, b, dim, yof, w, xv)
        if nv > 0:
            for j in range(nv):
                xv[vs + j] = cj * xv[midx[j]] - bv[vs + j]
        return 0

    return apply_inverse_impl


def factorize_schur(P, F, t, cj, kind, blocks):
    """Non-affine links, after the per-link derivatives are in the block: the Schur
    complement ``S(y, cj) = K_xx + beta(cj) (dr/dS)(dsigma_e/dd)^T`` assembled (each
    upper entry a fixed combination of per-link entries) into band storage or into the
    supernodes of the sparse Cholesky (zeroed first), and factorized there (the
    symbolic analysis was done once, at set-up).  Returns -1, and records ``t``, where
    it is not positive definite.  ``kind`` (``_BAND`` or ``_SPLDL``) and ``blocks`` are
    compile-time constants, as for :func:`apply_inverse`.  Compiled code only."""
    raise TypeError("factorize_schur runs in compiled code only")


@_literal_dispatch(factorize_schur)
def _factorize_schur_impl(KIND: int, BLOCKS: int):
    """:func:`factorize_schur` for one kind and layout (pruned as
    :func:`_apply_inverse_impl` is)."""
    def factorize_schur_impl(P, F, t, cj, kind, blocks):
        nf, nl, dim = P[_NF], P[_NL], P[_DIM]
        local = numba.carray(_voidptr(P[_LOCAL]), (dim, dim, nl), np.float64)
        f_dS = numba.carray(_voidptr(P[_FDS]), (dim, nl), np.float64)
        sig_dd = numba.carray(_voidptr(P[_SIGDD]), (dim, nl), np.float64)
        if BLOCKS:  # several materials: beta(cj) per link
            set_cj_blocks(P, F, cj, 0.0)
            lbeta = _f64(P[_LBETA], nl)
            for i in range(dim):
                for j in range(dim):
                    for k in range(nl):
                        local[i, j, k] += lbeta[k] * f_dS[i, k] * sig_dd[j, k]
        else:
            beta = set_cj(P, F, cj, 0.0)
            for i in range(dim):
                for j in range(dim):
                    for k in range(nl):
                        local[i, j, k] += beta * f_dS[i, k] * sig_dd[j, k]
        nup = P[_NUP]
        target = _f64(P[_FACTOR], P[_LNNZ] if KIND == _SPLDL else nf * (P[_KD] + 1))
        target[:] = 0.0  # the band's padding, the supernodes' fill and explicit zeros
        flat, sp = _i64(P[_UFLAT], nup), _i64(P[_SCP], nup + 1)
        si, sx = _i64(P[_SCI], P[_SCNNZ]), _f64(P[_SCX], P[_SCNNZ])
        kflat = _f64(P[_LOCAL], dim * dim * nl)
        for e in range(nup):
            acc = 0.0
            for q in range(sp[e], sp[e + 1]):
                acc += sx[q] * kflat[si[q]]
            target[flat[e]] = acc
        nv, nd = P[_NV], P[_NDAMP]
        if nv > 0:  # eliminating v adds cj^2 m + cj c to a massed dof's diagonal
            mpos, mm, mc = _i64(P[_MPOS], nv), _f64(P[_MM], nv), _f64(P[_MC], nv)
            for j in range(nv):
                target[mpos[j]] += cj * (cj * mm[j] + mc[j])
        if nd > 0:  # and cj c to a massless damped one's
            dpos, dc = _i64(P[_DPOS], nd), _f64(P[_DC], nd)
            for k in range(nd):
                target[dpos[k]] += cj * dc[k]
        if KIND == _SPLDL:
            info = supernodal_factor(_int_block(P[_LDLWORK]), _f64(P[_FACTOR], P[_FSIZE]))
        else:
            info = band_cholesky(numba.carray(_voidptr(P[_FACTOR]), (nf, P[_KD] + 1),
                                              np.float64), P[_KD])
        if info != 0:
            F[_NOTPD] = t
            return -1
        return 0

    return factorize_schur_impl


def output_loop_for(blocks: bool):
    """:func:`output_loop` for one layout of ``Q`` (``blocks``: several materials, each
    link's ``Q`` where its block puts it), compiled on first use: a scene compiles the
    output code of its own layout only."""
    return _output_loop(int(bool(blocks)))


@lru_cache(maxsize=None)
def _output_loop(BLOCKS: int):
    @numba.njit(cache=True)
    def output_loop(P, mem, times, yy, yp, yout, Xr, Sr, rcols, rlinks, Xf, Sf, fcols, flinks,
                    frow, V, vcols, targets, tret, state):
        """IDA in one-step mode up to the stop time ``times[-1]``; after each step, the
        states at the outputs ``times[i]`` it passed (``i < targets.size``) are
        interpolated into ``yout`` and kept as output ``r = targets[i]``: the state
        columns ``rcols`` and the arm sums of ``rlinks`` in row ``r`` of ``Xr`` and
        ``Sr`` (the response part), and where ``frow[r] >= 0`` the columns ``fcols`` and
        links ``flinks`` in row ``frow[r]`` of ``Xf`` and ``Sf`` (the field part; every
        free displacement and arm sum when those are all of them:
        :mod:`kelvinnet.assembly.outputs`), and with mass the velocities ``vcols``
        (indices into ``v``) in row ``frow[r]`` of ``V``. (Normal mode, one IDASolve per
        output, also interpolates ``y'``, which is a large share of SUNDIALS' vector
        work when there are more outputs than steps, as on the large lattices;
        docs/developer.md.) Returns 0 at the stop time, IDA's flag on failure
        (``IDA_TOO_MUCH_WORK`` after ``P[_MAXSTEPS]`` steps in the piece: unlike normal
        mode's limit, which counts from the last output, this one does not depend on
        where the outputs are), or :data:`PAUSED` once ``P[_SLICE_NS]`` nanoseconds have
        passed: ``state`` (next output, steps taken in the piece) lets the next call
        carry on exactly where this one stopped, and the return lets Python handle a
        signal (Ctrl-C) in between.
        """
        nf, N, nl = P[_NF], P[_N], P[_NL]
        ny = P[_NY]
        # several materials (BLOCKS): each link's Q where the block puts it
        nq = nl if BLOCKS else 0
        qstart, qcount = _i64(P[_QSTART], nq), _i64(P[_QCOUNT], nq)
        every = fcols.shape[0] == nf and flinks.shape[0] == nl  # sorted, unique: all of them
        response = rcols.shape[0] > 0 or rlinks.shape[0] > 0
        tstop = times[-1]
        i, taken = state[0], state[1]
        deadline = _now_ns(P) + P[_SLICE_NS]
        while True:
            if taken >= P[_MAXSTEPS]:
                return IDA_TOO_MUCH_WORK
            taken += 1
            flag = _call_idasolve(P[_FN_SOLVE], _voidptr(mem), tstop,
                                  _voidptr(tret.ctypes.data), _voidptr(yy), _voidptr(yp),
                                  IDA_ONE_STEP)
            if flag < 0:
                return flag
            t = tret[0]
            while i < targets.shape[0] and (times[i] <= t or flag == IDA_TSTOP_RETURN):
                # At the stop time IDA's t is tstop itself; an output there is taken at t.
                got = _call_getdky(P[_FN_DKY], _voidptr(mem), min(times[i], t), 0, _voidptr(yout))
                if got < 0:
                    return got
                yv = _vec(P, yout, ny)
                r = targets[i]
                if frow[r] >= 0:
                    for c in range(vcols.shape[0]):
                        V[frow[r], c] = yv[P[_VSTART] + vcols[c]]
                if BLOCKS:
                    if response:
                        keep_selected_q(yv, qstart, qcount, rcols, rlinks, Xr[r], Sr[r])
                    if frow[r] >= 0:
                        keep_selected_q(yv, qstart, qcount, fcols, flinks, Xf[frow[r]],
                                        Sf[frow[r]])
                    i += 1
                    continue
                if response:
                    keep_selected(yv, nf, N, rcols, rlinks, Xr[r], Sr[r])
                fr = frow[r]
                if fr >= 0:
                    if every:
                        keep_output(yv, nf, N, Xf[fr], Sf[fr])
                    else:
                        keep_selected(yv, nf, N, fcols, flinks, Xf[fr], Sf[fr])
                i += 1
            if flag == IDA_TSTOP_RETURN:
                return 0
            if _now_ns(P) >= deadline:
                state[0], state[1] = i, taken
                return PAUSED

    return output_loop


# -- a fused vector operation IDA calls on the driver's vectors -----------------------
@intrinsic
def _address(typingctx, ptr):
    """A ``void*`` as an integer."""
    if not isinstance(ptr, types.RawPointer):
        return None

    def codegen(context, builder, signature, args):
        return builder.ptrtoint(args[0], ir.IntType(64))

    return types.int64(ptr), codegen


@numba.njit(inline="always")
def _serial(v, start, stop, wide):
    """Elements ``start:stop`` of the serial N_Vector at address ``v``: the generic
    vector's first word is its content, ``{sunindextype length; int own_data; double*
    data}``, so ``data`` is its second word with 32-bit indices and its third with
    64-bit ones (``wide``; checked by :meth:`~.binding.Sundials.replace_vector_op`
    before this is installed)."""
    content = numba.carray(_voidptr(v), (1,), np.int64)[0]
    data = numba.carray(_voidptr(content), (3,), np.int64)[2 if wide else 1]
    return numba.carray(_voidptr(data + 8 * start), (stop - start,), np.float64)


@numba.njit(inline="always")
def _serial_length(v, wide):
    content = numba.carray(_voidptr(v), (1,), np.int64)[0]
    if wide:
        return numba.carray(_voidptr(content), (1,), np.int64)[0]
    return np.int64(numba.carray(_voidptr(content), (1,), np.int32)[0])


#: The block length of :func:`combine`: the output's block stays in L1 across its
#: passes over the inputs.
COMBINE_BLOCK = 512


@numba.njit(cache=True)
def combine(c, X, z, wide):
    """``z = sum_i c[i] X[i]`` on serial N_Vectors (``X``, ``z``: addresses), bit for
    bit what SUNDIALS 7.9's ``N_VLinearCombination_Serial`` computes, but in one sweep
    over memory: that function makes one pass over the vectors per term, reading and
    writing ``z`` each time; here the same passes run block by block
    (:data:`COMBINE_BLOCK` elements), so each element sees the same operations in the
    same order (also when some ``X[i]`` is ``z``: an element depends on itself only).
    With one term it is ``N_VScale`` (``c x``: its copy, negation and in-place branches
    give the same bits), with two ``N_VLinearSum``, whose only branches that round
    differently from ``a x + b y`` are ``a (x + y)`` and ``a (x - y)``.  ``wide``: 64-bit
    ``sunindextype``."""
    nvec = c.shape[0]
    n = _serial_length(z, wide)
    x0 = X[0]
    first_is_z = x0 == z
    pair_sum = pair_diff = False
    if nvec == 2:
        a, b = c[0], c[1]
        if a != 1.0 and b != 1.0 and a != -1.0 and b != -1.0:
            pair_sum = a == b
            pair_diff = not pair_sum and a == -b
    for start in range(0, n, COMBINE_BLOCK):
        stop = min(n, start + COMBINE_BLOCK)
        zd = _serial(z, start, stop, wide)
        m = stop - start
        if nvec == 1:
            xd = _serial(x0, start, stop, wide)
            for j in range(m):
                zd[j] = c[0] * xd[j]
            continue
        if nvec == 2:
            xd, yd = _serial(x0, start, stop, wide), _serial(X[1], start, stop, wide)
            a, b = c[0], c[1]
            if pair_sum:
                for j in range(m):
                    zd[j] = a * (xd[j] + yd[j])
            elif pair_diff:
                for j in range(m):
                    zd[j] = a * (xd[j] - yd[j])
            else:
                for j in range(m):
                    zd[j] = a * xd[j] + b * yd[j]
            continue
        if first_is_z:
            if c[0] != 1.0:
                for j in range(m):
                    zd[j] *= c[0]
        else:
            xd = _serial(x0, start, stop, wide)
            for j in range(m):
                zd[j] = c[0] * xd[j]
        for i in range(1, nvec):
            xd = _serial(X[i], start, stop, wide)
            ci = c[i]
            for j in range(m):
                zd[j] += ci * xd[j]
    return 0


_LinearCombinationFn = types.int32(types.int32, types.voidptr, types.voidptr, types.voidptr)


@lru_cache(maxsize=None)
def _linear_combination(WIDE: bool):
    @numba.cfunc(_LinearCombinationFn, nopython=True, cache=True)
    def linear_combination(nvec, c, X, z):
        """The vectors' ``nvlinearcombination`` (IDA's predictor, its interpolation
        ``IDAGetDky`` and the step's completion): :func:`combine`."""
        # the length as int64, as every other carray in the callbacks has it: an int32
        # shape would compile numba's carray twice more
        m = np.int64(nvec)
        return combine(numba.carray(c, (m,), np.float64),
                       numba.carray(X, (m,), np.int64), _address(z), WIDE)

    return linear_combination


def combination_for(index_t) -> object:
    """The linear-combination cfunc (:func:`combine`) for SUNDIALS' index type (a
    ctypes type), compiled (or loaded) on first use."""
    import ctypes

    return _linear_combination(index_t is not ctypes.c_int32)


@numba.njit(cache=True)
def weighted_rms(x, w, wide):
    """``sqrt(sum_i (x_i w_i)^2 / n)`` on serial N_Vectors (addresses), IDA's error
    norm, summed in eight interleaved partial sums (element ``i`` into sum ``i % 8``,
    then added pairwise) instead of SUNDIALS' one running sum, whose chain of dependent
    additions bounds its speed: the same terms, rounded differently (a relative
    difference of order ``n`` ulps at most, far below any tolerance IDA compares it
    with)."""
    n = _serial_length(x, wide)
    xd, wd = _serial(x, 0, n, wide), _serial(w, 0, n, wide)
    s0 = s1 = s2 = s3 = s4 = s5 = s6 = s7 = 0.0
    m = n - n % 8
    for i in range(0, m, 8):
        p0, p1 = xd[i] * wd[i], xd[i + 1] * wd[i + 1]
        p2, p3 = xd[i + 2] * wd[i + 2], xd[i + 3] * wd[i + 3]
        p4, p5 = xd[i + 4] * wd[i + 4], xd[i + 5] * wd[i + 5]
        p6, p7 = xd[i + 6] * wd[i + 6], xd[i + 7] * wd[i + 7]
        s0 += p0 * p0
        s1 += p1 * p1
        s2 += p2 * p2
        s3 += p3 * p3
        s4 += p4 * p4
        s5 += p5 * p5
        s6 += p6 * p6
        s7 += p7 * p7
    for i in range(m, n):
        p = xd[i] * wd[i]
        s0 += p * p
    return np.sqrt((((s0 + s1) + (s2 + s3)) + ((s4 + s5) + (s6 + s7))) / n)


_WrmsNormFn = types.float64(types.voidptr, types.voidptr)


@lru_cache(maxsize=None)
def _wrms_norm(WIDE: bool):
    @numba.cfunc(_WrmsNormFn, nopython=True, cache=True)
    def wrms_norm(x, w):
        """The vectors' ``nvwrmsnorm``: :func:`weighted_rms`."""
        return weighted_rms(_address(x), _address(w), WIDE)

    return wrms_norm


def norm_for(index_t) -> object:
    """The :func:`weighted_rms` cfunc for SUNDIALS' index type (a ctypes type), compiled
    (or loaded) on first use."""
    import ctypes

    return _wrms_norm(index_t is not ctypes.c_int32)


def compile_output_loop(blocks: bool = False) -> None:
    """Compile (or load) the output loop of ``blocks`` (:func:`output_loop_for`) for the
    argument types the driver passes, before a solve rather than at its first piece."""
    P, f1, i1 = types.int64[::1], types.float64[::1], types.int64[::1]
    f2 = types.float64[:, ::1]
    output_loop_for(blocks).compile((P, types.int64, f1, types.int64, types.int64, types.int64,
                         f2, f2, i1, i1, f2, f2, i1, i1, i1, f2, i1, i1, f1, i1))


# -- the callbacks SUNDIALS calls --------------------------------------------------------
_IDAResFn = types.int32(types.float64, types.voidptr, types.voidptr, types.voidptr,
                        types.voidptr)
_SolveFn = types.int32(types.voidptr, types.voidptr, types.voidptr, types.voidptr,
                       types.float64)
_PrecSetupFn = types.int32(types.float64, types.voidptr, types.voidptr, types.voidptr,
                           types.float64, types.voidptr)
_PrecSolveFn = types.int32(types.float64, types.voidptr, types.voidptr, types.voidptr,
                           types.voidptr, types.voidptr, types.float64, types.float64,
                           types.voidptr)
# IDALsJacFn: t, cj, y, y', r, the matrix, user data, three work vectors
_JacFn = types.int32(types.float64, types.float64, types.voidptr, types.voidptr,
                     types.voidptr, types.voidptr, types.voidptr, types.voidptr,
                     types.voidptr, types.voidptr)


def solve_callback(mode: str, kind: int, blocks: bool):
    """The linear solve IDA calls for the linear solver ``mode`` (``"exact"``: affine
    links, the matrix-embedded solve; ``"direct"`` or ``"lagged"``: the direct solve;
    ``"gmres"``: the preconditioner solve) with the displacement system factorized as
    ``kind`` (``_BAND``, ``_LU``, ``_LDL`` or ``_SPLDL``; ``P[_KIND]``) and, with
    ``blocks``, several materials.  Each combination is its own cfunc, compiled (or
    loaded from the disk cache) on its first request and holding only its own
    factorization's solve, so a scene compiles what it calls and nothing else."""
    if mode not in ("exact", "direct", "lagged", "gmres"):
        raise ValueError(f"mode: one of 'exact', 'direct', 'lagged', 'gmres', not {mode!r}")
    if kind not in (_BAND, _LU, _LDL, _SPLDL):
        raise ValueError(f"kind: one of _BAND, _LU, _LDL, _SPLDL, not {kind!r}")
    make = {"exact": _exact_solve, "gmres": _preconditioner_solve}.get(mode, _lagged_solve)
    return make(int(kind), int(bool(blocks)))


@lru_cache(maxsize=None)
def _exact_solve(KIND: int, BLOCKS: int):
    @numba.cfunc(_SolveFn, nopython=True, cache=True)
    def solve(ls, A, x, b, tol):
        """Affine links: the linear solver's solve, exact at IDA's current ``cj``."""
        P = _content(ls)
        F = _f64(P[_FLOATS], _NFL)
        ny = P[_NY]
        # a failure must be a code IDA's linear-solver interface knows (it takes any other,
        # -1 included, for success): SUNLS_PSOLVE_FAIL_UNREC, as the direct solve returns
        if _call_i_pp(P[_FN_CJ], _voidptr(P[_MEM]), _voidptr(P[_FLOATS] + 8 * _CJOUT)) != 0:
            return _LS_FAIL
        if F[_CJOUT] != F[_CJ]:
            if BLOCKS:
                set_cj_blocks(P, F, F[_CJOUT], F[_RATIO])
            else:
                set_cj(P, F, F[_CJOUT], F[_RATIO])
        flag = apply_inverse(P, F, _vec(P, b, ny), _vec(P, x, ny), KIND, BLOCKS)
        return _LS_FAIL if flag != 0 else 0

    return solve


@lru_cache(maxsize=None)
def _preconditioner_solve(KIND: int, BLOCKS: int):
    @numba.cfunc(_PrecSolveFn, nopython=True, cache=True)
    def psolve(t, yy, yp, rr, rvec, zvec, cj, delta, ud):
        """Non-affine links: GMRES's preconditioner, exact at the last setup."""
        P = _block(ud)
        ny = P[_NY]
        return apply_inverse(P, _f64(P[_FLOATS], _NFL), _vec(P, rvec, ny), _vec(P, zvec, ny),
                             KIND, BLOCKS)

    return psolve


@lru_cache(maxsize=None)
def _lagged_solve(KIND: int, BLOCKS: int):
    @numba.cfunc(_SolveFn, nopython=True, cache=True)
    def solve_lagged(ls, A, x, b, tol):
        """Non-affine links, direct (:func:`.entry.linear_solver_ops`): the elimination at the state
        of the last factorization.  With ``P[_CJFIT]`` 0 (``"lagged"``) at its ``cj`` too,
        and IDA scales the result by ``2 / (1 + cj/cj_old)``.  Otherwise (``"direct"``) at
        IDA's current ``cj``: ``D_q`` exact, the factorized Schur complement scaled as
        :func:`fit_ratio` says, and IDA's scaling undone; and where a later Newton iteration
        of the same step (same ``t_n``) comes out larger than ``F[_REFRESH]`` times the
        previous one, the matrix is refactorized at the current iterate (the Jacobian
        callback at ``P[_FN_JAC]``) and the solve repeated."""
        P = _content(ls)
        F = _f64(P[_FLOATS], _NFL)
        ny = P[_NY]
        if P[_CJFIT] == 0:
            flag = apply_inverse(P, F, _vec(P, b, ny), _vec(P, x, ny), KIND, BLOCKS)
            return _LS_FAIL if flag else 0
        mem = _voidptr(P[_MEM])
        if _call_i_pp(P[_FN_CJ], mem, _voidptr(P[_FLOATS] + 8 * _CJOUT)) != 0:
            return _LS_FAIL
        if _call_i_pp(P[_FN_TIME], mem, _voidptr(P[_FLOATS] + 8 * _TNOW)) != 0:
            return _LS_FAIL
        cj = F[_CJOUT]
        if cj != F[_CJ]:
            set_cj(P, F, cj, F[_RATIO])
            F[_SCALE] /= F[_S0]
        xv, bv = _vec(P, x, ny), _vec(P, b, ny)
        flag = apply_inverse(P, F, bv, xv, KIND, BLOCKS)
        if flag != 0:
            return _LS_FAIL
        norm = 0.0
        for i in range(ny):
            norm = max(norm, abs(xv[i]))
        if F[_TNOW] == F[_TLAST] and norm > F[_REFRESH] * F[_NLAST] and P[_FN_JAC] != 0:
            # a later Newton iteration of the same step that contracted poorly: the matrix
            # is stale in the state, so it is refreshed here at the current iterate
            if _call_i_pp(P[_FN_Y], mem, _voidptr(P[_PTR])) != 0:
                return _LS_FAIL
            yy = _voidptr(_i64(P[_PTR], 1)[0])
            cjida = F[_CJIDA]
            flag = _call_jac(P[_FN_JAC], F[_TNOW], cj, yy, yy, yy, A,
                             _voidptr(numba.carray(ls, (1,), np.int64)[0]),
                             yy, yy, yy)
            F[_CJIDA] = cjida
            if flag != 0:
                return _LS_FAIL
            F[_REFRESHES] += 1.0
            if apply_inverse(P, F, bv, xv, KIND, BLOCKS) != 0:
                return _LS_FAIL
            norm = 0.0
            for i in range(ny):
                norm = max(norm, abs(xv[i]))
        F[_TLAST], F[_NLAST] = F[_TNOW], norm
        undo = 0.5 * (1.0 + cj / F[_CJIDA])  # IDA multiplies by its inverse
        if undo != 1.0:
            for i in range(ny):
                xv[i] *= undo
        return flag

    return solve_lagged


@numba.njit(cache=True)
def fit_ratio(P, F, cj):
    """The ``c`` for which ``(dr/dS)(dsigma_e/dd)^T`` is closest to ``c dr/dd`` over the
    links (least squares; exact for affine links), from the per-link derivatives before
    :func:`factorize_schur` adds the first to the second; with it the solve follows a
    change of ``cj`` by the scale ``(1 + c beta(cj)) / (1 + c beta(cj_0))``."""
    nl, dim = P[_NL], P[_DIM]
    local = numba.carray(_voidptr(P[_LOCAL]), (dim, dim, nl), np.float64)
    f_dS = numba.carray(_voidptr(P[_FDS]), (dim, nl), np.float64)
    sig_dd = numba.carray(_voidptr(P[_SIGDD]), (dim, nl), np.float64)
    num, den = 0.0, 0.0
    for i in range(dim):
        for j in range(dim):
            for k in range(nl):
                num += f_dS[i, k] * sig_dd[j, k] * local[i, j, k]
                den += local[i, j, k] * local[i, j, k]
    c = num / den if den > 0.0 else 0.0
    F[_RATIO] = c
    N = P[_N]
    taus, gammas = _f64(P[_TAUS], N), _f64(P[_GAMMAS], N)
    beta = 0.0
    for n in range(N):
        beta += gammas[n] / (1.0 + cj * taus[n])
    F[_CJ0] = cj
    F[_S0] = 1.0 + c * beta


@lru_cache(maxsize=None)
def _trivial(name: str):
    """The linear solvers' trivial operation ``name``, compiled (or loaded) on first use:
    each mode loads only those it uses (a load from the disk cache costs a few ms)."""
    if name == "gettype":
        @numba.cfunc(types.int32(types.voidptr), nopython=True, cache=True)
        def gettype(ls):
            return MATRIX_EMBEDDED
        return gettype
    if name == "gettype_direct":
        @numba.cfunc(types.int32(types.voidptr), nopython=True, cache=True)
        def gettype_direct(ls):
            return DIRECT
        return gettype_direct
    if name == "zero":
        @numba.cfunc(types.int32(types.voidptr), nopython=True, cache=True)
        def _zero(ls):
            return 0
        return _zero
    if name == "zero2":
        @numba.cfunc(types.int32(types.voidptr, types.voidptr), nopython=True, cache=True)
        def _zero2(ls, m):
            return 0
        return _zero2
    if name == "zero3":
        @numba.cfunc(types.int32(types.voidptr, types.voidptr, types.voidptr), nopython=True,
                     cache=True)
        def _zero3(ls, s1, s2):
            return 0
        return _zero3
    if name == "zero_flag":
        @numba.cfunc(types.int32(types.voidptr, types.int32), nopython=True, cache=True)
        def _zero_flag(ls, onoff):
            return 0
        return _zero_flag
    if name == "zero_norm":
        @numba.cfunc(types.float64(types.voidptr), nopython=True, cache=True)
        def _zero_norm(ls):
            return 0.0
        return _zero_norm
    raise ValueError(f"name: no trivial operation {name!r}")


# The two per-law callbacks, printed with the loop they wrap into one module that
# kelvinnet.cache names by a hash of its text (and of this file and the compiled
# linear algebra, which numba compiles into them), so numba caches them on disk.
_WRAPPER_IMPORTS = """
from kelvinnet.solvers.sundials.callbacks import (
    _IDAResFn, _PrecSetupFn, _JacFn, _block, _f64, _i64, _vec, _voidptr, nodal,
    factorize_schur, fit_ratio, load_value, subtract_load, add_inertia, _FLOATS, _NFL, _NF,
    _N, _NL, _DIM,
    _NDOF, _D, _A, _B, _TAUS, _GAMMAS, _YOF, _FORCE, _FVEC, _LOCAL, _FDS, _SIGDD, _CJIDA,
    _TLAST, _NY, _BLKTAB, _BW, _BA, _BB, _BD, _BTAUS, _BGAMMAS, _BQ0, _BNL, _BN, _BLINKS,
    _BLOCAL, _BFDS, _BSIGDD)
import numpy as np
"""

_RESIDUAL = """
@numba.cfunc(_IDAResFn, nopython=True, cache=True)
def residual(t, yy, yp, rr, ud):
    P = _block(ud)
    F = _f64(P[_FLOATS], _NFL)
    nf, N, nl = P[_NF], P[_N], P[_NL]
    ny = P[_NY]
    y, ydot, out = _vec(P, yy, ny), _vec(P, yp, ny), _vec(P, rr, ny)
    value = load_value(P, F, t)
    u = nodal(P, F, y, value)
    D = numba.carray(_voidptr(P[_D]), (P[_DIM], nl), np.float64)
    loop(u, y, ydot, _i64(P[_A], nl), _i64(P[_B], nl), D, _f64(P[_TAUS], N),
         _f64(P[_GAMMAS], N), _i64(P[_YOF], P[_NDOF]), nf, out)
    subtract_load(P, value, out)
{inertia}    return 0
"""

# Several materials: one printed loop per block (loop0, loop1, ..), each over its own
# links, arms and Q (the block table's entries for block {i}); the residual zeroes the
# forces once and each block adds its links' (residual_source with zero=False).
_BLOCK_RESIDUAL_HEAD = """
@numba.cfunc(_IDAResFn, nopython=True, cache=True)
def residual(t, yy, yp, rr, ud):
    P = _block(ud)
    F = _f64(P[_FLOATS], _NFL)
    nf, dim = P[_NF], P[_DIM]
    ny = P[_NY]
    y, ydot, out = _vec(P, yy, ny), _vec(P, yp, ny), _vec(P, rr, ny)
    value = load_value(P, F, t)
    u = nodal(P, F, y, value)
    yof = _i64(P[_YOF], P[_NDOF])
    T = _i64(P[_BLKTAB], {nb} * _BW)
    out[:nf] = 0.0
"""
_BLOCK_RESIDUAL_CALL = """    o = {i} * _BW
    nl, N = T[o + _BNL], T[o + _BN]
    loop{i}(u, y, ydot, _i64(T[o + _BA], nl), _i64(T[o + _BB], nl),
          numba.carray(_voidptr(T[o + _BD]), (dim, nl), np.float64), _f64(T[o + _BTAUS], N),
          _f64(T[o + _BGAMMAS], N), yof, T[o + _BQ0], out)
"""
_BLOCK_RESIDUAL_TAIL = """    subtract_load(P, value, out)
{inertia}    return 0
"""
# The setup: each block's derivative loop into its scratch (block link order), copied
# to the network's link order, where factorize_schur assembles the Schur complement.
_BLOCK_PSETUP_HEAD = """
@numba.cfunc(_PrecSetupFn, nopython=True, cache=True)
def psetup(t, yy, yp, rr, cj, ud):
    P = _block(ud)
    F = _f64(P[_FLOATS], _NFL)
    nf, nla, dim = P[_NF], P[_NL], P[_DIM]
    y = _vec(P, yy, P[_NY])
    u = nodal(P, F, y, load_value(P, F, t))
    local = numba.carray(_voidptr(P[_LOCAL]), (dim, dim, nla), np.float64)
    f_dS = numba.carray(_voidptr(P[_FDS]), (dim, nla), np.float64)
    sig_dd = numba.carray(_voidptr(P[_SIGDD]), (dim, nla), np.float64)
    T = _i64(P[_BLKTAB], {nb} * _BW)
"""
_BLOCK_PSETUP_CALL = """    o = {i} * _BW
    nl = T[o + _BNL]
    bl = numba.carray(_voidptr(T[o + _BLOCAL]), (dim, dim, nl), np.float64)
    bf = numba.carray(_voidptr(T[o + _BFDS]), (dim, nl), np.float64)
    bs = numba.carray(_voidptr(T[o + _BSIGDD]), (dim, nl), np.float64)
    loop{i}(u, y, _i64(T[o + _BA], nl), _i64(T[o + _BB], nl),
          numba.carray(_voidptr(T[o + _BD]), (dim, nl), np.float64), T[o + _BQ0],
          T[o + _BN], bl, bf, bs)
    links = _i64(T[o + _BLINKS], nl)
    for k in range(nl):
        lk = links[k]
        for i in range(dim):
            f_dS[i, lk] = bf[i, k]
            sig_dd[i, lk] = bs[i, k]
            for j in range(dim):
                local[i, j, lk] = bl[i, j, k]
"""
_BLOCK_PSETUP_TAIL = """    return factorize_schur(P, F, t, cj, {kind}, {blocks})
"""

# The two setups of one law (GMRES's preconditioner setup, IDA's Jacobian callback) start
# alike: the per-link derivatives at y, into the block.
_SETUP_DERIVATIVES = """    P = _block(ud)
    F = _f64(P[_FLOATS], _NFL)
    nf, N, nl, dim = P[_NF], P[_N], P[_NL], P[_DIM]
    y = _vec(P, yy, P[_NY])
    u = nodal(P, F, y, load_value(P, F, t))
    loop(u, y, _i64(P[_A], nl), _i64(P[_B], nl),
         numba.carray(_voidptr(P[_D]), (dim, nl), np.float64), nf, N,
         numba.carray(_voidptr(P[_LOCAL]), (dim, dim, nl), np.float64),
         numba.carray(_voidptr(P[_FDS]), (dim, nl), np.float64),
         numba.carray(_voidptr(P[_SIGDD]), (dim, nl), np.float64))
"""

_PSETUP = """
@numba.cfunc(_PrecSetupFn, nopython=True, cache=True)
def psetup(t, yy, yp, rr, cj, ud):
""" + _SETUP_DERIVATIVES + """    return factorize_schur(P, F, t, cj, {kind}, {blocks})
"""

_JACSETUP = """
@numba.cfunc(_JacFn, nopython=True, cache=True)
def jacsetup(t, cj, yy, yp, rr, Jm, ud, t1, t2, t3):
""" + _SETUP_DERIVATIVES + """    fit_ratio(P, F, cj)
    F[_CJIDA] = cj
    F[_TLAST] = np.nan
    return factorize_schur(P, F, t, cj, {kind}, {blocks})
"""

_DEPENDS = ("kelvinnet.solvers.sundials.callbacks", "kelvinnet.assembly.compiled",
            "kelvinnet.assembly.sparse_ldl")


#: The residual's mass and damping terms (:func:`add_inertia`), printed into the residual
#: of a scene with inertia only (without, ``P[_NV]`` and ``P[_NDAMP]`` are 0 and it adds
#: nothing).
_INERTIA = "    add_inertia(P, y, ydot, out)\n"


@lru_cache(maxsize=64)
def residual_callback(expressions, dim: int, inertia: bool = True):
    """The residual callback for one link law: IDA's residual, the loop printed from
    the law's sympy expressions (:func:`kelvinnet.symbolic.loops.residual_source`)
    plus the load, and with ``inertia`` the mass and damping terms; compiled once per law
    and cached on disk."""
    source = (_loop_import(residual_loop(expressions, dim)) + _WRAPPER_IMPORTS
              + _RESIDUAL.replace("{inertia}", _INERTIA if inertia else ""))
    return printed_module(source, "residual_callback", _DEPENDS).residual


@lru_cache(maxsize=64)
def setup_callback(expressions, dim: int, direct: bool = True, kind: int = _BAND):
    """The setup callback for one non-affine link law: the per-link derivatives at
    ``y`` (:func:`kelvinnet.symbolic.loops.jacobian_source`), then the Schur complement
    at ``cj`` factorized (:func:`factorize_schur`: banded Cholesky or the compiled
    supernodal sparse Cholesky), which the solves use until IDA asks for the next setup.  With
    ``direct``, IDA's Jacobian callback (``IDALsJacFn``: IDA calls it where it sets its
    direct solvers up, :func:`.entry.linear_solver_ops`), else GMRES's preconditioner setup
    (``IDALsPrecSetupFn``).  ``kind``: the factorization, ``_BAND`` or ``_SPLDL``
    (``P[_KIND]``), the only one compiled in.  Compiled once per law and kinds, cached
    on disk."""
    if kind not in (_BAND, _SPLDL):
        raise ValueError(f"kind: _BAND or _SPLDL, not {kind!r}")
    wrapper, name = (_JACSETUP, "jacsetup") if direct else (_PSETUP, "psetup")
    source = (_loop_import(jacobian_loop(expressions, dim)) + _WRAPPER_IMPORTS
              + wrapper.format(kind=int(kind), blocks=0))
    return getattr(printed_module(source, "setup_callback", _DEPENDS), name)


def _loop_import(loop, name: str = "loop") -> str:
    """The import, as ``name``, of a printed loop of :mod:`kelvinnet.symbolic.loops`
    from its own printed module (imported already: the loop exists), so that the
    callback and the Python side share one compiled loop instead of each compiling its
    copy.  The module's name holds the hash of the loop's source, so the callback's
    source, and with it its disk-cache entry, changes with the loop."""
    module = loop.py_func.__module__
    if sys.modules.get(module) is None or getattr(sys.modules[module], "loop", None) is not loop:
        raise RuntimeError(f"the printed loop's module {module!r} is not imported")
    return f"import numba\nfrom {module} import loop as {name}\n"


@lru_cache(maxsize=64)
def block_residual_callback(expressions: tuple, dim: int, inertia: bool = True):
    """:func:`residual_callback` for several materials: one printed residual loop per
    block law (``expressions`` in block order), called over each block's links."""
    loops = "".join(_loop_import(residual_loop(ex, dim, False), f"loop{i}")
                    for i, ex in enumerate(expressions))
    body = (_BLOCK_RESIDUAL_HEAD.format(nb=len(expressions))
            + "".join(_BLOCK_RESIDUAL_CALL.format(i=i) for i in range(len(expressions)))
            + _BLOCK_RESIDUAL_TAIL.replace("{inertia}", _INERTIA if inertia else ""))
    source = "import numba\n" + loops + _WRAPPER_IMPORTS + body
    return printed_module(source, "block_residual_callback", _DEPENDS).residual


@lru_cache(maxsize=64)
def block_setup_callback(expressions: tuple, dim: int, kind: int = _BAND):
    """:func:`setup_callback` for several materials: each block's printed derivative
    loop, then the Schur complement with ``beta(cj)`` per link factorized as ``kind``."""
    if kind not in (_BAND, _SPLDL):
        raise ValueError(f"kind: _BAND or _SPLDL, not {kind!r}")
    loops = "".join(_loop_import(jacobian_loop(ex, dim), f"loop{i}")
                    for i, ex in enumerate(expressions))
    body = (_BLOCK_PSETUP_HEAD.format(nb=len(expressions))
            + "".join(_BLOCK_PSETUP_CALL.format(i=i) for i in range(len(expressions)))
            + _BLOCK_PSETUP_TAIL.format(kind=int(kind), blocks=1))
    source = "import numba\n" + loops + _WRAPPER_IMPORTS + body
    return printed_module(source, "block_setup_callback", _DEPENDS).psetup
