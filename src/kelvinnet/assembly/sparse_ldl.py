"""A sparse Cholesky ``P^T A P = L L^T`` of the displacement system for repeated numeric
refactorization: the symbolic analysis (fill-reducing ordering, elimination tree,
supernodes and their row structure) once in Python, the numeric factorization and the
solves as compiled (numba) loops that a SUNDIALS callback can call with no Python in
between.

**Ordering.**  Nested dissection where every unknown has a position (the nodes of a
network): the node graph (the unknowns of one node kept together) is cut recursively
at the median of its widest coordinate, the separator (the nodes of the smaller side
adjacent to the other side: one plane of a lattice) ordered after both halves, small
leaves in their natural order.  On a lattice this is George's nested dissection, whose
fill grows like ``n log n`` in 2-D and ``n^{4/3}`` in 3-D, against minimum degree's
faster growth in 3-D (figures in BENCHMARKS.md).  Without positions, SuperLU's minimum
degree on ``A + A^T`` (``MMD_AT_PLUS_A``, from one SuperLU factorization of a
diagonally dominant matrix of the pattern: minimum degree depends on the pattern only).
Either order is then post-ordered on its elimination tree, which keeps the fill and
makes each supernode's columns contiguous.

**Numeric phase.**  Left-looking supernodal Cholesky (the scheme of CHOLMOD's
``cholmod_super_numeric``; Y. Chen, T. A. Davis, W. W. Hager, S. Rajamanickam, ACM TOMS
35(3), 2008): fundamental supernodes with relaxed amalgamation (CHOLMOD's default
rules), each stored as a dense column-major block of its rows; a supernode receives the
updates of its descendants as ``dsyrk`` and ``dgemm`` products scattered into it, then
``dpotrf`` factorizes its diagonal block and ``dtrsm`` its rows below.  The BLAS and
LAPACK routines are scipy's own (``scipy.linalg.cython_blas`` / ``cython_lapack``),
called by address: the addresses sit in the integer block the compiled code reads, so
the machine code is cached on disk once per machine.  No pivoting: the displacement
system is symmetric, and positive definite while the network is stable; a pivot that
is not positive (``dpotrf``) or not finite (checked after it) stops the factorization and is
reported, so a caller can fall back to a pivoting solver (a limit point).

The factor lives in two flat arrays, so a callback sees it through two addresses: an
int64 *integer block* (sizes, the BLAS addresses, the supernodes, their row indices and
the workspace; :data:`_HEADER` slots then the arrays) and a float64 *float block*
(``L``'s supernodes, the update buffer, the solve's workspace).
"""

from __future__ import annotations

import ctypes as C
import sys
import threading
import weakref

import numba
import numpy as np
import scipy.sparse as sps
from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

from ..cache import install
from ..native import capsule_address as _capsule_address
from ..native import voidptr

install()  # numba caches these under the user's cache directory (kelvinnet.cache)

__all__ = ["SparseLDLPattern", "SparseLDL", "NotPositiveDefinite", "supernodal_factor",
           "supernodal_solve", "nested_dissection", "ldl_symbolic"]


# -- foreign calls by address ---------------------------------------------------------
_voidptr = voidptr()  # an integer address as a ``void*`` (numba intrinsic)


def _void_call(nargs):
    """An intrinsic calling ``void fn(void* x nargs)`` at an int64 address, every
    argument an int64 address (Fortran BLAS/LAPACK: all arguments by reference)."""
    def typer(typingctx, fn, *args):
        sig = types.none(types.int64, *([types.int64] * nargs))

        def codegen(context, builder, signature, cargs):
            fnty = ir.FunctionType(ir.VoidType(), [cgutils.voidptr_t] * nargs)
            ptrs = [builder.inttoptr(a, cgutils.voidptr_t) for a in cargs[1:]]
            builder.call(builder.inttoptr(cargs[0], fnty.as_pointer()), ptrs)
            return context.get_dummy_value()

        return sig, codegen
    return typer


@intrinsic
def _call5(typingctx, fn, a1, a2, a3, a4, a5):
    return _void_call(5)(typingctx, fn, a1, a2, a3, a4, a5)


@intrinsic
def _call8(typingctx, fn, a1, a2, a3, a4, a5, a6, a7, a8):
    return _void_call(8)(typingctx, fn, a1, a2, a3, a4, a5, a6, a7, a8)


@intrinsic
def _call9(typingctx, fn, a1, a2, a3, a4, a5, a6, a7, a8, a9):
    return _void_call(9)(typingctx, fn, a1, a2, a3, a4, a5, a6, a7, a8, a9)


@intrinsic
def _call10(typingctx, fn, a1, a2, a3, a4, a5, a6, a7, a8, a9, a10):
    return _void_call(10)(typingctx, fn, a1, a2, a3, a4, a5, a6, a7, a8, a9, a10)


@intrinsic
def _call11(typingctx, fn, a1, a2, a3, a4, a5, a6, a7, a8, a9, a10, a11):
    return _void_call(11)(typingctx, fn, a1, a2, a3, a4, a5, a6, a7, a8, a9, a10, a11)


@intrinsic
def _call13(typingctx, fn, a1, a2, a3, a4, a5, a6, a7, a8, a9, a10, a11, a12, a13):
    return _void_call(13)(typingctx, fn, a1, a2, a3, a4, a5, a6, a7, a8, a9, a10, a11,
                          a12, a13)


@intrinsic
def _call_i_i(typingctx, fn, a):
    """``int fn(int)`` at an int64 address."""
    sig = types.int32(types.int64, types.int32)

    def codegen(context, builder, signature, args):
        fnty = ir.FunctionType(ir.IntType(32), [ir.IntType(32)])
        return builder.call(builder.inttoptr(args[0], fnty.as_pointer()), [args[1]])

    return sig, codegen


def _threads_address() -> int:
    """The address of ``openblas_set_num_threads_local`` in scipy's OpenBLAS (0 when
    scipy links another BLAS): the factorization runs its BLAS calls on one thread,
    because most of them are small and OpenBLAS's threads cost more than they save on
    them (ten to a hundred times more on a loaded machine: BENCHMARKS.md)."""
    import glob
    import os

    import scipy

    libs = os.path.join(os.path.dirname(os.path.dirname(scipy.__file__)), "scipy.libs")
    for path in sorted(glob.glob(os.path.join(libs, "*openblas*.so*"))):
        try:
            lib = C.CDLL(path)
            return C.cast(lib.openblas_set_num_threads_local, C.c_void_p).value or 0
        except (OSError, AttributeError):
            continue
    return 0


def blas_addresses() -> tuple[int, int, int, int]:
    """Addresses of scipy's ``dgemm``, ``dsyrk``, ``dpotrf`` and ``dtrsm``."""
    from scipy.linalg import cython_blas, cython_lapack

    return (_capsule_address(cython_blas, "dgemm"), _capsule_address(cython_blas, "dsyrk"),
            _capsule_address(cython_lapack, "dpotrf"), _capsule_address(cython_blas, "dtrsm"))


def solve_addresses() -> tuple[int, int]:
    """Addresses of scipy's ``dtrsv`` and ``dgemv`` (the solve's routines)."""
    from scipy.linalg import cython_blas

    return _capsule_address(cython_blas, "dtrsv"), _capsule_address(cython_blas, "dgemv")


# -- the integer block ------------------------------------------------------------------
# Header slots: total length, n, supernodes, L's float count, update buffer length,
# the four routines' addresses, OpenBLAS's thread setting (0: none), the offsets of the
# arrays in the block, then the solve's two routines' addresses.
(_TOTAL, _N, _NS, _LNZ, _CSIZE, _DGEMM, _DSYRK, _DPOTRF, _DTRSM, _THREADS, _OSUP, _OLPI, _OLPX,
 _OLS, _OCOLS, _OPERM, _OMAP, _OHEAD, _ONEXT, _OLPOS, _OARGS, _DTRSV, _DGEMV, _HEADER) = range(24)
# The int32 argument slots (two per int64 argument slot of the block): the characters
# BLAS reads by reference, then the integer arguments.
_A_L, _A_N, _A_T, _A_R, _A_M, _A_NN, _A_K, _A_LDA, _A_LDB, _A_LDC, _A_INFO, _A_INC, _NARGS = \
    range(13)


@numba.njit(cache=True)
def ldl_symbolic(n, Ap, Ai, parent, lnz, flag):
    """Elimination tree ``parent`` (-1 at a root) and the column counts ``lnz`` of the
    strictly lower ``L`` of the matrix whose upper triangle (diagonal included) is the
    CSC ``Ap, Ai`` (T. A. Davis's LDL); ``flag`` is workspace of ``n``."""
    for k in range(n):
        parent[k] = -1
        flag[k] = k
        lnz[k] = 0
        for p in range(Ap[k], Ap[k + 1]):
            i = Ai[p]
            while i < k and flag[i] != k:  # walk up the tree from i to the root of row k
                if parent[i] == -1:
                    parent[i] = k
                lnz[i] += 1
                flag[i] = k
                i = parent[i]


@numba.njit(cache=True)
def _counting_sort(keys, n, order):
    """``order`` (entry numbers) stably sorted by ``keys[order]`` (each in ``0..n-1``),
    and where each key's run starts (``n + 1`` offsets): a counting sort, linear in
    the entries."""
    start = np.zeros(n + 1, np.int64)
    for t in range(order.shape[0]):
        start[keys[order[t]] + 1] += 1
    for i in range(n):
        start[i + 1] += start[i]
    fill = start[:n].copy()
    out = np.empty(order.shape[0], np.int64)
    for t in range(order.shape[0]):
        e = order[t]
        out[fill[keys[e]]] = e
        fill[keys[e]] += 1
    return out, start


@numba.njit(cache=True)
def _csc_sorted(r, c, n):
    """The CSC ``(indptr, indices)`` of the ``n x n`` pattern with entries
    ``(r[e], c[e])``: by column, rows increasing within each column (``lexsort((r, c))``
    as two stable counting sorts, by row and then by column: linear in the entries,
    where the sort is ``n log n`` and the slowest step of the analysis)."""
    by_row, _ = _counting_sort(r, n, np.arange(r.shape[0]))
    by_col, indptr = _counting_sort(c, n, by_row)
    indices = np.empty(by_col.shape[0], np.int64)
    for k in range(by_col.shape[0]):
        indices[k] = r[by_col[k]]
    return indptr, indices


@numba.njit(cache=True)
def _postorder(parent):
    """A post-order of the forest ``parent`` (children in increasing order)."""
    n = parent.shape[0]
    head = np.full(n, -1, np.int64)
    nxt = np.full(n, -1, np.int64)
    for j in range(n - 1, -1, -1):
        p = parent[j]
        if p >= 0:
            nxt[j] = head[p]
            head[p] = j
    post = np.empty(n, np.int64)
    stack = np.empty(n, np.int64)
    k = 0
    for root in range(n):
        if parent[root] >= 0:
            continue
        top = 0
        stack[0] = root
        while top >= 0:
            v = stack[top]
            c = head[v]
            if c == -1:
                top -= 1
                post[k] = v
                k += 1
            else:
                head[v] = nxt[c]
                top += 1
                stack[top] = c
    return post


@numba.njit(cache=True)
def _supernodes(parent, cc, nrelax0, nrelax1, nrelax2, zrelax0, zrelax1, zrelax2):
    """Fundamental supernodes of a post-ordered elimination tree with column counts
    ``cc`` (diagonal included), then relaxed amalgamation of a supernode with its parent
    when the parent's columns follow its own (CHOLMOD's rules: merge when the result has
    at most ``nrelax0`` columns, or at most ``nrelax1`` with a fraction of explicit
    zeros below ``zrelax0``, at most ``nrelax2`` below ``zrelax1``, or any size below
    ``zrelax2``).  Returns the first column of each supernode (and ``n`` last) and each
    supernode's row count."""
    n = parent.shape[0]
    nchild = np.zeros(n, np.int64)
    for j in range(n):
        if parent[j] >= 0:
            nchild[parent[j]] += 1
    start = np.empty(n + 1, np.int64)
    ns = 0
    for j in range(n):
        if not (j > 0 and parent[j - 1] == j and cc[j - 1] == cc[j] + 1 and nchild[j] == 1):
            start[ns] = j
            ns += 1
    start[ns] = n
    # per fundamental supernode: columns, rows, entries, parent supernode
    col_sup = np.empty(n, np.int64)
    for s in range(ns):
        for j in range(start[s], start[s + 1]):
            col_sup[j] = s
    ncol = np.empty(ns, np.int64)
    nrow = np.empty(ns, np.int64)
    nzs = np.empty(ns, np.float64)
    spar = np.empty(ns, np.int64)
    for s in range(ns):
        ncol[s] = start[s + 1] - start[s]
        nrow[s] = cc[start[s]]
        nzs[s] = 0.0
        for j in range(start[s], start[s + 1]):
            nzs[s] += cc[j]
        last = start[s + 1] - 1
        spar[s] = col_sup[parent[last]] if parent[last] >= 0 else -1
    # merged[s]: s was absorbed into s + 1's group; walk down from the top
    merged = np.zeros(ns, np.bool_)
    gcol = ncol.copy()
    grow = nrow.copy()
    gnz = nzs.copy()
    for s in range(ns - 2, -1, -1):
        if spar[s] != s + 1:
            continue
        g = s + 1  # s + 1 heads its group (the group lies above s + 1): its totals sit there
        k = ncol[s] + gcol[g]
        r = ncol[s] + grow[g]
        full = k * r - k * (k - 1) / 2.0
        z = (full - (nzs[s] + gnz[g])) / full
        if (k <= nrelax0 or (k <= nrelax1 and z < zrelax0) or (k <= nrelax2 and z < zrelax1)
                or z < zrelax2):
            merged[s] = True
            gcol[s], grow[s], gnz[s] = k, r, nzs[s] + gnz[g]  # s now heads the group
    first = np.empty(ns + 1, np.int64)
    rows = np.empty(ns, np.int64)
    m = 0
    s = 0
    while s < ns:
        first[m] = start[s]
        rows[m] = grow[s]
        t = s
        while t < ns and merged[t]:
            t += 1
        s = t + 1
        m += 1
    first[m] = n
    return first[: m + 1].copy(), rows[:m].copy()


@numba.njit(cache=True)
def _row_structure(n, first, nrows, Lp, Li, parent):
    """The row indices of each supernode (its own columns first, then the rows below in
    increasing order) from the strictly lower pattern ``Lp, Li`` of the permuted matrix
    (CSC by column) and the elimination tree: the union of its columns' entries and its
    children's rows below it.  Returns ``(Lpi, Ls, col_sup)``."""
    ns = first.shape[0] - 1
    col_sup = np.empty(n, np.int64)
    for s in range(ns):
        for j in range(first[s], first[s + 1]):
            col_sup[j] = s
    Lpi = np.zeros(ns + 1, np.int64)
    for s in range(ns):
        Lpi[s + 1] = Lpi[s] + nrows[s]
    Ls = np.empty(Lpi[ns], np.int64)
    # children lists of the supernodal tree
    head = np.full(ns, -1, np.int64)
    nxt = np.full(ns, -1, np.int64)
    for s in range(ns - 1, -1, -1):
        last = first[s + 1] - 1
        if parent[last] >= 0:
            p = col_sup[parent[last]]
            nxt[s] = head[p]
            head[p] = s
    mark = np.full(n, -1, np.int64)
    buf = np.empty(n, np.int64)
    for s in range(ns):
        f, l = first[s], first[s + 1]
        cnt = 0
        for j in range(f, l):
            mark[j] = s
        for j in range(f, l):
            for p in range(Lp[j], Lp[j + 1]):
                i = Li[p]
                if i >= l and mark[i] != s:
                    mark[i] = s
                    buf[cnt] = i
                    cnt += 1
        c = head[s]
        while c != -1:
            for p in range(Lpi[c], Lpi[c + 1]):
                i = Ls[p]
                if i >= l and mark[i] != s:
                    mark[i] = s
                    buf[cnt] = i
                    cnt += 1
            c = nxt[c]
        if cnt + (l - f) != nrows[s]:
            return Lpi, Ls, col_sup, s + 1  # the predicted count is wrong: a bug
        q = Lpi[s]
        for j in range(f, l):
            Ls[q] = j
            q += 1
        for i in np.sort(buf[:cnt]):  # a loop, not a slice copy, as in _graph
            Ls[q] = i
            q += 1
    return Lpi, Ls, col_sup, 0


@numba.njit(cache=True)
def _positions(rows, cols, first, Lpi, Lpx, Ls, col_sup, n):
    """Position in the float block of each lower-triangle entry ``(rows[e], cols[e])``
    (``rows >= cols``) of the permuted matrix."""
    out = np.empty(rows.shape[0], np.int64)
    where = np.empty(n, np.int64)
    order, _ = _counting_sort(cols, n, np.arange(cols.shape[0]))  # grouped by column
    s_prev = -1
    for t in range(order.shape[0]):
        e = order[t]
        c = cols[e]
        s = col_sup[c]
        if s != s_prev:
            for k in range(Lpi[s], Lpi[s + 1]):
                where[Ls[k]] = k - Lpi[s]
            s_prev = s
        nsrow = Lpi[s + 1] - Lpi[s]
        out[e] = Lpx[s] + (c - first[s]) * nsrow + where[rows[e]]
    return out


# -- numeric phase ------------------------------------------------------------------------
@numba.njit(cache=True)
def supernodal_factor(ib, fb):
    """``P^T A P = L L^T`` in place: ``fb[:lnz]`` holds the permuted matrix's lower
    triangle scattered into the supernodes (zeros elsewhere: :attr:`SparseLDLPattern.flat`),
    and ends holding ``L``.  ``ib`` is the pattern's integer block, whose workspace this
    uses.  Returns 0, or ``k + 1`` for the first elimination step ``k`` whose pivot is
    not positive or not finite (``A`` is not positive definite)."""
    n, ns, lnz = ib[_N], ib[_NS], ib[_LNZ]
    sup = ib[ib[_OSUP]: ib[_OSUP] + ns + 1]
    Lpi = ib[ib[_OLPI]: ib[_OLPI] + ns + 1]
    Lpx = ib[ib[_OLPX]: ib[_OLPX] + ns + 1]
    Ls = ib[ib[_OLS]: ib[_OLS] + Lpi[ns]]
    col_sup = ib[ib[_OCOLS]: ib[_OCOLS] + n]
    Map = ib[ib[_OMAP]: ib[_OMAP] + n]
    Head = ib[ib[_OHEAD]: ib[_OHEAD] + ns]
    Next = ib[ib[_ONEXT]: ib[_ONEXT] + ns]
    Lpos = ib[ib[_OLPOS]: ib[_OLPOS] + ns]
    ia = ib.ctypes.data + 8 * ib[_OARGS]  # int32 argument slots
    args = numba.carray(_voidptr(ia), (_NARGS,), np.int32)
    args[_A_L], args[_A_N], args[_A_T], args[_A_R] = 76, 78, 84, 82  # L N T R
    fa = fb.ctypes.data
    Lx = fb[:lnz]
    Cb = fb[lnz: lnz + ib[_CSIZE]]
    caddr = fa + 8 * lnz
    one = fa + 8 * (lnz + ib[_CSIZE])  # 1.0, then 0.0
    fb[lnz + ib[_CSIZE]] = 1.0
    fb[lnz + ib[_CSIZE] + 1] = 0.0
    for s in range(ns):
        Head[s] = -1
    threads = _call_i_i(ib[_THREADS], np.int32(1)) if ib[_THREADS] else 0
    info = _factor_loop(ib, fb, n, ns, lnz, sup, Lpi, Lpx, Ls, col_sup, Map, Head, Next,
                        Lpos, args, ia, fa, Lx, Cb, caddr, one)
    if ib[_THREADS]:
        _call_i_i(ib[_THREADS], np.int32(threads))
    return info


@numba.njit(cache=True)
def _factor_loop(ib, fb, n, ns, lnz, sup, Lpi, Lpx, Ls, col_sup, Map, Head, Next, Lpos,
                 args, ia, fa, Lx, Cb, caddr, one):
    zero = one + 8
    aL, aN, aT, aR = ia + 4 * _A_L, ia + 4 * _A_N, ia + 4 * _A_T, ia + 4 * _A_R
    aM, aNN, aK = ia + 4 * _A_M, ia + 4 * _A_NN, ia + 4 * _A_K
    aLDA, aLDB, aLDC, aINFO = ia + 4 * _A_LDA, ia + 4 * _A_LDB, ia + 4 * _A_LDC, ia + 4 * _A_INFO
    for s in range(ns):
        k1, k2 = sup[s], sup[s + 1]
        nscol = k2 - k1
        psi = Lpi[s]
        nsrow = Lpi[s + 1] - psi
        psx = Lpx[s]
        for k in range(nsrow):
            Map[Ls[psi + k]] = k
        d = Head[s]
        Head[s] = -1
        while d != -1:
            dnext = Next[d]
            ndcol = sup[d + 1] - sup[d]
            pdi = Lpi[d]
            pdend = Lpi[d + 1]
            ndrow = pdend - pdi
            pdi1 = pdi + Lpos[d]
            pdi2 = pdi1
            while pdi2 < pdend and Ls[pdi2] < k2:
                pdi2 += 1
            ndrow1 = pdi2 - pdi1
            ndrow2 = pdend - pdi1
            ndrow3 = ndrow2 - ndrow1
            a0 = fa + 8 * (Lpx[d] + Lpos[d])  # L_d's rows from pdi1, column-major, ld ndrow
            if ndrow1 * ndcol <= 16:  # a tiny update: a BLAS call costs more than it
                for j in range(ndrow1):
                    for i in range(j, ndrow2):
                        acc = 0.0
                        for k in range(ndcol):
                            acc += (Lx[Lpx[d] + Lpos[d] + i + k * ndrow]
                                    * Lx[Lpx[d] + Lpos[d] + j + k * ndrow])
                        Cb[i + j * ndrow2] = acc
            else:
                args[_A_NN], args[_A_K], args[_A_LDA], args[_A_LDC] = ndrow1, ndcol, ndrow, ndrow2
                _call10(ib[_DSYRK], aL, aN, aNN, aK, one, a0, aLDA, zero, caddr, aLDC)
                if ndrow3 > 0:
                    args[_A_M], args[_A_NN], args[_A_K] = ndrow3, ndrow1, ndcol
                    args[_A_LDA], args[_A_LDB], args[_A_LDC] = ndrow, ndrow, ndrow2
                    _call13(ib[_DGEMM], aN, aT, aM, aNN, aK, one, a0 + 8 * ndrow1, aLDA, a0,
                            aLDB, zero, caddr + 8 * ndrow1, aLDC)
            for j in range(ndrow1):
                base = psx + (Ls[pdi1 + j] - k1) * nsrow
                for i in range(j, ndrow2):
                    Lx[base + Map[Ls[pdi1 + i]]] -= Cb[i + j * ndrow2]
            Lpos[d] = pdi2 - pdi
            if Lpos[d] < ndrow:
                t = col_sup[Ls[pdi2]]
                Next[d] = Head[t]
                Head[t] = d
            d = dnext
        args[_A_NN], args[_A_LDA], args[_A_INFO] = nscol, nsrow, 0
        _call5(ib[_DPOTRF], aL, aNN, fa + 8 * psx, aLDA, aINFO)
        if args[_A_INFO] != 0:
            return k1 + args[_A_INFO]
        for j in range(nscol):  # OpenBLAS's dpotrf passes a NaN pivot (reference LAPACK
            if not np.isfinite(Lx[psx + j * (nsrow + 1)]):  # would not): check them all
                return k1 + j + 1
        if nsrow > nscol:
            args[_A_M], args[_A_NN], args[_A_LDA], args[_A_LDB] = nsrow - nscol, nscol, nsrow, nsrow
            _call11(ib[_DTRSM], aR, aL, aT, aN, aM, aNN, one, fa + 8 * psx, aLDA,
                    fa + 8 * (psx + nscol), aLDB)
            Lpos[s] = nscol
            t = col_sup[Ls[psi + nscol]]
            Next[s] = Head[t]
            Head[t] = s
    return 0


@numba.njit(cache=True)
def supernodal_solve(ib, fb, b, out):
    """``out = A^-1 b`` from :func:`supernodal_factor`'s ``L`` (``P^T A P = L L^T``):
    forward and backward by supernodes, each one's diagonal block by ``dtrsv`` and its
    rows below by one ``dgemv`` (the rectangle read once, contiguously, per direction);
    their rows' entries of ``x`` scattered from and gathered into a contiguous buffer
    (the update buffer).  Supernodes of a few entries take plain loops, cheaper than a
    BLAS call.  ``out`` may be ``b``."""
    n = ib[_N]
    perm = ib[ib[_OPERM]: ib[_OPERM] + n]
    w0 = ib[_LNZ] + ib[_CSIZE] + 3
    x = fb[w0: w0 + n]
    for i in range(n):
        x[i] = b[perm[i]]
    # one OpenBLAS thread, as in the factorization: dgemv's threads cost more than they
    # save on these sizes
    threads = _call_i_i(ib[_THREADS], np.int32(1)) if ib[_THREADS] else 0
    _solve_loop(ib, fb, x)
    if ib[_THREADS]:
        _call_i_i(ib[_THREADS], np.int32(threads))
    for i in range(n):
        out[perm[i]] = x[i]


@numba.njit(cache=True)
def _solve_loop(ib, fb, x):
    ns, lnz, csize = ib[_NS], ib[_LNZ], ib[_CSIZE]
    sup = ib[ib[_OSUP]: ib[_OSUP] + ns + 1]
    Lpi = ib[ib[_OLPI]: ib[_OLPI] + ns + 1]
    Lpx = ib[ib[_OLPX]: ib[_OLPX] + ns + 1]
    Ls = ib[ib[_OLS]: ib[_OLS] + Lpi[ns]]
    t = fb[lnz: lnz + csize]
    L = fb[:lnz]
    fa = fb.ctypes.data
    one = fa + 8 * (lnz + csize)  # 1.0, 0.0, -1.0
    zero, mone = one + 8, one + 16
    fb[lnz + csize], fb[lnz + csize + 1], fb[lnz + csize + 2] = 1.0, 0.0, -1.0
    xa = fa + 8 * (lnz + csize + 3)
    ia = ib.ctypes.data + 8 * ib[_OARGS]
    args = numba.carray(_voidptr(ia), (_NARGS,), np.int32)
    args[_A_L], args[_A_N], args[_A_T], args[_A_INC] = 76, 78, 84, 1
    aL, aN, aT, aINC = ia + 4 * _A_L, ia + 4 * _A_N, ia + 4 * _A_T, ia + 4 * _A_INC
    aM, aNN, aLDA = ia + 4 * _A_M, ia + 4 * _A_NN, ia + 4 * _A_LDA
    for s in range(ns):
        k1, k2 = sup[s], sup[s + 1]
        nscol = k2 - k1
        psi, nsrow, psx = Lpi[s], Lpi[s + 1] - Lpi[s], Lpx[s]
        nb = nsrow - nscol
        if nsrow * nscol <= 32:
            for i in range(nb):
                t[i] = 0.0
            for j in range(nscol):  # L11 y = x1 and t = L21 y, by columns
                c = psx + j * nsrow
                yj = x[k1 + j] / L[c + j]
                x[k1 + j] = yj
                for i in range(j + 1, nscol):
                    x[k1 + i] -= L[c + i] * yj
                c += nscol
                for i in range(nb):
                    t[i] += L[c + i] * yj
        else:
            args[_A_NN], args[_A_LDA] = nscol, nsrow
            _call8(ib[_DTRSV], aL, aN, aN, aNN, fa + 8 * psx, aLDA, xa + 8 * k1, aINC)
            if nb > 0:
                args[_A_M] = nb
                _call11(ib[_DGEMV], aN, aM, aNN, one, fa + 8 * (psx + nscol), aLDA,
                        xa + 8 * k1, aINC, zero, fa + 8 * lnz, aINC)
        for i in range(nb):
            x[Ls[psi + nscol + i]] -= t[i]
    for s in range(ns - 1, -1, -1):
        k1, k2 = sup[s], sup[s + 1]
        nscol = k2 - k1
        psi, nsrow, psx = Lpi[s], Lpi[s + 1] - Lpi[s], Lpx[s]
        nb = nsrow - nscol
        for i in range(nb):
            t[i] = x[Ls[psi + nscol + i]]
        if nsrow * nscol <= 32:
            for j in range(nscol - 1, -1, -1):  # L^T by dot products with the same columns
                c = psx + j * nsrow
                acc = x[k1 + j]
                for i in range(nb):
                    acc -= L[c + nscol + i] * t[i]
                for i in range(j + 1, nscol):
                    acc -= L[c + i] * x[k1 + i]
                x[k1 + j] = acc / L[c + j]
        else:
            args[_A_NN], args[_A_LDA] = nscol, nsrow
            if nb > 0:
                args[_A_M] = nb
                _call11(ib[_DGEMV], aT, aM, aNN, mone, fa + 8 * (psx + nscol), aLDA,
                        fa + 8 * lnz, aINC, one, xa + 8 * k1, aINC)
            _call8(ib[_DTRSV], aL, aT, aN, aNN, fa + 8 * psx, aLDA, xa + 8 * k1, aINC)


# -- ordering -------------------------------------------------------------------------------
def _minimum_degree(indices: np.ndarray, indptr: np.ndarray, n: int) -> np.ndarray:
    """SuperLU's minimum-degree column order on ``A + A^T`` for this pattern."""
    ones = sps.csc_matrix((np.full(len(indices), -1.0), indices, indptr), shape=(n, n))
    pattern = (abs(ones) + abs(ones.T)).tocsc()
    pattern.data[:] = -1.0
    degree = np.asarray(abs(pattern).sum(axis=0)).ravel()
    A = (pattern + sps.diags(degree + 1.0)).tocsc()  # diagonally dominant: no pivoting
    import scipy.sparse.linalg as spla  # here: the banded path never needs it (import time)

    lu = spla.splu(A, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                   options={"SymmetricMode": True})
    # perm_c[i] is the position of unknown i; the order is its inverse
    return np.argsort(lu.perm_c).astype(np.int64)


@numba.njit(cache=True)
def _bisect(nodes, X, gp, gi, side):
    """Split ``nodes`` at the median of their widest coordinate into two sides and a
    vertex separator (the nodes of the smaller boundary: those of one side adjacent to
    the other).  ``side`` is zero workspace of the node count, left zero.  Returns
    ``(a, b, sep)``; ``sep`` empty and ``a`` everything when no split exists."""
    m = nodes.shape[0]
    best, ax = 0.0, -1
    for a in range(X.shape[1]):
        lo, hi = np.inf, -np.inf
        for v in nodes:
            lo = min(lo, X[v, a])
            hi = max(hi, X[v, a])
        if hi - lo > best:
            best, ax = hi - lo, a
    empty = np.empty(0, np.int64)
    if ax < 0:
        return nodes, empty, empty
    vals = np.empty(m)
    for k in range(m):
        vals[k] = X[nodes[k], ax]
    c = np.median(vals)
    na = 0
    for k in range(m):
        if vals[k] < c:
            na += 1
    strict = na > 0
    if not strict:  # the median is the smallest value: put it on side a
        for k in range(m):
            if vals[k] <= c:
                na += 1
    for k in range(m):
        v = nodes[k]
        side[v] = 1 if (vals[k] < c if strict else vals[k] <= c) else 2
    # boundary of each side (nodes with a neighbour on the other side)
    bnd = np.zeros(m, np.int8)
    nba = nbb = 0
    for k in range(m):
        v = nodes[k]
        sv = side[v]
        for p in range(gp[v], gp[v + 1]):
            u = gi[p]
            if side[u] != 0 and side[u] != sv:
                bnd[k] = 1
                break
        if bnd[k]:
            if sv == 1:
                nba += 1
            else:
                nbb += 1
    cut = 1 if nba < nbb else 2  # the separator: the smaller boundary
    a = np.empty(m, np.int64)
    b = np.empty(m, np.int64)
    sep = np.empty(m, np.int64)
    ia = ib = isep = 0
    for k in range(m):
        v = nodes[k]
        if bnd[k] and side[v] == cut:
            sep[isep] = v
            isep += 1
        elif side[v] == 1:
            a[ia] = v
            ia += 1
        else:
            b[ib] = v
            ib += 1
        side[v] = 0
    return a[:ia], b[:ib], sep[:isep]


def nested_dissection(gp: np.ndarray, gi: np.ndarray, X: np.ndarray,
                      leaf: int = 8) -> np.ndarray:
    """A nested-dissection order of the graph ``gp, gi`` (CSR adjacency) whose vertices
    sit at the rows of ``X``: each part is split at the median of its widest
    coordinate (:func:`_bisect`), both halves ordered before the separator, parts of at
    most ``leaf`` vertices in their natural order."""
    m = X.shape[0]
    side = np.zeros(m, np.int8)
    out = np.empty(m, np.int64)
    pos = m  # filled from the end: separators last
    # an explicit stack: (nodes, state); a part's separator is placed first (from the
    # end), then its second half, then its first half
    stack = [np.arange(m, dtype=np.int64)]
    while stack:
        nodes = stack.pop()
        if nodes.size <= leaf:
            out[pos - nodes.size: pos] = nodes
            pos -= nodes.size
            continue
        a, b, sep = _bisect(nodes, X, gp, gi, side)
        if sep.size == 0 and b.size == 0:  # nothing to split on
            out[pos - nodes.size: pos] = nodes
            pos -= nodes.size
            continue
        out[pos - sep.size: pos] = sep
        pos -= sep.size
        stack.append(a)  # popped last: placed before b
        stack.append(b)
    return out


def _unique_rows(coords):
    """``np.unique(coords, axis=0, return_inverse=True)`` (the distinct rows in
    lexicographic order, and each row's index among them), by one ``lexsort`` of the
    columns: ``unique`` sorts the rows as records, several times slower."""
    X = np.asarray(coords, dtype=float)
    if X.ndim != 2 or X.shape[0] == 0:
        X, node = np.unique(X, axis=0, return_inverse=True)
        return X, node.ravel().astype(np.int64)
    order = np.lexsort(X.T[::-1])
    Xs = X[order]
    new = np.ones(X.shape[0], dtype=bool)
    new[1:] = np.any(Xs[1:] != Xs[:-1], axis=1)
    node = np.empty(X.shape[0], dtype=np.int64)
    node[order] = np.cumsum(new) - 1
    return Xs[new], node


@numba.njit(cache=True)
def _graph(r, c, m):
    """The adjacency (CSR, columns increasing, no loops, each edge once per direction)
    of the ``m``-vertex graph with edges ``(r[e], c[e])`` in both directions."""
    k = r.shape[0]
    rr = np.empty(2 * k, np.int64)
    cc = np.empty(2 * k, np.int64)
    for e in range(k):  # loops, not slice copies (numba compiles a slice copy's error)
        rr[e], rr[k + e] = r[e], c[e]
        cc[e], cc[k + e] = c[e], r[e]
    # transposed: indices are the columns of each row
    indptr, indices = _csc_sorted(cc, rr, m)
    gp = np.zeros(m + 1, np.int64)
    gi = np.empty(indices.shape[0], np.int64)
    q = 0
    for i in range(m):
        last = -1
        for p in range(indptr[i], indptr[i + 1]):
            j = indices[p]
            if j != i and j != last:
                gi[q] = j
                q += 1
            last = j
        gp[i + 1] = q
    return gp, gi[:q].copy()


def _node_order(indices, indptr, n, coords, leaf=8):
    """Nested dissection on the graph of the distinct positions of ``coords`` (the
    unknowns of one node together, in their original order)."""
    X, node = _unique_rows(coords)
    m = X.shape[0]
    cols = np.repeat(np.arange(n, dtype=np.int64), np.diff(indptr))
    rows = np.asarray(indices, dtype=np.int64)
    gp, gi = _graph(node[rows], node[cols], m)
    order = nested_dissection(gp, gi, X, leaf)
    rank = np.empty(m, dtype=np.int64)
    rank[order] = np.arange(m)
    return np.lexsort((np.arange(n), rank[node])).astype(np.int64)


# -- the symbolic analysis -----------------------------------------------------------------
class SparseLDLPattern:
    """The symbolic analysis of ``P^T A P = L L^T`` for one symmetric CSC pattern
    (``indices``, ``indptr`` of ``n x n``): the ordering, the elimination tree, the
    supernodes and their rows, where each of the pattern's entries goes in the factor's
    storage, and the cost of a factorization.  :meth:`factorize` runs the compiled
    numeric phase on one matrix of the pattern (the embedded driver calls
    :func:`supernodal_factor` and :func:`supernodal_solve` itself, on
    :attr:`int_block` and a float block of :attr:`float_size`).

    Parameters
    ----------
    indices, indptr : ndarray
        The CSC pattern (symmetric).
    n : int
        Its order.
    coords : ndarray of shape (n, d), optional
        A position per unknown (the unknowns of one node share it): nested dissection
        on these positions; without them minimum degree.
    ordering : {"auto", "nd", "mmd"}
        ``"auto"``: nested dissection when ``coords`` is given.

    Attributes
    ----------
    perm : ndarray of int64
        ``perm[k]``: the original unknown eliminated ``k``-th.
    upper, flat : ndarray of int64
        Data indices of the entries of the original pattern in one triangle (the lower
        one of the permuted matrix: each off-diagonal pair once), and their positions
        in the float block (``flat``), which the numeric phase expects zero elsewhere.
    parent : ndarray of int64
        The elimination tree of the permuted matrix.
    lnnz : int
        Entries of ``L`` below the diagonal (the exact fill, without the supernodes'
        explicit zeros).
    flops : float
        Floating-point operations of one numeric factorization (``sum c_j^2`` over the
        column counts ``c_j`` of ``L``, diagonal included: multiply-adds counted as two).
    """

    kind = "compiled-cholesky"

    def __init__(self, indices: np.ndarray, indptr: np.ndarray, n: int,
                 coords: np.ndarray | None = None, ordering: str = "auto") -> None:
        if ordering not in ("auto", "nd", "mmd"):
            raise ValueError(f"ordering: expected 'auto', 'nd' or 'mmd', got {ordering!r}")
        if ordering == "nd" and coords is None:
            raise ValueError("ordering: 'nd' needs coords")
        if coords is not None and np.shape(coords)[0] != n:
            raise ValueError(f"coords: expected {n} rows, got {np.shape(coords)[0]}")
        self.n = n
        rows = np.asarray(indices, dtype=np.int64)
        cols = np.repeat(np.arange(n, dtype=np.int64), np.diff(indptr))
        if n == 0:
            perm = np.zeros(0, np.int64)
        elif coords is not None and ordering != "mmd":
            perm = _node_order(indices, indptr, n, coords)
            self.ordering = "nested-dissection"
        else:
            perm = _minimum_degree(indices, indptr, n)
        self.ordering = "nested-dissection" if (coords is not None and ordering != "mmd") \
            else "minimum-degree"
        # post-order the elimination tree of the chosen order
        Ap, Ai = self._upper(rows, cols, perm)
        parent = np.empty(n, dtype=np.int64)
        lnz = np.empty(n, dtype=np.int64)
        flag = np.empty(n, dtype=np.int64)
        ldl_symbolic(n, Ap, Ai, parent, lnz, flag)
        post = _postorder(parent) if n else np.zeros(0, np.int64)
        self.perm = perm = perm[post]
        # A post-order is an equivalent order (the same filled graph, relabelled): the
        # tree and the column counts of the post-ordered matrix are those above, renamed
        # (checked again where the supernodes' rows are formed).
        rank = np.empty(n, dtype=np.int64)
        rank[post] = np.arange(n)
        up = parent[post]
        parent = np.where(up >= 0, rank[np.maximum(up, 0)], -1).astype(np.int64)
        lnz = lnz[post]
        self.parent = parent
        self.lnnz = int(lnz.sum())
        cc = lnz + 1
        self.flops = float(np.sum(cc.astype(float) ** 2))
        first, nrows = _supernodes(parent, cc, 4, 16, 48, 0.8, 0.1, 0.05) if n else (
            np.zeros(1, np.int64), np.zeros(0, np.int64))
        # the strictly lower pattern of the permuted matrix by column: Ai's rows of the
        # upper triangle, transposed
        inv = np.empty(n, dtype=np.int64)
        inv[perm] = np.arange(n)
        pr, pc = inv[rows], inv[cols]
        low = pr > pc
        Lp, Li = _csc_sorted(pr[low], pc[low], n)
        Lpi, Ls, col_sup, bad = _row_structure(n, first, nrows, Lp, Li, parent)
        if bad:
            raise RuntimeError(f"supernode {bad - 1}: row structure disagrees with its count")
        ns = first.size - 1
        ncol = np.diff(first)
        Lpx = np.zeros(ns + 1, np.int64)
        np.cumsum(ncol * nrows, out=Lpx[1:])
        self.nsuper = ns
        self.supernodes = first
        self.float_entries = int(Lpx[-1])  # L's storage, the supernodes' zeros included
        below = nrows - ncol
        csize = int(max(1, np.max(below * below))) if ns else 1
        self.upper = np.flatnonzero(pr >= pc).astype(np.int64)
        self.flat = _positions(pr[self.upper], pc[self.upper], first, Lpi, Lpx, Ls, col_sup, n)
        self.float_size = self.float_entries + csize + 3 + n
        header = np.zeros(_HEADER, np.int64)
        header[_N], header[_NS], header[_LNZ], header[_CSIZE] = n, ns, self.float_entries, csize
        header[_DGEMM: _DTRSM + 1] = blas_addresses()
        header[_THREADS] = _threads_address()
        header[_DTRSV], header[_DGEMV] = solve_addresses()
        parts = [first, Lpi, Lpx, Ls, col_sup, perm, np.zeros(n, np.int64),
                 np.zeros(ns, np.int64), np.zeros(ns, np.int64), np.zeros(ns, np.int64),
                 np.zeros((_NARGS + 1) // 2, np.int64)]
        offset = _HEADER
        for slot, part in zip(range(_OSUP, _OARGS + 1), parts):
            header[slot] = offset
            offset += part.size
        header[_TOTAL] = offset
        self.int_block = np.concatenate([header] + [np.asarray(p, np.int64) for p in parts])
        self.memory = 8 * (self.float_size + self.int_block.size)
        self._spare: np.ndarray | None = None
        self._spare_lock = threading.Lock()

    @staticmethod
    def _upper(rows, cols, perm):
        n = perm.size
        inv = np.empty(n, dtype=np.int64)
        inv[perm] = np.arange(n)
        pr, pc = inv[rows], inv[cols]
        keep = pr <= pc
        return _csc_sorted(pr[keep], pc[keep], n)

    def factorize(self, data: np.ndarray) -> "SparseLDL":
        """``L L^T`` of the matrix with this pattern and CSC ``data``; raises
        :class:`NotPositiveDefinite` with the failing elimination step otherwise."""
        fb = self.take_block()
        fb[self.flat] = data[self.upper]
        ib = self.int_block.copy()  # its workspace is written
        info = supernodal_factor(ib, fb)
        if info:
            self._give_back(fb)
            raise NotPositiveDefinite(info - 1)
        return SparseLDL(self, ib, fb)

    def take_block(self) -> np.ndarray:
        """A float block of :attr:`float_size`, zero in ``L``'s storage (the first
        :attr:`float_entries`): the one a dropped factorization of this pattern left,
        else a new one.

        A new block of a large pattern is fresh memory, whose every page faults on its
        first write (a factorization writes all of ``L``), and the kernel zeroes each
        page then: on the 20^3 lattice (108 MB) about a fifth of a factorization's time
        in a solve, against a few milliseconds to zero a warm block.  A solve's
        restarts and its embedded driver factorize one tangent after another, so each
        takes the block the last one left (:meth:`drop_spare` frees it)."""
        with self._spare_lock:
            fb, self._spare = self._spare, None
        if fb is None:
            return np.zeros(self.float_size)
        fb[: self.float_entries] = 0.0
        return fb

    def _give_back(self, fb: np.ndarray) -> None:
        """Keep ``fb``, which nothing else holds, for the next :meth:`take_block`
        (unless one is kept already)."""
        with self._spare_lock:
            if self._spare is None:
                self._spare = fb

    def drop_spare(self) -> None:
        """Free the kept block (:meth:`take_block`), for the memory between solves."""
        with self._spare_lock:
            self._spare = None


def _refs_alone() -> int:
    """What :func:`sys.getrefcount` says of an array that only a local variable holds,
    in the shape of :func:`_recycle` (the count depends on the interpreter)."""
    box = [np.empty(0)]
    fb = box.pop()
    return sys.getrefcount(fb)


_REFS_ALONE = _refs_alone()


def _recycle(pattern: SparseLDLPattern, box: list) -> None:
    """A dropped factorization's float block back to its pattern, unless anything else
    still holds it (a view of it, or a caller that kept the array)."""
    fb = box.pop()
    if sys.getrefcount(fb) == _REFS_ALONE:
        pattern._give_back(fb)


class NotPositiveDefinite(ArithmeticError):
    """A pivot of the Cholesky factorization was not positive, at elimination step
    ``step``."""

    def __init__(self, step: int) -> None:
        super().__init__(f"pivot {step} of the Cholesky factorization is not positive")
        self.step = step


class SparseLDL:
    """One numeric factorization from :meth:`SparseLDLPattern.factorize`."""

    kind = "compiled-cholesky"

    def __init__(self, pattern: SparseLDLPattern, ib: np.ndarray, fb: np.ndarray) -> None:
        self.pattern, self.int_block = pattern, ib
        # When this factorization is dropped, its float block goes back to the pattern
        # for the next one (SparseLDLPattern.take_block), if nothing else holds it; the
        # box, which the finalizer empties, is the factorization's only reference to it.
        self._box = [fb]
        fin = weakref.finalize(self, _recycle, pattern, self._box)
        fin.atexit = False

    @property
    def float_block(self) -> np.ndarray:
        """``L``'s supernodes and the solve's workspace (:func:`supernodal_factor`)."""
        return self._box[0]

    def solve(self, b: np.ndarray) -> np.ndarray:
        b = np.ascontiguousarray(b, dtype=float)
        out = np.empty_like(b)
        supernodal_solve(self.int_block, self.float_block, b, out)
        return out

    def L(self) -> sps.csc_matrix:
        """``L`` (diagonal included) as a CSC matrix of the permuted order."""
        p = self.pattern
        ib = self.int_block
        first = p.supernodes
        Lpi = ib[ib[_OLPI]: ib[_OLPI] + p.nsuper + 1]
        Lpx = ib[ib[_OLPX]: ib[_OLPX] + p.nsuper + 1]
        Ls = ib[ib[_OLS]: ib[_OLS] + Lpi[-1]]
        r, c, v = [], [], []
        for s in range(p.nsuper):
            nsrow = Lpi[s + 1] - Lpi[s]
            rows_s = Ls[Lpi[s]: Lpi[s + 1]]
            for j in range(first[s + 1] - first[s]):
                col = self.float_block[Lpx[s] + j * nsrow: Lpx[s] + (j + 1) * nsrow]
                r.append(rows_s[j:])
                c.append(np.full(nsrow - j, first[s] + j))
                v.append(col[j:])
        n = p.n
        return sps.csc_matrix((np.concatenate(v), (np.concatenate(r), np.concatenate(c))),
                              shape=(n, n))
