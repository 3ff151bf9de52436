"""The parameter block the compiled callbacks read (:mod:`.callbacks`, numba code that
SUNDIALS calls) and the driver fills (:mod:`.embedded`): its slots, the float block's,
and the codes they share, in a module of their own so that the driver can lay the
block out without importing numba.  Every constant here is compiled into the numba
callbacks, so this file is part of their cache key (:func:`kelvinnet.cache._compiled_sources_stamp`
hashes every source that mentions numba)."""

from __future__ import annotations

__all__ = [
    '_MEM', '_FLOATS', '_NF', '_N', '_NL', '_DIM', '_NDOF', '_NPRE', '_KD', '_FORCE',
    '_U', '_FREE', '_PRE', '_A', '_B', '_D', '_TAUS', '_GAMMAS', '_YOF', '_FVEC',
    '_FDS', '_SIGDD', '_W', '_RHS', '_INVDQ', '_GINVDQ', '_FACTOR', '_PERM', '_TMP',
    '_LAPI', '_UPLO', '_KIND', '_LP', '_LI', '_LX', '_UP', '_UI', '_UX', '_PERMR',
    '_PERMC', '_LNNZ', '_UNNZ', '_LOCAL', '_NUP', '_UFLAT', '_SCP', '_SCI', '_SCX',
    '_SCNNZ', '_PIV', '_FN_DATA', '_FN_CJ', '_FN_DPBTRS', '_FN_SOLVE', '_FN_DKY',
    '_MAXSTEPS', '_FN_CLOCK', '_TIMESPEC', '_SLICE_NS', '_FORMULA', '_CUBX', '_CUBC',
    '_CUBM', '_LDLWORK', '_FSIZE', '_CJFIT', '_FN_JAC', '_FN_TIME', '_FN_Y', '_PTR',
    '_NY', '_NBLK', '_BLKTAB', '_QSTART', '_QCOUNT', '_QTAU', '_QGAMMA', '_NQ',
    '_LBETA', '_NG', '_GINT', '_GFLT', '_GVAL', '_PREGRP', '_PRECOEF', '_FNNZ', '_FROW',
    '_FGRP', '_FCOEF', '_NV', '_VSTART', '_MIDX', '_MM', '_MC', '_MPOS', '_NDAMP',
    '_DIDX', '_DC', '_DPOS', '_FN_LOAD', '_NP', '_BA', '_BB', '_BD', '_BTAUS',
    '_BGAMMAS', '_BQ0', '_BNL', '_BN', '_BLINKS', '_BLOCAL', '_BFDS', '_BSIGDD', '_BW',
    '_GIW', '_GC0', '_GC1', '_GT0', '_GHA', '_GHW', '_GHP', '_GHC', '_GFW', '_C0',
    '_C1', '_SIGN', '_RATIO', '_CJ', '_SCALE', '_CJOUT', '_NOTPD', '_T0', '_HA', '_HW',
    '_HP', '_HC', '_CJ0', '_S0', '_CJIDA', '_TLAST', '_NLAST', '_REFRESH', '_TNOW',
    '_REFRESHES', '_NFL', '_BAND', '_LU', '_LDL', '_SPLDL', '_AFFINE', '_HARMONIC',
    '_CUBIC', '_LS_FAIL', 'PAUSED', 'CLOCK_MONOTONIC', '_TRIVIAL']

# -- the parameter block ---------------------------------------------------------------
(_MEM, _FLOATS, _NF, _N, _NL, _DIM, _NDOF, _NPRE, _KD, _FORCE, _U, _FREE, _PRE, _A, _B,
 _D, _TAUS, _GAMMAS, _YOF, _FVEC, _FDS, _SIGDD, _W, _RHS, _INVDQ, _GINVDQ, _FACTOR,
 _PERM, _TMP, _LAPI, _UPLO, _KIND, _LP, _LI, _LX, _UP, _UI, _UX, _PERMR, _PERMC, _LNNZ,
 _UNNZ, _LOCAL, _NUP, _UFLAT, _SCP, _SCI, _SCX, _SCNNZ, _PIV, _FN_DATA, _FN_CJ,
 _FN_DPBTRS, _FN_SOLVE, _FN_DKY, _MAXSTEPS, _FN_CLOCK, _TIMESPEC, _SLICE_NS,
 _FORMULA, _CUBX, _CUBC, _CUBM, _LDLWORK, _FSIZE, _CJFIT, _FN_JAC, _FN_TIME, _FN_Y,
 _PTR, _NY, _NBLK, _BLKTAB, _QSTART, _QCOUNT, _QTAU, _QGAMMA, _NQ, _LBETA, _NG, _GINT,
 _GFLT, _GVAL, _PREGRP, _PRECOEF, _FNNZ, _FROW, _FGRP, _FCOEF, _NV, _VSTART, _MIDX, _MM,
 _MC, _MPOS, _NDAMP, _DIDX, _DC, _DPOS, _FN_LOAD, _NP) = range(101)
# Mass and damping (P[_NV] massed free dofs, P[_NDAMP] massless damped ones;
# kelvinnet.assembly.inertia): the massed dofs' free indices, masses and dampings, their
# velocities in y from P[_VSTART]; the damped dofs' free indices and dampings; and for
# both the position of their diagonal entry in the storage the setup factorizes.
# Several materials (P[_NBLK] > 0 blocks; kelvinnet.assembly.blocks): each block's
# arrays by address in the block table P[_BLKTAB], _BW slots a block: its links' ends,
# reference vectors, arms, the offset of its Q in y, its link and arm counts, its links
# in the network, and the scratch its derivative loop writes (block link order).  Q is
# then described per link (first Q in y, arm count) and per internal variable (tau,
# gamma), and beta(cj) is per link (P[_LBETA]).
(_BA, _BB, _BD, _BTAUS, _BGAMMAS, _BQ0, _BNL, _BN, _BLINKS, _BLOCAL, _BFDS, _BSIGDD,
 _BW) = range(13)
# Load groups (P[_NG] > 0 groups; kelvinnet.assembly.loading): one formula per group in
# an int table (_GIW a group: kind, cubic breaks, cubic coefficients, cubic count) and a
# float table (_GFW a group, the load_value slots below), the values at the last time
# in P[_GVAL]; the prescribed dofs' group and coefficient; the force matrix's nonzeros
# (free row, group, coefficient).
_GIW = 4
(_GC0, _GC1, _GT0, _GHA, _GHW, _GHP, _GHC, _GFW) = range(8)
# The float block: an affine piece's load as value = c0 + c1 t (local clock), the cj the
# elimination is set for, the time at which a refactorization failed (NaN if none), and
# the other formulas' numbers: the piece's start (their clock is global) and a harmonic
# amplitude, omega, phase and offset.
(_C0, _C1, _SIGN, _RATIO, _CJ, _SCALE, _CJOUT, _NOTPD, _T0, _HA, _HW, _HP, _HC,
 _CJ0, _S0, _CJIDA, _TLAST, _NLAST, _REFRESH, _TNOW, _REFRESHES, _NFL) = range(22)

# How the displacement system is factorized (P[_KIND]): banded Cholesky, SuperLU's LU or
# its L D L^T (the constant K_xx of affine links), or the compiled supernodal sparse
# Cholesky (kelvinnet.assembly.sparse_ldl: the constant K_xx, or the Schur complement
# the setup refactorizes off the band).
_BAND, _LU, _LDL, _SPLDL = 0, 1, 2, 3
# The piece's load formula (P[_FORMULA]; kelvinnet.model.loads): c0 + c1 t; a harmonic;
# a piecewise cubic (breaks at P[_CUBX], P[_CUBM] + 1 of them; coefficients at P[_CUBC],
# scipy's PPoly layout (4, m) in C order).
_AFFINE, _HARMONIC, _CUBIC = 0, 1, 2

#: A linear solve's unrecoverable failure as IDA reads it (``SUNLS_PSOLVE_FAIL_UNREC``:
#: IDA ends the step with ``IDA_LSOLVE_FAIL``; a bare -1 is not among the codes it
#: interprets and would pass as success).
_LS_FAIL = -808

#: :func:`output_loop`'s return when its time slice (``P[_SLICE_NS]``) ran out before
#: the stop time: not an IDA flag (those are <= 99).
PAUSED = 1000
CLOCK_MONOTONIC = 1  # Linux's clockid_t for clock_gettime

#: The trivial operations of each mode's linear solver
#: (:func:`.entry.linear_solver_ops`): the SUNLinearSolver operation, then which of
#: ``callbacks._trivial`` implements it.
_TRIVIAL = {
    "exact": {"gettype": "gettype", "initialize": "zero", "setup": "zero2",
              "setscalingvectors": "zero3", "setzeroguess": "zero_flag", "numiters": "zero",
              "resnorm": "zero_norm", "lastflag": "zero"},
    "direct": {"gettype": "gettype_direct", "initialize": "zero", "setup": "zero2",
               "setzeroguess": "zero_flag", "lastflag": "zero"},
}
_TRIVIAL["lagged"] = _TRIVIAL["direct"]
