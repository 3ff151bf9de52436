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
preconditioner setup (:func:`residual_callback`, :func:`setup_callback`), are printed
around the link loops of :mod:`kelvinnet.symbolic.loops` into a source file named by
its hash, and cached the same way.

This module compiles (or loads) its cached callbacks when it is imported; the driver
imports it on first use.
"""

from __future__ import annotations

from functools import lru_cache

import numba
import numpy as np
from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

from ...assembly.compiled import band_cholesky, schur_expand, schur_reduce
from ...assembly.sparse_ldl import ldl_numeric, ldl_solve_strict
from ...cache import install, printed_module
from ...symbolic.loops import JIT_LOOP, jacobian_source, residual_source
from .binding import IDA_ONE_STEP, IDA_TOO_MUCH_WORK, IDA_TSTOP_RETURN, MATRIX_EMBEDDED

install()  # before the first cache=True decorator: the cache lives in the user's cache dir

# -- the parameter block ---------------------------------------------------------------
(_MEM, _FLOATS, _NF, _N, _NL, _DIM, _NDOF, _NPRE, _KD, _FORCE, _U, _FREE, _PRE, _A, _B,
 _D, _TAUS, _GAMMAS, _YOF, _FVEC, _FDS, _SIGDD, _W, _RHS, _INVDQ, _GINVDQ, _FACTOR,
 _PERM, _TMP, _LAPI, _UPLO, _KIND, _LP, _LI, _LX, _UP, _UI, _UX, _PERMR, _PERMC, _LNNZ,
 _UNNZ, _LOCAL, _NUP, _UFLAT, _SCP, _SCI, _SCX, _SCNNZ, _PIV, _FN_DATA, _FN_CJ,
 _FN_DPBTRS, _FN_SOLVE, _FN_DKY, _MAXSTEPS, _FN_CLOCK, _TIMESPEC, _SLICE_NS,
 _FORMULA, _CUBX, _CUBC, _CUBM, _LDLWORK, _NP) = range(65)
# The float block: an affine piece's load as value = c0 + c1 t (local clock), the cj the
# elimination is set for, the time at which a refactorization failed (NaN if none), and
# the other formulas' numbers: the piece's start (their clock is global) and a harmonic
# amplitude, omega, phase and offset.
(_C0, _C1, _SIGN, _RATIO, _CJ, _SCALE, _CJOUT, _NOTPD, _T0, _HA, _HW, _HP, _HC,
 _NFL) = range(14)

# How the displacement system is factorized (P[_KIND]): banded Cholesky, SuperLU's LU or
# its L D L^T (the constant K_xx of affine links), or the compiled sparse L D L^T that
# the setup refactorizes (non-affine links off the band: kelvinnet.assembly.sparse_ldl).
_BAND, _LU, _LDL, _SPLDL = 0, 1, 2, 3
# The piece's load formula (P[_FORMULA]; kelvinnet.model.loads): c0 + c1 t; a harmonic;
# a piecewise cubic (breaks at P[_CUBX], P[_CUBM] + 1 of them; coefficients at P[_CUBC],
# scipy's PPoly layout (4, m) in C order).
_AFFINE, _HARMONIC, _CUBIC = 0, 1, 2

#: :func:`output_loop`'s return when its time slice (``P[_SLICE_NS]``) ran out before
#: the stop time: not an IDA flag (those are <= 99).
PAUSED = 1000
CLOCK_MONOTONIC = 1  # Linux's clockid_t for clock_gettime


# -- pointers ---------------------------------------------------------------------------
@intrinsic
def _voidptr(typingctx, addr):
    """An integer address as a ``void*``."""
    if not isinstance(addr, types.Integer):
        return None

    def codegen(context, builder, signature, args):
        return builder.inttoptr(args[0], cgutils.voidptr_t)

    return types.voidptr(addr), codegen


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
def _call_v_9p(typingctx, fn, a1, a2, a3, a4, a5, a6, a7, a8, a9):
    """``void fn(void* x 9)`` (LAPACK's dpbtrs, every argument by reference)."""
    sig = types.none(types.int64, *([types.voidptr] * 9))
    return sig, _indirect(sig, void=True)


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
    x_row[:] = y[:nf]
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
    as it always was; the other formulas on the global clock, ``start + t``, with the
    arithmetic of their numpy evaluation (:mod:`kelvinnet.model.loads`)."""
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
def nodal(P, F, y, value):
    """Full nodal displacements (prescribed ones from the load) into the block's ``u``."""
    u = _f64(P[_U], P[_NDOF])
    free = _i64(P[_FREE], P[_NF])
    for i in range(P[_NF]):
        u[free[i]] = y[i]
    pre = _i64(P[_PRE], P[_NPRE])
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
def apply_inverse(P, F, bv, xv):
    """``xv = J^-1 bv`` by block elimination, with ``D_q`` and the factorization as
    last set (:func:`set_cj`; the constant ``K_xx`` or the last setup)."""
    nf, N, nl, dim = P[_NF], P[_N], P[_NL], P[_DIM]
    inv_dq, g_inv_dq = _f64(P[_INVDQ], N), _f64(P[_GINVDQ], N)
    a, b = _i64(P[_A], nl), _i64(P[_B], nl)
    yof = _i64(P[_YOF], P[_NDOF])
    f_dS = numba.carray(_voidptr(P[_FDS]), (dim, nl), np.float64)
    sig_dd = numba.carray(_voidptr(P[_SIGDD]), (dim, nl), np.float64)
    w, rhs = _f64(P[_W], nl * N), _f64(P[_RHS], nf)
    schur_reduce(bv, nf, N, inv_dq, f_dS, a, b, dim, yof, w, rhs)
    tmp = _f64(P[_TMP], nf)
    inv_scale = 1.0 / F[_SCALE]
    if P[_KIND] == _BAND:
        perm = _i64(P[_PERM], nf)
        for i in range(nf):
            tmp[i] = rhs[perm[i]]
        lap = P[_LAPI]  # int32 n, kd, nrhs, ldab, ldb, info
        _call_v_9p(P[_FN_DPBTRS], _voidptr(P[_UPLO]), _voidptr(lap), _voidptr(lap + 4),
                   _voidptr(lap + 8), _voidptr(P[_FACTOR]), _voidptr(lap + 12),
                   _voidptr(P[_TMP]), _voidptr(lap + 16), _voidptr(lap + 20))
        if numba.carray(_voidptr(lap + 20), (1,), np.int32)[0] != 0:
            return -1
        for i in range(nf):
            rhs[perm[i]] = tmp[i] * inv_scale
    elif P[_KIND] == _SPLDL:
        lnz = P[_LNNZ]
        ldl_solve_strict(_i64(P[_LP], nf + 1), _i64(P[_LI], lnz), _f64(P[_LX], lnz),
                         _f64(P[_PIV], nf), _i64(P[_PERM], nf), rhs, tmp, rhs)
        for i in range(nf):
            rhs[i] *= inv_scale
    else:
        lnz = P[_LNNZ]
        if P[_KIND] == _LDL:
            ldl_solve(_i32(P[_LP], nf + 1), _i32(P[_LI], lnz), _f64(P[_LX], lnz),
                      _f64(P[_PIV], nf), _i64(P[_PERMC], nf), rhs, tmp, rhs)
        else:
            unz = P[_UNNZ]
            lu_solve(_i64(P[_LP], nf + 1), _i64(P[_LI], lnz), _f64(P[_LX], lnz),
                     _i64(P[_UP], nf + 1), _i64(P[_UI], unz), _f64(P[_UX], unz),
                     _i64(P[_PERMR], nf), _i64(P[_PERMC], nf), rhs, tmp, rhs)
        for i in range(nf):
            rhs[i] *= inv_scale
    schur_expand(rhs, nf, N, g_inv_dq, sig_dd, a, b, dim, yof, w, xv)
    return 0


@numba.njit(cache=True)
def factorize_schur(P, F, t, cj):
    """Non-affine links, after the per-link derivatives are in the block: the Schur
    complement ``S(y, cj) = K_xx + beta(cj) (dr/dS)(dsigma_e/dd)^T`` assembled (each
    upper entry a fixed combination of per-link entries) into band storage or into the
    permuted upper triangle of the sparse ``L D L^T``, and factorized there (the
    symbolic analysis was done once, at set-up).  Returns -1, and records ``t``, where
    it is not positive definite."""
    nf, nl, dim = P[_NF], P[_NL], P[_DIM]
    local = numba.carray(_voidptr(P[_LOCAL]), (dim, dim, nl), np.float64)
    f_dS = numba.carray(_voidptr(P[_FDS]), (dim, nl), np.float64)
    sig_dd = numba.carray(_voidptr(P[_SIGDD]), (dim, nl), np.float64)
    beta = set_cj(P, F, cj, 0.0)
    for i in range(dim):
        for j in range(dim):
            for k in range(nl):
                local[i, j, k] += beta * f_dS[i, k] * sig_dd[j, k]
    sparse = P[_KIND] == _SPLDL
    nup = P[_NUP]
    target = _f64(P[_FACTOR], nup if sparse else nf * (P[_KD] + 1))
    if not sparse:
        target[:] = 0.0  # the band's padding
    flat, sp = _i64(P[_UFLAT], nup), _i64(P[_SCP], nup + 1)
    si, sx = _i64(P[_SCI], P[_SCNNZ]), _f64(P[_SCX], P[_SCNNZ])
    kflat = _f64(P[_LOCAL], dim * dim * nl)
    for e in range(nup):
        acc = 0.0
        for q in range(sp[e], sp[e + 1]):
            acc += sx[q] * kflat[si[q]]
        target[flat[e]] = acc
    if sparse:
        # the integer work block: parent, counts, pattern, flags (n each), Ap (n + 1), Ai
        work = _i64(P[_LDLWORK], 5 * nf + 1 + nup)
        lnz = P[_LNNZ]
        info = ldl_numeric(nf, work[4 * nf: 5 * nf + 1], work[5 * nf + 1:], target,
                           _i64(P[_LP], nf + 1), work[:nf], work[nf: 2 * nf],
                           _i64(P[_LI], lnz), _f64(P[_LX], lnz), _f64(P[_PIV], nf),
                           _f64(P[_TMP], nf), work[2 * nf: 3 * nf], work[3 * nf: 4 * nf])
    else:
        info = band_cholesky(numba.carray(_voidptr(P[_FACTOR]), (nf, P[_KD] + 1),
                                          np.float64), P[_KD])
    if info != 0:
        F[_NOTPD] = t
        return -1
    return 0


@numba.njit(cache=True)
def output_loop(P, mem, times, yy, yp, yout, Xr, Sr, rcols, rlinks, Xf, Sf, fcols, flinks,
                frow, targets, tret, state):
    """IDA in one-step mode up to the stop time ``times[-1]``; after each step, the
    states at the outputs ``times[i]`` it passed (``i < targets.size``) are interpolated
    into ``yout`` and kept as output ``r = targets[i]``: the state columns ``rcols``
    and the arm sums of ``rlinks`` in row ``r`` of ``Xr`` and ``Sr`` (the response
    part), and where ``frow[r] >= 0`` the columns ``fcols`` and links ``flinks`` in
    row ``frow[r]`` of ``Xf`` and ``Sf`` (the field part; every free displacement and
    arm sum when those are all of them: :mod:`kelvinnet.assembly.outputs`).  (Normal mode,
    one IDASolve per output, also interpolates ``y'``, which is a large share of
    SUNDIALS' vector work when there are more outputs than steps, as on the large
    lattices; docs/developer.md.)  Returns 0 at the
    stop time, IDA's flag on failure (``IDA_TOO_MUCH_WORK`` after ``P[_MAXSTEPS]`` steps
    in the piece: unlike normal mode's limit, which counts from the last output, this
    one does not depend on where the outputs are), or :data:`PAUSED` once
    ``P[_SLICE_NS]`` nanoseconds have passed: ``state`` (next output, steps taken in the
    piece) lets the next call carry on exactly where this one stopped, and the
    return lets Python handle a signal (Ctrl-C) in between."""
    nf, N, nl = P[_NF], P[_N], P[_NL]
    ny = nf + nl * N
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


@numba.cfunc(_LinearCombinationFn, nopython=True, cache=True)
def linear_combination(nvec, c, X, z):
    """The vectors' ``nvlinearcombination`` (IDA's predictor, its interpolation
    ``IDAGetDky`` and the step's completion): :func:`combine`, 32-bit indices."""
    return combine(numba.carray(c, (nvec,), np.float64), numba.carray(X, (nvec,), np.int64),
                   _address(z), False)


@numba.cfunc(_LinearCombinationFn, nopython=True, cache=True)
def linear_combination_wide(nvec, c, X, z):
    """:func:`linear_combination` for 64-bit indices."""
    return combine(numba.carray(c, (nvec,), np.float64), numba.carray(X, (nvec,), np.int64),
                   _address(z), True)


def combination_for(index_t) -> object:
    """The :func:`linear_combination` cfunc for SUNDIALS' index type (a ctypes type)."""
    import ctypes

    return linear_combination if index_t is ctypes.c_int32 else linear_combination_wide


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


@numba.cfunc(_WrmsNormFn, nopython=True, cache=True)
def wrms_norm(x, w):
    """The vectors' ``nvwrmsnorm``: :func:`weighted_rms`, 32-bit indices."""
    return weighted_rms(_address(x), _address(w), False)


@numba.cfunc(_WrmsNormFn, nopython=True, cache=True)
def wrms_norm_wide(x, w):
    """:func:`wrms_norm` for 64-bit indices."""
    return weighted_rms(_address(x), _address(w), True)


def norm_for(index_t) -> object:
    """The :func:`wrms_norm` cfunc for SUNDIALS' index type (a ctypes type)."""
    import ctypes

    return wrms_norm if index_t is ctypes.c_int32 else wrms_norm_wide


def compile_output_loop() -> None:
    """Compile (or load) :func:`output_loop` for the argument types the driver passes,
    before a solve rather than at its first piece."""
    P, f1, i1 = types.int64[::1], types.float64[::1], types.int64[::1]
    f2 = types.float64[:, ::1]
    output_loop.compile((P, types.int64, f1, types.int64, types.int64, types.int64,
                         f2, f2, i1, i1, f2, f2, i1, i1, i1, i1, f1, i1))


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


@numba.cfunc(_SolveFn, nopython=True, cache=True)
def solve(ls, A, x, b, tol):
    """Affine links: the linear solver's solve, exact at IDA's current ``cj``."""
    P = _content(ls)
    F = _f64(P[_FLOATS], _NFL)
    ny = P[_NF] + P[_NL] * P[_N]
    if _call_i_pp(P[_FN_CJ], _voidptr(P[_MEM]), _voidptr(P[_FLOATS] + 8 * _CJOUT)) != 0:
        return -1
    if F[_CJOUT] != F[_CJ]:
        set_cj(P, F, F[_CJOUT], F[_RATIO])
    return apply_inverse(P, F, _vec(P, b, ny), _vec(P, x, ny))


@numba.cfunc(_PrecSolveFn, nopython=True, cache=True)
def psolve(t, yy, yp, rr, rvec, zvec, cj, delta, ud):
    """Non-affine links: GMRES's preconditioner, exact at the last setup."""
    P = _block(ud)
    ny = P[_NF] + P[_NL] * P[_N]
    return apply_inverse(P, _f64(P[_FLOATS], _NFL), _vec(P, rvec, ny), _vec(P, zvec, ny))


@numba.cfunc(types.int32(types.voidptr), nopython=True, cache=True)
def gettype(ls):
    return MATRIX_EMBEDDED


@numba.cfunc(types.int32(types.voidptr), nopython=True, cache=True)
def _zero(ls):
    return 0


@numba.cfunc(types.int32(types.voidptr, types.voidptr), nopython=True, cache=True)
def _zero2(ls, m):
    return 0


@numba.cfunc(types.int32(types.voidptr, types.voidptr, types.voidptr), nopython=True,
             cache=True)
def _zero3(ls, s1, s2):
    return 0


@numba.cfunc(types.int32(types.voidptr, types.int32), nopython=True, cache=True)
def _zero_flag(ls, onoff):
    return 0


@numba.cfunc(types.float64(types.voidptr), nopython=True, cache=True)
def _zero_norm(ls):
    return 0.0


#: The affine mode's SUNLinearSolver operations (the rest stay NULL): a solve, and
#: no-ops where IDA would otherwise do vector work (a scaling-vector setter is present,
#: so IDA does not compute a weight norm for the tolerance at every solve).
LINEAR_SOLVER_OPS = {"gettype": gettype, "solve": solve, "initialize": _zero,
                     "setup": _zero2, "setscalingvectors": _zero3, "setzeroguess": _zero_flag,
                     "numiters": _zero, "resnorm": _zero_norm, "lastflag": _zero}


# The two per-law callbacks, printed with the loop they wrap into one module that
# kelvinnet.cache names by a hash of its text (and of this file and the compiled
# linear algebra, which numba compiles into them), so numba caches them on disk.
_WRAPPER_IMPORTS = """
from kelvinnet.solvers.sundials.callbacks import (
    _IDAResFn, _PrecSetupFn, _block, _f64, _i64, _vec, _voidptr, nodal, factorize_schur,
    load_value, _FLOATS, _NFL, _NF, _N, _NL, _DIM, _NDOF, _D, _A, _B, _TAUS, _GAMMAS, _YOF,
    _FORCE, _FVEC, _LOCAL, _FDS, _SIGDD)
import numpy as np
"""

_RESIDUAL = """
@numba.cfunc(_IDAResFn, nopython=True, cache=True)
def residual(t, yy, yp, rr, ud):
    P = _block(ud)
    F = _f64(P[_FLOATS], _NFL)
    nf, N, nl = P[_NF], P[_N], P[_NL]
    ny = nf + nl * N
    y, ydot, out = _vec(P, yy, ny), _vec(P, yp, ny), _vec(P, rr, ny)
    value = load_value(P, F, t)
    u = nodal(P, F, y, value)
    D = numba.carray(_voidptr(P[_D]), (P[_DIM], nl), np.float64)
    loop(u, y, ydot, _i64(P[_A], nl), _i64(P[_B], nl), D, _f64(P[_TAUS], N),
         _f64(P[_GAMMAS], N), _i64(P[_YOF], P[_NDOF]), nf, out)
    if P[_FORCE]:
        fvec = _f64(P[_FVEC], nf)
        for i in range(nf):
            out[i] -= value * fvec[i]
    return 0
"""

_PSETUP = """
@numba.cfunc(_PrecSetupFn, nopython=True, cache=True)
def psetup(t, yy, yp, rr, cj, ud):
    P = _block(ud)
    F = _f64(P[_FLOATS], _NFL)
    nf, N, nl, dim = P[_NF], P[_N], P[_NL], P[_DIM]
    y = _vec(P, yy, nf + nl * N)
    u = nodal(P, F, y, load_value(P, F, t))
    loop(u, y, _i64(P[_A], nl), _i64(P[_B], nl),
         numba.carray(_voidptr(P[_D]), (dim, nl), np.float64), nf, N,
         numba.carray(_voidptr(P[_LOCAL]), (dim, dim, nl), np.float64),
         numba.carray(_voidptr(P[_FDS]), (dim, nl), np.float64),
         numba.carray(_voidptr(P[_SIGDD]), (dim, nl), np.float64))
    return factorize_schur(P, F, t, cj)
"""

_DEPENDS = ("kelvinnet.solvers.sundials.callbacks", "kelvinnet.assembly.compiled",
            "kelvinnet.assembly.sparse_ldl")


@lru_cache(maxsize=64)
def residual_callback(expressions, dim: int):
    """The residual callback for one link law: IDA's residual, the loop printed from
    the law's sympy expressions (:func:`kelvinnet.symbolic.loops.residual_source`)
    plus the load; compiled once per law and cached on disk."""
    source = residual_source(expressions, dim) + JIT_LOOP + _WRAPPER_IMPORTS + _RESIDUAL
    return printed_module(source, "residual_callback", _DEPENDS).residual


@lru_cache(maxsize=64)
def setup_callback(expressions, dim: int):
    """The preconditioner-setup callback for one non-affine link law: the per-link
    derivatives at ``y`` (:func:`kelvinnet.symbolic.loops.jacobian_source`), then the
    Schur complement at ``cj`` factorized (:func:`factorize_schur`: banded Cholesky or
    the compiled sparse ``L D L^T``), which the solves
    use until IDA asks for the next setup.  Compiled once per law, cached on disk."""
    source = jacobian_source(expressions, dim) + JIT_LOOP + _WRAPPER_IMPORTS + _PSETUP
    return printed_module(source, "setup_callback", _DEPENDS).psetup
