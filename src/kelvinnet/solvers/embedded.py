"""IDA with compiled callbacks: the block elimination of :mod:`kelvinnet.solvers.schur`
called by SUNDIALS directly, with no Python between two outputs.

Through scikit-sundae every residual, preconditioner solve and setup is a Python call,
and SUNDIALS' fused vector operations stay off.  Here the residual, the elimination
and the setup are numba C callbacks handed to IDA through the SUNDIALS C API of the
libraries in scikit-sundae's wheel (:mod:`kelvinnet.sundials`), fused operations on,
and the loop over a piece's outputs is compiled too.  Two modes:

- **Affine links** (linear strain, quadratic energy): ``J(cj)^-1`` is exact at any
  ``cj`` from one factorization of ``K_xx``, so it is IDA's linear solver itself, of
  SUNDIALS' *matrix-embedded* kind: IDA asks for ``J(cj)^-1 b`` and nothing else (no
  setup, no products, no Krylov vectors).  ``K_xx`` is applied in the callback by
  LAPACK's ``dpbtrs`` (banded Cholesky) or by two compiled triangular solves on
  SuperLU's factors (:func:`lu_solve`).
- **Otherwise**: SUNDIALS' own GMRES as on the Krylov path (left-preconditioned,
  Krylov dimension 10, IDA's difference-quotient products on the compiled residual),
  preconditioned by the elimination: ``psetup`` evaluates the per-link derivatives (a
  loop printed from the sympy expressions, :func:`kelvinnet.compiled.jacobian_loop`),
  assembles the Schur complement straight into band storage and factorizes it
  (:func:`kelvinnet.compiled.band_cholesky`); ``psolve`` applies it.  This needs the
  banded Cholesky: SuperLU cannot be refactorized from a callback.

The integration is the one of :mod:`kelvinnet.solvers.ida`, piece by piece on each
piece's own clock from the same consistent states and first steps, with the same
options, so it takes the same steps (a test checks).  :func:`embedded_unavailable`
says when it cannot run: load pieces that are not affine in ``t`` (the residual
callback evaluates the load), a band too wide for non-affine links, or no usable
SUNDIALS libraries.
"""

from __future__ import annotations

import ctypes as C
from functools import lru_cache

import numba
import numpy as np
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

from .. import sundials
from ..assembly import Assembly
from ..compiled import band_cholesky, jacobian_loop, schur_expand, schur_reduce
from .schur import SchurPreconditioner

__all__ = ["embedded_unavailable", "EmbeddedIDA", "IDAFailure", "NotPositiveDefinite",
           "keep_output", "lu_solve"]


@intrinsic
def _voidptr(typingctx, addr):
    """An integer address as a ``void*`` (to view memory the driver owns)."""
    if not isinstance(addr, types.Integer):
        return None
    sig = types.voidptr(addr)

    def codegen(context, builder, signature, args):
        return builder.inttoptr(args[0], cgutils.voidptr_t)

    return sig, codegen


@numba.njit(inline="always")
def _f64(addr, n):
    return numba.carray(_voidptr(addr), (n,), np.float64)


@numba.njit(inline="always")
def _i64(addr, n):
    return numba.carray(_voidptr(addr), (n,), np.int64)


# The parameter block: one int64 array of sizes and addresses, read by both callbacks.
(_MEM, _FLOATS, _NF, _N, _NL, _DIM, _NDOF, _NPRE, _KD, _FORCE, _U, _FREE, _PRE, _A, _B,
 _D, _TAUS, _GAMMAS, _YOF, _FVEC, _FDS, _SIGDD, _W, _RHS, _INVDQ, _GINVDQ, _FACTOR,
 _PERM, _TMP, _LAPI, _UPLO, _KIND, _LP, _LI, _LX, _UP, _UI, _UX, _PERMR, _PERMC, _LNNZ,
 _UNNZ, _AFFINE, _LOCAL, _NUP, _UFLAT, _SCP, _SCI, _SCX, _SCNNZ, _NP) = range(51)
# The float block: the piece's load as value = c0 + c1 t (local clock), the cj the
# elimination is set for, and the time at which a refactorization failed (NaN if none).
_C0, _C1, _SIGN, _RATIO, _CJ, _SCALE, _CJOUT, _NOTPD, _NFL = range(9)

_BAND, _LU = 0, 1  # how the displacement system is factorized (P[_KIND])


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
def keep_output(y, nf, N, x_row, s_row):
    """What the output fields need from a state: the free displacements and the arm
    sums (numpy slicing and a product took 22 us per output on the 20 x 20 lattice)."""
    x_row[:] = y[:nf]
    for k in range(s_row.shape[0]):
        acc = 0.0
        for n in range(N):
            acc += y[nf + k * N + n]
        s_row[k] = acc


@numba.njit(inline="always")
def _nodal(P, F, y, value):
    """Full nodal displacements (prescribed ones from the load) into the block's ``u``."""
    u = _f64(P[_U], P[_NDOF])
    free = _i64(P[_FREE], P[_NF])
    for i in range(P[_NF]):
        u[free[i]] = y[i]
    pre = _i64(P[_PRE], P[_NPRE])
    for i in range(P[_NPRE]):
        u[pre[i]] = F[_SIGN] * value
    return u


@numba.njit(inline="always")
def _set_cj(P, F, cj, ratio):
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


_IDAResFn = types.int32(types.float64, types.voidptr, types.voidptr, types.voidptr,
                        types.voidptr)
_SolveFn = types.int32(types.voidptr, types.voidptr, types.voidptr, types.voidptr,
                       types.float64)
_PrecSetupFn = types.int32(types.float64, types.voidptr, types.voidptr, types.voidptr,
                           types.float64, types.voidptr)
_PrecSolveFn = types.int32(types.float64, types.voidptr, types.voidptr, types.voidptr,
                           types.voidptr, types.voidptr, types.float64, types.float64,
                           types.voidptr)


def _lapack_dpbtrs():
    """LAPACK's banded Cholesky solve from scipy's own LAPACK (the one BandedCholesky
    calls), as a ctypes function a numba callback can call."""
    from scipy.linalg import cython_lapack

    capsule = cython_lapack.__pyx_capi__["dpbtrs"]
    get = C.pythonapi.PyCapsule_GetPointer
    get.restype, get.argtypes = C.c_void_p, [C.py_object, C.c_char_p]
    name = C.pythonapi.PyCapsule_GetName
    name.restype, name.argtypes = C.c_char_p, [C.py_object]
    addr = get(capsule, name(capsule))
    return C.CFUNCTYPE(None, *([C.c_void_p] * 9))(addr)


_CALLBACKS: dict = {}


def _callbacks(asm: Assembly):
    """The residual and solve callbacks for this link law (compiled once per process:
    they embed the addresses of this process's SUNDIALS and LAPACK functions)."""
    key = (asm.kernels.expressions, asm.dim)
    if key in _CALLBACKS:
        return _CALLBACKS[key]
    lib = sundials.load()
    # Fresh prototypes with void* arguments only (what the callbacks pass).
    get_data = C.CFUNCTYPE(C.c_void_p, C.c_void_p)(lib.address(lib.core, "N_VGetArrayPointer"))
    get_cj = C.CFUNCTYPE(C.c_int, C.c_void_p, C.c_void_p)(lib.address(lib.ida, "IDAGetCurrentCj"))
    dpbtrs = _lapack_dpbtrs()
    loop = asm._residual_loop

    @numba.cfunc(_IDAResFn, nopython=True)
    def residual(t, yy, yp, rr, ud):
        P = numba.carray(ud, (_NP,), np.int64)
        F = _f64(P[_FLOATS], _NFL)
        nf, N, nl = P[_NF], P[_N], P[_NL]
        ny = nf + nl * N
        y = numba.carray(_voidptr(get_data(yy)), (ny,), np.float64)
        ydot = numba.carray(_voidptr(get_data(yp)), (ny,), np.float64)
        out = numba.carray(_voidptr(get_data(rr)), (ny,), np.float64)
        value = F[_C0] + F[_C1] * t
        u = _nodal(P, F, y, value)
        dim = P[_DIM]
        D = numba.carray(_voidptr(P[_D]), (dim, nl), np.float64)
        loop(u, y, ydot, _i64(P[_A], nl), _i64(P[_B], nl), D, _f64(P[_TAUS], N),
             _f64(P[_GAMMAS], N), _i64(P[_YOF], P[_NDOF]), nf, out)
        if P[_FORCE]:
            fvec = _f64(P[_FVEC], nf)
            for i in range(nf):
                out[i] -= value * fvec[i]
        return 0

    @numba.njit
    def apply_inverse(P, F, bv, xv):
        """``xv = J^-1 bv`` by block elimination, with ``D_q`` and the factorization as
        last set (:func:`_set_cj`, the constant ``K_xx`` or the last ``psetup``)."""
        nf, N, nl, dim = P[_NF], P[_N], P[_NL], P[_DIM]
        inv_dq, g_inv_dq = _f64(P[_INVDQ], N), _f64(P[_GINVDQ], N)
        a, bb = _i64(P[_A], nl), _i64(P[_B], nl)
        yof = _i64(P[_YOF], P[_NDOF])
        f_dS = numba.carray(_voidptr(P[_FDS]), (dim, nl), np.float64)
        sig_dd = numba.carray(_voidptr(P[_SIGDD]), (dim, nl), np.float64)
        w, rhs = _f64(P[_W], nl * N), _f64(P[_RHS], nf)
        schur_reduce(bv, nf, N, inv_dq, f_dS, a, bb, dim, yof, w, rhs)
        tmp = _f64(P[_TMP], nf)
        inv_scale = 1.0 / F[_SCALE]
        if P[_KIND] == _BAND:
            perm = _i64(P[_PERM], nf)
            for i in range(nf):
                tmp[i] = rhs[perm[i]]
            lap = P[_LAPI]  # int32 n, kd, nrhs, ldab, ldb, info
            dpbtrs(_voidptr(P[_UPLO]), _voidptr(lap), _voidptr(lap + 4), _voidptr(lap + 8),
                   _voidptr(P[_FACTOR]), _voidptr(lap + 12), _voidptr(P[_TMP]),
                   _voidptr(lap + 16), _voidptr(lap + 20))
            if numba.carray(_voidptr(lap + 20), (1,), np.int32)[0] != 0:
                return -1
            for i in range(nf):
                rhs[perm[i]] = tmp[i] * inv_scale
        else:
            lnz, unz = P[_LNNZ], P[_UNNZ]
            lu_solve(_i64(P[_LP], nf + 1), _i64(P[_LI], lnz), _f64(P[_LX], lnz),
                     _i64(P[_UP], nf + 1), _i64(P[_UI], unz), _f64(P[_UX], unz),
                     _i64(P[_PERMR], nf), _i64(P[_PERMC], nf), rhs, tmp, rhs)
            for i in range(nf):
                rhs[i] *= inv_scale
        schur_expand(rhs, nf, N, g_inv_dq, sig_dd, a, bb, dim, yof, w, xv)
        return 0

    @numba.cfunc(_SolveFn, nopython=True)
    def solve(ls, A, x, b, tol):
        """Affine links: the linear solver's solve, exact at IDA's current ``cj``."""
        P = numba.carray(_voidptr(numba.carray(ls, (1,), np.int64)[0]), (_NP,), np.int64)
        F = _f64(P[_FLOATS], _NFL)
        ny = P[_NF] + P[_NL] * P[_N]
        if get_cj(_voidptr(P[_MEM]), _voidptr(P[_FLOATS] + 8 * _CJOUT)) != 0:
            return -1
        if F[_CJOUT] != F[_CJ]:
            _set_cj(P, F, F[_CJOUT], F[_RATIO])
        return apply_inverse(P, F, numba.carray(_voidptr(get_data(b)), (ny,), np.float64),
                             numba.carray(_voidptr(get_data(x)), (ny,), np.float64))

    @numba.cfunc(_PrecSolveFn, nopython=True)
    def psolve(t, yy, yp, rr, rvec, zvec, cj, delta, ud):
        """Non-affine links: GMRES's preconditioner, exact at the last setup."""
        P = numba.carray(ud, (_NP,), np.int64)
        ny = P[_NF] + P[_NL] * P[_N]
        return apply_inverse(P, _f64(P[_FLOATS], _NFL),
                             numba.carray(_voidptr(get_data(rvec)), (ny,), np.float64),
                             numba.carray(_voidptr(get_data(zvec)), (ny,), np.float64))

    derivatives = jacobian_loop(asm.kernels.expressions, asm.dim)

    @numba.cfunc(_PrecSetupFn, nopython=True)
    def psetup(t, yy, yp, rr, cj, ud):
        """Non-affine links: the Schur complement ``S(y, cj)`` assembled straight into
        band storage and factorized (IDA calls this when it wants a new preconditioner;
        the solves use it, at this ``cj``, until the next call)."""
        P = numba.carray(ud, (_NP,), np.int64)
        F = _f64(P[_FLOATS], _NFL)
        nf, N, nl, dim, kd = P[_NF], P[_N], P[_NL], P[_DIM], P[_KD]
        y = numba.carray(_voidptr(get_data(yy)), (nf + nl * N,), np.float64)
        u = _nodal(P, F, y, F[_C0] + F[_C1] * t)
        local = numba.carray(_voidptr(P[_LOCAL]), (dim, dim, nl), np.float64)
        f_dS = numba.carray(_voidptr(P[_FDS]), (dim, nl), np.float64)
        sig_dd = numba.carray(_voidptr(P[_SIGDD]), (dim, nl), np.float64)
        D = numba.carray(_voidptr(P[_D]), (dim, nl), np.float64)
        derivatives(u, y, _i64(P[_A], nl), _i64(P[_B], nl), D, nf, N, local, f_dS, sig_dd)
        beta = _set_cj(P, F, cj, 0.0)
        for i in range(dim):
            for j in range(dim):
                for k in range(nl):
                    local[i, j, k] += beta * f_dS[i, k] * sig_dd[j, k]
        band = _f64(P[_FACTOR], nf * (kd + 1))
        band[:] = 0.0
        flat, sp, si, sx = _i64(P[_UFLAT], P[_NUP]), _i64(P[_SCP], P[_NUP] + 1), \
            _i64(P[_SCI], P[_SCNNZ]), _f64(P[_SCX], P[_SCNNZ])
        kflat = _f64(P[_LOCAL], dim * dim * nl)
        for e in range(P[_NUP]):
            acc = 0.0
            for q in range(sp[e], sp[e + 1]):
                acc += sx[q] * kflat[si[q]]
            band[flat[e]] = acc
        if band_cholesky(numba.carray(_voidptr(P[_FACTOR]), (nf, kd + 1), np.float64), kd) != 0:
            F[_NOTPD] = t
            return -1
        return 0

    @numba.cfunc(types.int32(types.voidptr), nopython=True)
    def gettype(ls):
        return sundials.MATRIX_EMBEDDED

    @numba.cfunc(types.int32(types.voidptr), nopython=True)
    def zero(ls):
        return 0

    @numba.cfunc(types.int32(types.voidptr, types.voidptr), nopython=True)
    def zero2(ls, m):
        return 0

    @numba.cfunc(types.int32(types.voidptr, types.voidptr, types.voidptr), nopython=True)
    def zero3(ls, s1, s2):
        return 0

    @numba.cfunc(types.int32(types.voidptr, types.int32), nopython=True)
    def zero_flag(ls, onoff):
        return 0

    @numba.cfunc(types.float64(types.voidptr), nopython=True)
    def zero_norm(ls):
        return 0.0

    ops = {"gettype": gettype, "solve": solve, "initialize": zero, "setup": zero2,
           "setscalingvectors": zero3, "setzeroguess": zero_flag, "numiters": zero,
           "resnorm": zero_norm, "lastflag": zero}
    _CALLBACKS[key] = (residual, (psetup, psolve), ops)
    return _CALLBACKS[key]


@lru_cache(maxsize=1)
def _output_loop():
    """The loop over a piece's outputs, compiled: one IDASolve call per output in
    normal mode (IDA interpolates), and the kept rows, with no Python in between."""
    lib = sundials.load()
    ida_solve = C.CFUNCTYPE(C.c_int, C.c_void_p, C.c_double, C.c_void_p, C.c_void_p,
                            C.c_void_p, C.c_int)(lib.address(lib.ida, "IDASolve"))
    normal = sundials.IDA_NORMAL

    @numba.njit
    def loop(mem, times, yy, yp, y, nf, N, X, S, targets, tret):
        for i in range(times.shape[0]):
            flag = ida_solve(_voidptr(mem), times[i], _voidptr(tret.ctypes.data),
                             _voidptr(yy), _voidptr(yp), normal)
            if flag < 0:
                return flag
            if i < targets.shape[0]:
                keep_output(y, nf, N, X[targets[i]], S[targets[i]])
        return 0

    return loop


def embedded_unavailable(asm: Assembly, pre: SchurPreconditioner, pieces) -> str | None:
    """Why the embedded driver cannot run this scene (``None`` when it can)."""
    if asm.N == 0:
        return "the scene has no internal variables"
    if any(p.affine is None for p in pieces):
        return "a load piece is not affine in t (a compiled callback evaluates the load)"
    if pre.exact_for_any_cj:
        if getattr(pre.lu, "kind", None) not in ("banded-cholesky", "superlu"):
            return "the displacement system has no factorization the callbacks can apply"
    elif not asm._factorizer.band:
        return ("the links are not affine and the displacement system's band is too wide "
                "for the banded Cholesky (SuperLU cannot be refactorized from a callback)")
    try:
        sundials.load()
    except sundials.SundialsUnavailable as exc:
        return str(exc)
    return None


class NotPositiveDefinite(Exception):
    """The Schur complement lost positive definiteness at local time ``t_local`` (a limit
    point or loss of stability; the Krylov path factorizes it by SuperLU instead)."""

    def __init__(self, t_local: float) -> None:
        super().__init__(t_local)
        self.t_local = t_local


class EmbeddedIDA:
    """One IDA instance with compiled callbacks for one assembly; :meth:`run_piece`
    integrates one load piece.  Owns every array the callbacks read (they see only
    addresses) and frees the SUNDIALS objects in :meth:`close`.

    Affine links: a matrix-embedded linear solver, exact at IDA's current ``cj`` with
    the one factorization of ``K_xx`` (banded Cholesky or SuperLU's factors).  Otherwise
    SUNDIALS' own GMRES, as on the Krylov path (left-preconditioned, Krylov dimension
    10, IDA's difference-quotient products, which call the compiled residual), with the
    block elimination as its preconditioner: ``psetup`` assembles and factorizes the
    Schur complement at ``(y, cj)`` whenever IDA asks, ``psolve`` applies it.  (A
    direct solver with the same factorization, IDA's modified Newton, took 1.8 times
    the steps on M3 at the same rtol, like the whole-system SuperLU path: the stale
    matrix's Newton error enters IDA's error estimate.)
    """

    def __init__(self, asm: Assembly, pre: SchurPreconditioner, rtol: float,
                 atol: np.ndarray, max_num_steps: int) -> None:
        self.lib = lib = sundials.load()
        residual, (psetup, psolve), ops = _callbacks(asm)
        self._keep = []  # arrays whose addresses the callbacks hold
        self.asm = asm
        self.affine = pre.exact_for_any_cj
        nf, N, nl, dim = asm.n_free, asm.N, asm.n_links, asm.dim

        def arr(x, dtype=np.float64, order="C"):
            a = np.array(x, dtype=dtype, order=order, copy=True)
            self._keep.append(a)
            return a.ctypes.data

        self.floats = np.zeros(_NFL)
        self.floats[_SIGN] = asm.prescribed_sign
        self.floats[_RATIO] = pre._fixed_ratio if self.affine else 0.0
        self.floats[_CJ] = np.nan  # forces the first cj update
        self.floats[_NOTPD] = np.nan
        P = np.zeros(_NP, dtype=np.int64)
        P[_FLOATS] = self.floats.ctypes.data
        P[_NF], P[_N], P[_NL], P[_DIM] = nf, N, nl, dim
        P[_NDOF] = asm.n_nodes * dim
        P[_NPRE] = asm.prescribed_dofs.size
        P[_FORCE] = asm.scene.control == "force"
        P[_AFFINE] = self.affine
        P[_U] = arr(np.zeros(P[_NDOF]))
        P[_FREE] = arr(asm.free_dofs, np.int64)
        P[_PRE] = arr(asm.prescribed_dofs, np.int64)
        P[_A], P[_B] = arr(asm.a, np.int64), arr(asm.b, np.int64)
        P[_D] = arr(asm._D)
        P[_TAUS], P[_GAMMAS] = arr(asm.taus), arr(asm.gammas)
        P[_YOF] = arr(asm.y_of_dof, np.int64)
        P[_FVEC] = arr(asm.force_vector if asm.scene.control == "force" else np.zeros(nf))
        P[_W], P[_RHS] = arr(np.zeros(nl * N)), arr(np.zeros(nf))
        P[_INVDQ], P[_GINVDQ] = arr(np.zeros(N)), arr(np.zeros(N))
        P[_TMP] = arr(np.zeros(nf))
        P[_UPLO] = arr(np.frombuffer(b"U\0", dtype=np.uint8), np.uint8)
        if self.affine:
            P[_FDS], P[_SIGDD] = arr(pre.f_dS), arr(pre.sig_dd)
            self._constant_factor(P, pre.lu, arr)
        else:
            self._band_assembly(P, arr)
        self.P = P
        self._callbacks = (residual, psetup, psolve, ops)  # alive while IDA may call them

        self.ctx = C.c_void_p()
        self._check(lib.core.SUNContext_Create(0, C.byref(self.ctx)), "SUNContext_Create")
        # SUNDIALS would print its errors to stderr; the driver reports them itself.
        lib.core.SUNContext_ClearErrHandlers(self.ctx)
        ny = asm.n_y
        self.yy, self.yp, self.atol, self.ids = (lib.nvec.N_VNew_Serial(ny, self.ctx)
                                                 for _ in range(4))
        for v in (self.yy, self.yp, self.atol, self.ids):
            lib.nvec.N_VEnableFusedOps_Serial(v, 1)
        self.y = self._view(self.yy)
        self.ydot = self._view(self.yp)
        self._view(self.atol)[:] = atol
        ids = self._view(self.ids)
        ids[:] = 1.0
        ids[asm.algebraic_idx] = 0.0  # the displacements: algebraic
        if self.affine:
            self.ls = lib.core.SUNLinSolNewEmpty(self.ctx)
            layout = lib.linear_solver_ops_layout()
            fields = C.cast(self.ls, C.POINTER(C.c_void_p))
            fields[0] = P.ctypes.data  # the solver's content: the parameter block
            table = C.cast(fields[layout["ops_slot"]], C.POINTER(C.c_void_p))
            for name, fn in ops.items():
                table[layout[name]] = fn.address
        else:
            self.ls = lib.spgmr.SUNLinSol_SPGMR(self.yy, sundials.PREC_LEFT, 10, self.ctx)

        self.mem = C.c_void_p(lib.ida.IDACreate(self.ctx))
        P[_MEM] = self.mem.value
        self._initialized = False
        self.rtol, self.max_num_steps = float(rtol), int(max_num_steps)
        self._residual_address = residual.address
        self._precond = (psetup.address, psolve.address)
        self._tret = np.zeros(1)

    @staticmethod
    def _constant_factor(P: np.ndarray, lu, arr) -> None:
        """The one factorization of ``K_xx`` (affine links), as the solve applies it."""
        nf = int(P[_NF])
        if lu.kind == "banded-cholesky":
            P[_KIND] = _BAND
            factor = np.asfortranarray(lu._factor)  # LAPACK's upper band layout
            kd = factor.shape[0] - 1
            P[_KD] = kd
            P[_FACTOR] = arr(factor, order="F")
            P[_PERM] = arr(lu._perm, np.int64)
            P[_LAPI] = arr([nf, kd, 1, kd + 1, nf, 0], np.int32)  # n kd nrhs ldab ldb info
            return
        # SuperLU: its factors, applied by two compiled triangular solves
        P[_KIND] = _LU
        L, U = lu.lu.L.tocsc(), lu.lu.U.tocsc()
        L.sort_indices()
        U.sort_indices()
        cols = np.arange(nf)
        if not (np.array_equal(L.indices[L.indptr[:-1]], cols)
                and np.array_equal(U.indices[U.indptr[1:] - 1], cols)):
            raise RuntimeError("SuperLU's factors lack a stored diagonal")
        P[_LP], P[_LI], P[_LX] = arr(L.indptr, np.int64), arr(L.indices, np.int64), arr(L.data)
        P[_UP], P[_UI], P[_UX] = arr(U.indptr, np.int64), arr(U.indices, np.int64), arr(U.data)
        P[_LNNZ], P[_UNNZ] = L.nnz, U.nnz
        P[_PERMR], P[_PERMC] = arr(lu.lu.perm_r, np.int64), arr(lu.lu.perm_c, np.int64)

    def _band_assembly(self, P: np.ndarray, arr) -> None:
        """Non-affine links: where each per-link derivative goes in band storage.  The
        displacement system's CSC entries are a fixed sparse combination of the
        per-link ``dim x dim`` blocks (:meth:`Assembly._displacement_map`); its upper
        triangle, in the reverse Cuthill-McKee order of the factorizer, is the band."""
        asm = self.asm
        fac = asm._factorizer
        scatter, _, _ = asm._displacement_map
        upper = scatter[fac._upper].tocsr()
        upper.sort_indices()
        nf, kd = asm.n_free, fac.kd
        P[_KIND] = _BAND
        P[_KD] = kd
        P[_FACTOR] = arr(np.zeros(nf * (kd + 1)))  # rows of B = columns of LAPACK's band
        P[_PERM] = arr(fac._perm, np.int64)
        P[_LAPI] = arr([nf, kd, 1, kd + 1, nf, 0], np.int32)
        P[_LOCAL] = arr(np.zeros(asm.dim * asm.dim * asm.n_links))
        P[_FDS], P[_SIGDD] = (arr(np.zeros(asm.dim * asm.n_links)) for _ in range(2))
        P[_NUP] = upper.shape[0]
        P[_UFLAT] = arr(fac._flat, np.int64)
        P[_SCP], P[_SCI], P[_SCX] = (arr(upper.indptr, np.int64), arr(upper.indices, np.int64),
                                     arr(upper.data))
        P[_SCNNZ] = upper.nnz

    # -- helpers ----------------------------------------------------------------------
    def _view(self, v) -> np.ndarray:
        ptr = self.lib.core.N_VGetArrayPointer(v)
        return np.ctypeslib.as_array(C.cast(ptr, C.POINTER(C.c_double)), (self.asm.n_y,))

    def _check(self, flag: int, what: str) -> None:
        if flag < 0:
            name = self.lib.ida.IDAGetReturnFlagName(flag).decode()
            raise RuntimeError(f"{what} failed: {name} ({flag})")

    def _counter(self, fn) -> int:
        out = C.c_long()
        self._check(fn(self.mem, C.byref(out)), fn.__name__)
        return out.value

    # -- integration ------------------------------------------------------------------
    def run_piece(self, y0: np.ndarray, yp0: np.ndarray, first_step: float,
                  times: np.ndarray, load0: float, slope: float, X: np.ndarray,
                  S: np.ndarray, targets: np.ndarray) -> dict:
        """Integrate from ``(y0, yp0)`` at local time 0 through ``times`` (the last one
        is the piece's end, the stop time) under the load ``load0 + slope t``; the
        state at ``times[i]`` fills row ``targets[i]`` of ``X`` (free displacements)
        and ``S`` (arm sums) for ``i < targets.size``.  Returns the piece's counters;
        a failure raises :class:`IDAFailure` with the local time reached and IDA's
        flag name."""
        ida = self.lib.ida
        self.y[:] = y0
        self.ydot[:] = yp0
        self.floats[_C0], self.floats[_C1] = load0, slope
        if not self._initialized:
            self._check(ida.IDAInit(self.mem, self._residual_address, 0.0, self.yy, self.yp),
                        "IDAInit")
            self._check(ida.IDASVtolerances(self.mem, self.rtol, self.atol), "IDASVtolerances")
            self._check(ida.IDASetUserData(self.mem, self.P.ctypes.data), "IDASetUserData")
            self._check(ida.IDASetLinearSolver(self.mem, self.ls, None), "IDASetLinearSolver")
            if not self.affine:
                self._check(ida.IDASetPreconditioner(self.mem, *self._precond),
                            "IDASetPreconditioner")
            self._check(ida.IDASetId(self.mem, self.ids), "IDASetId")
            self._check(ida.IDASetMaxNumSteps(self.mem, self.max_num_steps),
                        "IDASetMaxNumSteps")
            self._initialized = True
        else:
            self._check(ida.IDAReInit(self.mem, 0.0, self.yy, self.yp), "IDAReInit")
        self._check(ida.IDASetInitStep(self.mem, float(first_step)), "IDASetInitStep")
        self._check(ida.IDASetStopTime(self.mem, float(times[-1])), "IDASetStopTime")
        flag = _output_loop()(self.mem.value, times, self.yy, self.yp, self.y,
                              self.asm.n_free, self.asm.N, X, S, targets, self._tret)
        if flag < 0:
            if not np.isnan(self.floats[_NOTPD]):
                raise NotPositiveDefinite(float(self.floats[_NOTPD]))
            reached = C.c_double()
            ida.IDAGetCurrentTime(self.mem, C.byref(reached))
            name = ida.IDAGetReturnFlagName(flag).decode()
            raise IDAFailure(reached.value, name)
        return {"steps": self._counter(ida.IDAGetNumSteps),
                "preconditioner_setups": self._counter(ida.IDAGetNumPrecEvals),
                "linear_iterations": self._counter(ida.IDAGetNumLinIters),
                "product_residual_evals": self._counter(ida.IDAGetNumLinResEvals),
                "residual_evals": self._counter(ida.IDAGetNumResEvals),
                "newton_iterations": self._counter(ida.IDAGetNumNonlinSolvIters),
                "newton_failures": self._counter(ida.IDAGetNumNonlinSolvConvFails),
                "error_test_failures": self._counter(ida.IDAGetNumErrTestFails)}

    def close(self) -> None:
        lib = self.lib
        if self.mem:
            lib.ida.IDAFree(C.byref(self.mem))
            self.mem = C.c_void_p()
        if self.ls:
            if self.affine:
                lib.core.SUNLinSolFreeEmpty(self.ls)
            else:
                lib.spgmr.SUNLinSolFree_SPGMR(self.ls)
            self.ls = None
        for v in (self.yy, self.yp, self.atol, self.ids):
            lib.core.N_VDestroy(v)
        self.yy = self.yp = self.atol = self.ids = None
        if self.ctx:
            lib.core.SUNContext_Free(C.byref(self.ctx))
            self.ctx = C.c_void_p()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class IDAFailure(Exception):
    """IDASolve failed at local time ``t_local`` with IDA's flag ``flag_name``."""

    def __init__(self, t_local: float, flag_name: str) -> None:
        super().__init__(t_local, flag_name)
        self.t_local, self.flag_name = t_local, flag_name
