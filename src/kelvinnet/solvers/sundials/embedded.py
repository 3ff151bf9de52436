"""IDA with compiled callbacks: the block elimination of :mod:`kelvinnet.solvers.schur`
called by SUNDIALS directly, with no Python between two outputs.

Through scikit-sundae every residual, preconditioner solve and setup is a Python call,
and SUNDIALS' fused vector operations stay off.  Here the residual, the elimination
and the setup are numba C callbacks handed to IDA through the SUNDIALS C API of the
libraries in scikit-sundae's wheel (:mod:`.binding`), fused operations on,
and the loop over a piece's outputs is compiled too.  Two modes:

- **Affine links** (linear strain, quadratic energy): ``J(cj)^-1`` is exact at any
  ``cj`` from one factorization of ``K_xx``, so it is IDA's linear solver itself, of
  SUNDIALS' *matrix-embedded* kind: IDA asks for ``J(cj)^-1 b`` and nothing else (no
  setup, no products, no Krylov vectors).  ``K_xx`` is applied in the callback by
  LAPACK's ``dpbtrs`` (banded Cholesky) or by two compiled triangular solves on
  SuperLU's factors (:func:`lu_solve`).
- **Otherwise**: a direct solve (modified Newton) through IDA's direct-solver
  interface: IDA's Jacobian callback evaluates the per-link derivatives (a loop printed
  from the sympy expressions, :func:`kelvinnet.compiled.jacobian_loop`), assembles the
  Schur complement and factorizes it, by the banded Cholesky
  (:func:`kelvinnet.assembly.compiled.band_cholesky`) where the band is narrow, and
  otherwise by the compiled supernodal sparse Cholesky of
  :mod:`kelvinnet.assembly.sparse_ldl` (a cost model chooses:
  :meth:`~kelvinnet.assembly.factor.DisplacementFactorizer.band_or_sparse`), whose
  ordering and symbolic analysis are done once here; the solve applies the
  elimination, following ``cj`` between factorizations (:data:`NONAFFINE_SOLVER` says
  how, and keeps SUNDIALS' GMRES preconditioned by the same elimination as an internal
  alternative).  Neither factorization pivots: a Schur complement that is not positive
  definite (a limit point) stops the solve (:class:`NotPositiveDefinite`), and
  ``"auto"`` reruns the scene on the Krylov path, whose SuperLU pivots.

Several materials (:mod:`kelvinnet.assembly.blocks`): one printed link loop per block,
each over its own links, arms and slice of ``Q``; the affine mode where every block is
affine and they share their arms (one ``beta(cj)``, as
:class:`~kelvinnet.solvers.schur.BlockSchurPreconditioner` decides), otherwise the
refactorizing setup with ``beta(cj)`` per link.  Load groups
(:mod:`kelvinnet.assembly.loading`): the load value is one number per group, each by its
own formula (:func:`set_load`), entering the prescribed dofs and the force rows of its
group, so force and displacement control mix; reactions and responses come after, from
the kept displacements and arm sums, as on the other paths.

Mass and damping (:mod:`kelvinnet.assembly.inertia`, state ``[x, Q, v]``): the residual
adds ``m v' + c v`` to a massed dof's row and its kinematic row ``x' - v``, and ``c x'``
to a massless damped dof's row (:func:`~.callbacks.add_inertia`); the setup adds
``cj^2 m + cj c`` (``cj c``) to the diagonal of the Schur complement it factorizes, and
the solve eliminates ``v`` around it (``r_x += (cj m + c) r_v``, then
``z_v = cj z_x - r_v``), as :class:`~kelvinnet.solvers.schur.SchurPreconditioner`
does.  That diagonal depends on ``cj`` unlike ``K_xx``, so affine links refactorize too,
and the linear solve is ``"lagged"`` (IDA's modified Newton, exact at its last setup)
where it would be ``"direct"``, whose following of ``cj`` by one scale the diagonal
breaks.  The compiled output loop keeps the velocities of the kept nodes.  The
restarts at breakpoints are the Python ones of :mod:`kelvinnet.solvers.inertia`.

The callbacks themselves are in :mod:`kelvinnet.solvers.callbacks`; this module owns
the SUNDIALS objects and the memory the callbacks read.  The integration is the one of :mod:`kelvinnet.solvers.ida`, piece by piece on each
piece's own clock from the same consistent states and first steps, with the same
options, so it takes the same steps (a test checks).  :func:`embedded_unavailable`
says when it cannot run: a load piece whose formula the callbacks cannot evaluate
(they evaluate the residual's load: every formula of :mod:`kelvinnet.model.loads`,
written into the blocks by :func:`set_load`; a plain Python callable is not one), no usable
SUNDIALS libraries (:mod:`.binding` checks the release and index size), or callbacks
that fail to compile; a failure while setting the driver up is an
:class:`EmbeddedUnavailable`.  Either way nothing has been integrated, and ``"auto"``
runs the next path with the reason in the stats.  The compiled loop returns to Python
every :data:`SLICE_SECONDS`, so a Ctrl-C is handled within one slice.
"""

from __future__ import annotations

import ctypes as C
from functools import lru_cache

import numpy as np

from . import binding as sundials
from ... import native
from ...assembly import Assembly
from ...model.loads import Affine, Harmonic, PiecewiseCubic
from ..schur import SchurPreconditioner

__all__ = ["embedded_unavailable", "set_load", "EmbeddedIDA", "EmbeddedUnavailable",
           "IDAFailure", "NotPositiveDefinite"]


#: The supernodal sparse Cholesky's ``kind`` (``kelvinnet.assembly.sparse_ldl``, which
#: imports numba: the banded path never needs it).
SUPERNODAL = "compiled-cholesky"


def _lapack_address(name: str) -> int:
    """The address of a LAPACK routine in scipy's own LAPACK (the one
    :class:`kelvinnet.factor.BandedCholesky` calls): :func:`kelvinnet.native.lapack_address`."""
    return native.lapack_address(name)


def embedded_unavailable(asm: Assembly, pre: SchurPreconditioner, pieces) -> str | None:
    """Why the embedded driver cannot run this scene: every reason, joined by ``"; "``
    (no reason holds one itself; ``None`` when it can run).  The callbacks are compiled only when nothing else stands
    in the way (a compilation of seconds for a scene that cannot run would be wasted)."""
    why = []
    if asm.n_q == 0:
        why.append("the scene has no internal variables")
    unknown = [bad for bad in map(_uncompiled, pieces) if bad is not None]
    if unknown:
        kinds = ", ".join(dict.fromkeys(type(p.value).__name__ for p in unknown))
        why.append(f"the load piece from t={unknown[0].start:g} has a formula the compiled "
                   f"callbacks cannot evaluate ({kinds}: they evaluate "
                   f"{', '.join(f.__name__ for f in _COMPILED)} of kelvinnet.model.loads)")
    if pre.exact_for_any_cj:
        if getattr(pre.lu, "kind", None) not in ("banded-cholesky", "compiled-cholesky",
                                                 "sparse-ldlt", "superlu"):
            why.append("the displacement system has no factorization the callbacks can apply")
    elif not asm._factorizer.symmetric_pattern:
        why.append("the links are not affine and the displacement system's pattern is not "
                   "symmetric (the setup callback refactorizes it by a Cholesky "
                   "factorization)")
    try:
        sundials.load()
    except sundials.SundialsUnavailable as exc:
        why.append(str(exc))
    if not why:
        try:
            _compile_callbacks(asm, pre, other_loads=any(map(_other_load_needed, pieces)))
        except Exception as exc:  # numba, llvmlite or ctypes: any failure to build them
            why.append(f"the embedded callbacks failed to compile: {type(exc).__name__}: {exc}")
    return "; ".join(why) or None


def _uncompiled(piece):
    """The piece (or, under load groups, the group's piece) whose formula the compiled
    callbacks cannot evaluate; ``None`` when they evaluate every one."""
    parts = getattr(piece.value, "parts", None)  # load groups: one piece per group
    for p in (piece,) if parts is None else parts:
        if p.affine is None and type(p.formula) not in _COMPILED:
            return p
    return None


def _law_callbacks(asm: Assembly, mode: str, kind: int):
    """The residual and (non-affine links) setup callbacks of this assembly's law, or
    of its blocks' laws (several materials), for the linear solver ``mode``
    (:func:`nonaffine_mode`) and the factorization ``kind`` (:func:`factor_kind`)."""
    from . import entry as cb

    inertia = asm.inertia is not None
    if asm.blocks is None:
        ex = asm.kernels.expressions
        return (cb.residual_callback(ex, asm.dim, inertia),
                None if mode == "exact" else cb.setup_callback(ex, asm.dim, mode != "gmres",
                                                               kind))
    affine = mode == "exact"
    ex = tuple(b.kernels.expressions for b in asm.blocks)
    return (cb.block_residual_callback(ex, asm.dim, inertia),
            None if affine else cb.block_setup_callback(ex, asm.dim, kind))


#: The factorizations of the displacement system the callbacks apply, by the
#: factorization's ``kind`` (affine links: the one of ``K_xx``).
_KINDS = {"banded-cholesky": "_BAND", SUPERNODAL: "_SPLDL", "sparse-ldlt": "_LDL",
          "superlu": "_LU"}


def factor_kind(asm: Assembly, pre: SchurPreconditioner) -> int:
    """How the callbacks factorize (non-affine links) or apply (affine links) the
    displacement system, as the parameter block's ``P[_KIND]`` says: the constant the
    solve and setup callbacks are compiled for, each holding that factorization only."""
    from . import entry as cb

    if pre.exact_for_any_cj:
        return getattr(cb, _KINDS.get(getattr(pre.lu, "kind", None), "_LU"))
    return cb._BAND if setup_choice(asm)[0] else cb._SPLDL


@lru_cache(maxsize=1)
def _clock_address() -> int:
    """``clock_gettime``'s address (the output loop's time slices)."""
    return C.cast(C.CDLL(None).clock_gettime, C.c_void_p).value


def _callbacks(asm: Assembly, pre: SchurPreconditioner, index_t, mode: str | None = None
               ) -> dict:
    """Every callback this scene's driver calls, compiled (or loaded from the disk
    cache) for its linear solver, factorization and layout only: the residual and
    setup (:func:`_law_callbacks`), the linear solve and the linear solver's operations
    (:func:`~.callbacks.solve_callback`, :func:`~.entry.linear_solver_ops`), the
    output loop, and the vector operations for SUNDIALS' index type ``index_t``; for the
    linear solver ``mode`` (default :func:`nonaffine_mode`'s)."""
    from . import entry as cb

    mode = nonaffine_mode(asm, pre) if mode is None else mode
    kind = factor_kind(asm, pre)
    blocks = asm.blocks is not None
    residual, setup = _law_callbacks(asm, mode, kind)
    out = {"mode": mode, "kind": kind, "blocks": blocks, "residual": residual,
           "setup": setup, "solve": cb.solve_callback(mode, kind, blocks),
           "ops": None if mode == "gmres" else cb.linear_solver_ops(mode, kind, blocks),
           "output_loop": cb.output_loop_for(blocks),
           "combination": cb.combination_for(index_t),
           "norm": cb.norm_for(index_t) if COMPILED_NORM and pre.exact_for_any_cj else None}
    cb.compile_output_loop(blocks)
    return out


def _origin(compiled: dict) -> str:
    """``"native"`` when every entry point of ``compiled`` (:func:`_callbacks`) came
    from a shared library, else ``"numba"`` and why."""
    points = [v for k, v in compiled.items() if k not in ("mode", "kind", "blocks", "ops")
              and v is not None]
    points += list((compiled["ops"] or {}).values())
    if all(p.origin == "native" for p in points):
        return "native"
    return f"numba ({native.unavailable() or 'not every entry point has a library'})"


def _other_load_needed(piece) -> bool:
    """Whether ``load_value`` evaluates the piece by the loads' own cfunc
    (``entry.other_load_address``): load groups, a harmonic or a piecewise cubic."""
    parts = getattr(piece.value, "parts", None)
    return parts is not None or (piece.affine is None
                                 and type(piece.formula) in _BY_OTHER_LOAD)


def _compile_callbacks(asm: Assembly, pre: SchurPreconditioner,
                       other_loads: bool = False) -> None:
    """Compile (or load from the disk cache) every callback this scene's driver will
    call, so that no compilation is left for the middle of a solve: with
    ``other_loads``, also the loads' own cfunc (a scene whose first such piece follows
    an affine one would otherwise compile it between the two)."""
    from . import entry as cb

    _callbacks(asm, pre, sundials.load().index_t)
    if other_loads:
        cb.other_load_address()


#: The formulas the callbacks evaluate besides ``c0 + c1 t``, by exact type: a subclass
#: may compute something else.
_COMPILED = (Affine, Harmonic, PiecewiseCubic)
#: Those of them that ``load_value`` evaluates by the loads' own cfunc.
_BY_OTHER_LOAD = (Harmonic, PiecewiseCubic)


def set_load(P: np.ndarray, F: np.ndarray, piece, load0, slope,
             origin: float | None = None) -> list:
    """Write the piece's load into the parameter block ``P`` and the float block ``F``,
    as :func:`kelvinnet.solvers.sundials.callbacks.load_value` reads it: ``load0 + slope
    t`` on the local clock when ``piece`` is ``None``, else the piece's formula
    (:attr:`~kelvinnet.model.loads.Piece.formula`, not affine) on the global clock
    ``origin + t``, ``origin`` the global time of the local clock's zero (default
    ``piece.start``; an earlier time when IDA carries on across a continuous boundary).
    Under load groups (``P[_NG] > 0``) ``load0`` and ``slope`` are arrays, one number
    per group, and a piece's formula is each group's own (:func:`_set_group_load`).
    Returns the arrays whose addresses ``P`` now holds (the caller keeps them alive
    while the callbacks may run)."""
    from . import entry as cb

    if P[cb._NG] > 0:
        return _set_group_load(P, piece, load0, slope, origin)
    if piece is None:
        P[cb._FORMULA] = cb._AFFINE
        F[cb._C0], F[cb._C1] = load0, slope
        return []
    f = piece.formula
    F[cb._T0] = piece.start if origin is None else origin
    if type(f) in _BY_OTHER_LOAD:
        P[cb._FN_LOAD] = cb.other_load_address()
    if type(f) is Harmonic:
        P[cb._FORMULA] = cb._HARMONIC
        F[cb._HA], F[cb._HW], F[cb._HP], F[cb._HC] = f.amplitude, f.omega, f.phase, f.offset
        return []
    if type(f) is PiecewiseCubic:
        x = np.ascontiguousarray(f.breaks, dtype=np.float64)
        c = np.ascontiguousarray(f.coefficients, dtype=np.float64)
        P[cb._FORMULA] = cb._CUBIC
        P[cb._CUBX], P[cb._CUBC], P[cb._CUBM] = x.ctypes.data, c.ctypes.data, c.shape[1]
        return [x, c]
    raise ValueError(f"piece: the compiled callbacks cannot evaluate its formula "
                     f"{piece.value!r}")


def _set_group_load(P: np.ndarray, piece, load0, slope, origin: float | None = None) -> list:
    """:func:`set_load` under load groups: each group's formula into its rows of the
    group tables (:func:`kelvinnet.solvers.sundials.callbacks.group_values`): an affine
    one as its value at the local clock's zero (``origin``, default the piece's start)
    plus its slope times local time, the others on the global clock ``origin + t``."""
    from . import entry as cb

    ng = int(P[cb._NG])
    gi = np.ctypeslib.as_array(C.cast(int(P[cb._GINT]), C.POINTER(C.c_int64)), (ng, cb._GIW))
    gf = np.ctypeslib.as_array(C.cast(int(P[cb._GFLT]), C.POINTER(C.c_double)), (ng, cb._GFW))
    gi[:] = 0
    gf[:] = 0.0
    if piece is None:
        gi[:, 0] = cb._AFFINE
        gf[:, cb._GC0] = np.broadcast_to(load0, (ng,))
        gf[:, cb._GC1] = np.broadcast_to(slope, (ng,))
        return []
    keep = []
    t0 = piece.start if origin is None else origin
    for g, part in enumerate(piece.value.parts):
        if part.affine is not None:
            gi[g, 0] = cb._AFFINE
            slope_g = part.value.slope
            gf[g, cb._GC0] = float(part.value(piece.start)) - slope_g * (piece.start - t0)
            gf[g, cb._GC1] = slope_g
            continue
        f = part.formula
        gf[g, cb._GT0] = t0
        if type(f) is Harmonic:
            gi[g, 0] = cb._HARMONIC
            gf[g, cb._GHA], gf[g, cb._GHW], gf[g, cb._GHP], gf[g, cb._GHC] = (
                f.amplitude, f.omega, f.phase, f.offset)
        elif type(f) is PiecewiseCubic:
            x = np.ascontiguousarray(f.breaks, dtype=np.float64)
            c = np.ascontiguousarray(f.coefficients, dtype=np.float64)
            gi[g, 0] = cb._CUBIC
            gi[g, 1], gi[g, 2], gi[g, 3] = x.ctypes.data, c.ctypes.data, c.shape[1]
            keep += [x, c]
        else:
            raise ValueError(f"piece: the compiled callbacks cannot evaluate the formula "
                             f"{part.value!r} of load group {g}")
    return keep


class EmbeddedUnavailable(RuntimeError):
    """Setting up the embedded driver failed (the message says how); nothing was
    integrated, so another path can run the scene."""


#: How long the compiled output loop runs before it returns to Python, which then
#: calls it again to carry on (the integration is the same either way): the longest a
#: Ctrl-C waits.  A return and a call cost next to nothing against a slice
#: (docs/developer.md), so the slice can be short.
SLICE_SECONDS = 0.02

#: Non-affine links: factorize the Schur complement by the banded Cholesky where the cost
#: model says it is cheaper than the supernodal sparse Cholesky
#: (:meth:`DisplacementFactorizer.band_or_sparse`); ``False`` takes the sparse one
#: everywhere.
PREFER_BAND = True


#: Non-affine links: IDA's linear solve.
#:
#: - ``"direct"``: modified Newton through IDA's direct-solver interface
#:   (:func:`kelvinnet.solvers.sundials.entry.linear_solver_ops`) on the exact
#:   elimination at the state of the last factorization, which follows ``cj`` without a
#:   new one: ``D_q`` at the current ``cj`` and the factorized Schur complement scaled by
#:   ``(1 + c beta(cj)) / (1 + c beta(cj_0))`` (:func:`~.callbacks.fit_ratio`; exact
#:   where the links are affine).  IDA refactorizes when ``cj`` leaves
#:   ``[(1 - d)/(1 + d), (1 + d)/(1 - d)]`` times its value there, ``d =``
#:   :data:`DIRECT_DELTA_CJ`, and after a Newton failure; the solve refactorizes at the
#:   current iterate when a Newton iteration contracts by less than
#:   :data:`DIRECT_REFRESH_RATE` (the matrix is stale in the state).
#: - ``"lagged"``: IDA's plain modified Newton on the same elimination, at the state and
#:   ``cj`` of the last setup, with IDA's own refactorization rule (its default
#:   ``d = 0.25``) and ``cj`` scaling: what IDA does on the ``"sparse"`` path with the
#:   whole Jacobian, and takes its steps.
#: - ``"gmres"``: SUNDIALS' GMRES with the elimination as its preconditioner and
#:   difference-quotient products, as on the Krylov path (a residual and a solve more
#:   per Newton iteration).
#:
#: On the 20 x 20 ... 100 x 100 creep-recovery scenes ``"direct"`` took the steps of
#: ``"gmres"`` with under a third of its factorizations (6 against 20-21), and
#: ``"lagged"`` about 20 % more steps (docs/developer.md).
NONAFFINE_SOLVER = "direct"
_NONAFFINE_SOLVERS = ("direct", "lagged", "gmres")
#: ``"direct"``: IDA's ``dcj`` (``IDASetDeltaCjLSetup``): a refactorization when ``cj``
#: changes by a factor of 19 since the last one (the solve follows smaller changes).
DIRECT_DELTA_CJ = 0.9
#: ``"direct"``: a Newton iteration whose correction is larger than this fraction of the
#: previous one's, in the same step, refactorizes at the current iterate.
DIRECT_REFRESH_RATE = 0.02


def nonaffine_mode(asm: Assembly, pre: SchurPreconditioner, nonaffine: str | None = None) -> str:
    """IDA's linear solve for this scene: ``"exact"`` (affine links), else ``nonaffine``
    (default :data:`NONAFFINE_SOLVER`), except that several materials with non-affine
    links take ``"gmres"``: the direct solve follows ``cj`` with one ``beta(cj)``
    (:func:`~.callbacks.fit_ratio`), and blocks have a ``beta`` per link; and that with
    mass or damping ``"direct"`` is ``"lagged"``."""
    if pre.exact_for_any_cj:
        return "exact"
    if asm.blocks is not None:
        return "gmres"
    mode = NONAFFINE_SOLVER if nonaffine is None else nonaffine
    if asm.inertia is not None and mode == "direct":
        # the direct solve follows cj by a scale of the factorized matrix, which the
        # diagonal cj^2 m + cj c of mass and damping is not: IDA's own modified Newton
        # on the matrix of the last setup is exact for it
        return "lagged"
    return mode


def banded_setup(asm: Assembly) -> bool:
    """Whether the setup callback of non-affine links factorizes the Schur complement in
    band storage (else by the compiled supernodal sparse Cholesky)."""
    return setup_choice(asm)[0]


def setup_choice(asm: Assembly) -> tuple[bool, str]:
    """:func:`banded_setup` and why (for ``stats.extra``)."""
    if not PREFER_BAND:
        return False, "PREFER_BAND is off"
    return asm._factorizer.band_or_sparse()


#: Whether IDA's weighted RMS norm is, with affine links, the compiled one with
#: interleaved partial sums (:func:`kelvinnet.solvers.sundials.callbacks.weighted_rms`);
#: ``False`` keeps SUNDIALS' own, bit for bit.
COMPILED_NORM = True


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
    the one factorization of ``K_xx`` (banded or supernodal sparse Cholesky, SuperLU's L D L^T, or its LU
    where neither applies).  Otherwise (``nonaffine``, default
    :data:`NONAFFINE_SOLVER`): ``"direct"`` or ``"lagged"``, a direct linear solver
    that IDA sets up through its Jacobian callback, which assembles and factorizes the
    Schur complement at IDA's ``(y, cj)``, and whose solve applies the elimination; or
    ``"gmres"``, SUNDIALS' own GMRES as on the Krylov path (left-preconditioned, Krylov
    dimension 10, IDA's difference-quotient products, which call the compiled
    residual), with the same setup as its preconditioner's.  :attr:`linear_solver`
    says which (``"exact"`` for affine links).

    IDA runs in one-step mode inside a compiled loop that interpolates ``y`` (not
    ``y'``) at each output a step passed
    (:func:`kelvinnet.solvers.sundials.callbacks.output_loop_for`).
    """

    def __init__(self, asm: Assembly, pre: SchurPreconditioner, rtol: float,
                 atol: np.ndarray, nonaffine: str | None = None) -> None:
        nonaffine = NONAFFINE_SOLVER if nonaffine is None else nonaffine
        if nonaffine not in _NONAFFINE_SOLVERS:
            raise ValueError(f"nonaffine: one of {_NONAFFINE_SOLVERS}, not {nonaffine!r}")
        self.ctx, self.mem, self.ls, self.A = C.c_void_p(), C.c_void_p(), None, None
        self.yy = self.yp = self.yout = self.atol = self.ids = None
        #: IDA's linear solve: "exact" (affine links), "direct", "lagged" or "gmres"
        self.linear_solver = nonaffine_mode(asm, pre, nonaffine)
        try:
            self._setup(asm, pre, rtol, atol)
        except Exception as exc:  # ctypes, numba or SUNDIALS: nothing has run yet
            self.close()
            raise EmbeddedUnavailable(f"setting up the embedded driver failed: "
                                      f"{type(exc).__name__}: {exc}") from exc

    def _setup(self, asm: Assembly, pre: SchurPreconditioner, rtol: float,
               atol: np.ndarray) -> None:
        from . import entry as cb  # loads the cached callbacks, or compiles them

        self.lib = lib = sundials.load()
        mode = self.linear_solver
        #: what the callbacks were compiled for (each holds only its own factorization)
        self.compiled = compiled = _callbacks(asm, pre, lib.index_t, mode)
        residual, psetup = compiled["residual"], compiled["setup"]
        direct = mode in ("direct", "lagged")
        psolve, ops = compiled["solve"], compiled["ops"]
        self._output_loop = compiled["output_loop"]
        #: where the compiled code came from: ``"native"`` (shared libraries,
        #: :mod:`kelvinnet.native`) or numba's, with the reason
        self.compiled_code = _origin(compiled)
        self._keep = []  # arrays whose addresses the callbacks hold
        self.asm = asm
        self.affine = pre.exact_for_any_cj
        self.schur_kind = pre.lu.kind if self.affine else None  # set by _schur_assembly
        self.schur_reason = None
        nf, nl, dim = asm.n_free, asm.n_links, asm.dim
        N = asm.N if asm.blocks is None else 0  # several materials: arms per block

        def arr(x, dtype=np.float64, order="C", copy=True):
            # copy=False: arrays the callbacks share with their owner (the
            # factorization's, on the large lattices hundreds of MB)
            a = (np.array(x, dtype=dtype, order=order, copy=True) if copy else
                 np.require(x, dtype=dtype, requirements=order))
            self._keep.append(a)
            return a.ctypes.data

        self.floats = np.zeros(cb._NFL)
        self.floats[cb._SIGN] = asm.prescribed_sign
        self.floats[cb._RATIO] = pre._fixed_ratio if self.affine else 0.0
        self.floats[cb._CJ] = np.nan  # forces the first cj update
        self.floats[cb._NOTPD] = np.nan
        P = np.zeros(cb._NP, dtype=np.int64)
        P[cb._FLOATS] = self.floats.ctypes.data
        # The foreign functions the callbacks call, by address (see callbacks.py).
        P[cb._FN_DATA] = lib.address(lib.core, "N_VGetArrayPointer")
        P[cb._FN_CJ] = lib.address(lib.ida, "IDAGetCurrentCj")
        P[cb._CJFIT] = self.linear_solver == "direct"
        P[cb._FN_TIME] = lib.address(lib.ida, "IDAGetCurrentTime")
        P[cb._FN_Y] = lib.address(lib.ida, "IDAGetCurrentY")
        P[cb._PTR] = arr(np.zeros(1, dtype=np.int64), np.int64)
        self.floats[cb._REFRESH] = DIRECT_REFRESH_RATE
        self.floats[cb._TLAST] = np.nan
        P[cb._FN_SOLVE] = lib.address(lib.ida, "IDASolve")
        P[cb._FN_DKY] = lib.address(lib.ida, "IDAGetDky")
        P[cb._FN_DPBTRS] = _lapack_address("dpbtrs")
        P[cb._FN_CLOCK] = _clock_address()
        P[cb._TIMESPEC] = arr(np.zeros(2, dtype=np.int64), np.int64)
        P[cb._SLICE_NS] = int(SLICE_SECONDS * 1e9)
        P[cb._NF], P[cb._N], P[cb._NL], P[cb._DIM] = nf, N, nl, dim
        P[cb._NDOF] = asm.n_nodes * dim
        P[cb._NPRE] = asm.prescribed_dofs.size
        P[cb._FORCE] = asm.scene.control == "force"
        P[cb._U] = arr(np.zeros(P[cb._NDOF]))
        # the assembly's index maps, read and never written by the callbacks: shared
        P[cb._FREE] = arr(asm.free_dofs, np.int64, copy=False)
        P[cb._PRE] = arr(asm.prescribed_dofs, np.int64, copy=False)
        P[cb._A], P[cb._B] = arr(asm.a, np.int64, copy=False), arr(asm.b, np.int64, copy=False)
        P[cb._D] = arr(asm._D, copy=False)
        P[cb._NY], P[cb._NQ] = asm.n_y, asm.n_q
        P[cb._YOF] = arr(asm.y_of_dof, np.int64, copy=False)
        if asm.blocks is None:
            P[cb._TAUS], P[cb._GAMMAS] = arr(asm.taus), arr(asm.gammas)
            n_dq = N
        else:
            self._block_table(P, arr)
            n_dq = asm.n_q
        if asm.groups is None:
            P[cb._FVEC] = arr(asm.force_vector if asm.scene.control == "force" else np.zeros(nf))
        else:
            self._group_tables(P, arr)
        P[cb._W], P[cb._RHS] = arr(np.zeros(asm.n_q)), arr(np.zeros(nf))
        P[cb._INVDQ], P[cb._GINVDQ] = arr(np.zeros(n_dq)), arr(np.zeros(n_dq))
        P[cb._TMP] = arr(np.zeros(nf))
        P[cb._UPLO] = arr(np.frombuffer(b"U\0", dtype=np.uint8), np.uint8)
        if self.affine:
            P[cb._FDS], P[cb._SIGDD] = arr(pre.f_dS, copy=False), arr(pre.sig_dd, copy=False)
            self._constant_factor(P, pre.lu, arr)
        else:
            self._schur_assembly(P, arr)
        if P[cb._KIND] != compiled["kind"]:
            raise RuntimeError(f"the callbacks are compiled for the factorization kind "
                               f"{compiled['kind']}, the block holds {P[cb._KIND]}")
        if asm.inertia is not None:
            self._inertia_tables(P, arr)
        self.P = P
        self._callbacks = (residual, psetup, psolve, ops)  # alive while IDA may call them

        # SUNDIALS objects, freed by close() (also when the rest of this set-up fails).
        self._create_sundials_objects(lib, P, atol, ops)
        self._initialized = False
        self.rtol = float(rtol)
        self._residual_address = residual.address
        self._precond = (psetup.address, psolve.address) if mode == "gmres" else None
        self._jacobian = psetup.address if direct else None
        if mode == "direct":  # the solve's own refactorization
            P[cb._FN_JAC] = psetup.address
        self._tret = np.zeros(1)
        self._cb = cb

    def _inertia_tables(self, P: np.ndarray, arr) -> None:
        """Mass and damping (:class:`kelvinnet.assembly.inertia.Inertia`): the massed and
        the massless damped dofs, their masses and dampings, and where each one's
        diagonal entry of the displacement system sits in the storage the setup
        factorizes (it adds ``cj^2 m + cj c``, or ``cj c``, there)."""
        from . import entry as cb

        inr, fac = self.asm.inertia, self.asm._factorizer
        if self.schur_kind == "banded-cholesky":
            upper, flat = fac._upper, fac._flat
        else:
            upper, flat = fac.sparse_pattern.upper, fac.sparse_pattern.flat
        rows = np.asarray(fac.indices, dtype=np.int64)
        cols = np.repeat(np.arange(fac.n, dtype=np.int64), np.diff(fac.indptr))
        diag = np.full(fac.n, -1, dtype=np.int64)
        diag[cols[rows == cols]] = np.flatnonzero(rows == cols)
        e = np.searchsorted(upper, diag)
        if np.any(diag < 0) or not np.array_equal(upper[np.minimum(e, upper.size - 1)], diag):
            raise RuntimeError("the displacement system lacks a diagonal entry")
        where = np.asarray(flat, dtype=np.int64)[e]
        P[cb._NV], P[cb._VSTART] = inr.n_v, inr.v_start
        P[cb._MIDX], P[cb._MM], P[cb._MC] = (arr(inr.massed, np.int64), arr(inr.m),
                                             arr(inr.c_massed))
        P[cb._MPOS] = arr(where[inr.massed], np.int64)
        P[cb._NDAMP] = inr.damped.size
        P[cb._DIDX], P[cb._DC] = arr(inr.damped, np.int64), arr(inr.c_damped)
        P[cb._DPOS] = arr(where[inr.damped], np.int64)

    def _block_table(self, P: np.ndarray, arr) -> None:
        """Several materials: each block's arrays in the block table, and ``Q`` per link
        (first entry in ``y``, arm count) and per variable (``tau``, ``gamma``)."""
        from . import entry as cb

        asm, dim = self.asm, self.asm.dim
        T = np.zeros(len(asm.blocks) * cb._BW, dtype=np.int64)
        qstart = np.zeros(asm.n_links, dtype=np.int64)
        qcount = np.zeros(asm.n_links, dtype=np.int64)
        for i, blk in enumerate(asm.blocks):
            o, nl = i * cb._BW, blk.links.size
            T[o + cb._BA], T[o + cb._BB] = arr(blk.a, np.int64), arr(blk.b, np.int64)
            T[o + cb._BD] = arr(blk.D)
            T[o + cb._BTAUS], T[o + cb._BGAMMAS] = arr(blk.taus), arr(blk.gammas)
            T[o + cb._BQ0], T[o + cb._BNL], T[o + cb._BN] = blk.q0, nl, blk.N
            T[o + cb._BLINKS] = arr(blk.links, np.int64)
            T[o + cb._BLOCAL] = arr(np.zeros(dim * dim * nl))
            T[o + cb._BFDS], T[o + cb._BSIGDD] = arr(np.zeros(dim * nl)), arr(np.zeros(dim * nl))
            qstart[blk.links] = blk.q0 + np.arange(nl) * blk.N
            qcount[blk.links] = blk.N
        P[cb._NBLK] = len(asm.blocks)
        P[cb._BLKTAB] = arr(T, np.int64)
        P[cb._QSTART], P[cb._QCOUNT] = arr(qstart, np.int64), arr(qcount, np.int64)
        P[cb._QTAU], P[cb._QGAMMA] = arr(asm.q_tau), arr(asm.q_gamma)
        P[cb._LBETA] = arr(np.zeros(asm.n_links))
        # set_cj's uniform arms are never read; valid addresses all the same
        P[cb._TAUS], P[cb._GAMMAS] = arr(np.zeros(1)), arr(np.zeros(1))

    def _group_tables(self, P: np.ndarray, arr) -> None:
        """Load groups: the formula tables :func:`set_load` fills, the group of each
        prescribed dof and its coefficient, and the force matrix's nonzeros."""
        from . import entry as cb

        asm = self.asm
        ng = len(asm.groups)
        P[cb._NG] = ng
        P[cb._FN_LOAD] = cb.other_load_address()  # load_value evaluates groups by it
        P[cb._GINT] = arr(np.zeros((ng, cb._GIW), dtype=np.int64), np.int64)
        P[cb._GFLT] = arr(np.zeros((ng, cb._GFW)))
        P[cb._GVAL] = arr(np.zeros(ng))
        P[cb._PREGRP] = arr(asm.prescribed_group, np.int64)
        P[cb._PRECOEF] = arr(asm.prescribed_coef)
        rows, grp = np.nonzero(asm.force_matrix)
        P[cb._FNNZ] = rows.size
        P[cb._FROW], P[cb._FGRP] = arr(rows, np.int64), arr(grp, np.int64)
        P[cb._FCOEF] = arr(asm.force_matrix[rows, grp])
        P[cb._FVEC] = arr(np.zeros(max(asm.n_free, 1)))

    def _create_sundials_objects(self, lib, P: np.ndarray, atol: np.ndarray, ops) -> None:
        """Context, vectors (fused operations on), linear solver and IDA memory."""
        from . import entry as cb

        asm = self.asm
        self._check(lib.core.SUNContext_Create(0, C.byref(self.ctx)), "SUNContext_Create")
        # SUNDIALS would print its errors to stderr; the driver reports them itself.
        lib.core.SUNContext_ClearErrHandlers(self.ctx)
        ny = asm.n_y
        self.yy, self.yp, self.yout, self.atol, self.ids = (
            lib.nvec.N_VNew_Serial(ny, self.ctx) for _ in range(5))
        for v in (self.yy, self.yp, self.yout, self.atol, self.ids):
            lib.nvec.N_VEnableFusedOps_Serial(v, 1)
        # IDA's linear combinations (predictor, interpolation) in one sweep over memory,
        # bit for bit SUNDIALS' own (callbacks.combine); IDA's vectors are clones of yy,
        # and IDAGetDky combines into yout.  Left as they are where the layout differs.
        # Affine links: its error norm in interleaved partial sums (callbacks.weighted_rms),
        # the same terms rounded differently, where SUNDIALS' one running sum is bound by
        # the latency of its additions.  Not under GMRES: its iteration counts follow
        # the norm's last bits at tight tolerances (docs/developer.md).
        self.vector_ops = "sundials"
        combination = self.compiled["combination"].address
        if all([lib.replace_vector_op(v, "N_VLinearCombination_Serial", combination)
                for v in (self.yy, self.yp, self.yout)]):
            self.vector_ops = "compiled-combination"
        norm = self.compiled["norm"]
        if norm is not None and lib.replace_vector_op(self.yy, "N_VWrmsNorm_Serial",
                                                      norm.address):
            self.vector_ops += "+norm"
        self.y = self._view(self.yy)
        self.ydot = self._view(self.yp)
        self._view(self.atol)[:] = atol
        ids = self._view(self.ids)
        ids[:] = 1.0
        ids[asm.algebraic_idx] = 0.0  # the displacements: algebraic
        if self.linear_solver != "gmres":
            self.ls = lib.core.SUNLinSolNewEmpty(self.ctx)
            if not self.ls:
                raise RuntimeError("SUNLinSolNewEmpty failed")
            generic = lib.linear_solver(self.ls)  # the declared 7.9.0 struct (binding.py)
            generic.content = P.ctypes.data  # the parameter block
            table = generic.ops.contents
            for name, fn in ops.items():
                setattr(table, name, fn.address)
        else:
            self.ls = lib.spgmr.SUNLinSol_SPGMR(self.yy, sundials.PREC_LEFT, 10, self.ctx)
        if self.linear_solver in ("direct", "lagged"):
            # IDA's direct interface zeroes a SUNMatrix and hands it to the Jacobian
            # callback and the solver, which keep theirs in the parameter block: a 1 x 1
            # dense matrix stands in, and nothing reads it.
            self.A = lib.dense.SUNDenseMatrix(1, 1, self.ctx)
            if not self.A:
                raise RuntimeError("SUNDenseMatrix failed")

        self.mem = C.c_void_p(lib.ida.IDACreate(self.ctx))
        P[cb._MEM] = self.mem.value

    @staticmethod
    def _constant_factor(P: np.ndarray, lu, arr) -> None:
        """The one factorization of ``K_xx`` (affine links), as the solve applies it."""
        from . import entry as cb

        nf = int(P[cb._NF])
        if lu.kind == "banded-cholesky":
            P[cb._KIND] = cb._BAND
            factor = np.asfortranarray(lu._factor)  # LAPACK's upper band layout
            kd = factor.shape[0] - 1
            P[cb._KD] = kd
            P[cb._FACTOR] = arr(factor, order="F")
            P[cb._PERM] = arr(lu._perm, np.int64)
            P[cb._LAPI] = arr([nf, kd, 1, kd + 1, nf, 0], np.int32)  # n kd nrhs ldab ldb info
            return
        if lu.kind == SUPERNODAL:  # the supernodal Cholesky's own two blocks
            # (not copied: on the large lattices L is hundreds of MB; no solve of the
            # Python factorization runs while IDA does)
            P[cb._KIND] = cb._SPLDL
            P[cb._FACTOR] = arr(lu.float_block, copy=False)
            P[cb._FSIZE] = lu.float_block.size
            P[cb._LNNZ] = lu.pattern.float_entries
            P[cb._LDLWORK] = arr(lu.int_block, np.int64, copy=False)
            return
        if lu.kind == "sparse-ldlt":  # L and the pivots, read by one compiled solve
            P[cb._KIND] = cb._LDL
            L = lu.L
            P[cb._LP], P[cb._LI], P[cb._LX] = arr(L.indptr, np.int32), arr(L.indices, np.int32), arr(L.data)
            P[cb._LNNZ] = L.nnz
            P[cb._PIV], P[cb._PERMC] = arr(lu.d), arr(lu.perm, np.int64)
            return
        # SuperLU: its factors, applied by two compiled triangular solves
        P[cb._KIND] = cb._LU
        L, U = lu.lu.L.tocsc(), lu.lu.U.tocsc()
        L.sort_indices()
        U.sort_indices()
        cols = np.arange(nf)
        if not (np.array_equal(L.indices[L.indptr[:-1]], cols)
                and np.array_equal(U.indices[U.indptr[1:] - 1], cols)):
            raise RuntimeError("SuperLU's factors lack a stored diagonal")
        P[cb._LP], P[cb._LI], P[cb._LX] = arr(L.indptr, np.int64), arr(L.indices, np.int64), arr(L.data)
        P[cb._UP], P[cb._UI], P[cb._UX] = arr(U.indptr, np.int64), arr(U.indices, np.int64), arr(U.data)
        P[cb._LNNZ], P[cb._UNNZ] = L.nnz, U.nnz
        P[cb._PERMR], P[cb._PERMC] = arr(lu.lu.perm_r, np.int64), arr(lu.lu.perm_c, np.int64)

    def _schur_assembly(self, P: np.ndarray, arr) -> None:
        """Non-affine links: where each per-link derivative goes in the storage the
        setup factorizes.  The displacement system's CSC entries are a fixed sparse
        combination of the per-link ``dim x dim`` blocks (:meth:`Assembly._displacement_map`);
        its upper triangle, in the factorization's order, is assembled into band
        storage (reverse Cuthill-McKee, where the band is narrow and :data:`PREFER_BAND`)
        or into the supernodes of the sparse Cholesky (nested dissection), whose symbolic
        analysis is done here, once (:class:`kelvinnet.assembly.sparse_ldl.SparseLDLPattern`)."""
        from . import entry as cb

        asm = self.asm
        fac = asm._factorizer
        nf = asm.n_free
        P[cb._LOCAL] = arr(np.zeros(asm.dim * asm.dim * asm.n_links))
        P[cb._FDS], P[cb._SIGDD] = (arr(np.zeros(asm.dim * asm.n_links)) for _ in range(2))
        band, self.schur_reason = setup_choice(asm)
        if band:
            self.schur_kind = "banded-cholesky"
            flat = fac._flat
            kd = fac.kd
            P[cb._KIND] = cb._BAND
            P[cb._KD] = kd
            P[cb._FACTOR] = arr(np.zeros(nf * (kd + 1)))  # rows of B = columns of LAPACK's band
            P[cb._PERM] = arr(fac._perm, np.int64)
            P[cb._LAPI] = arr([nf, kd, 1, kd + 1, nf, 0], np.int32)
        else:
            self.schur_kind = SUPERNODAL
            pattern = fac.sparse_pattern
            flat = pattern.flat
            P[cb._KIND] = cb._SPLDL
            # the float block (L's supernodes first: factorize_schur zeroes and fills
            # them) and the integer block (symbolic analysis, BLAS addresses, workspace)
            # (a block an earlier factorization of the pattern left, when there is one:
            # memory already faulted in)
            P[cb._FACTOR] = arr(pattern.take_block(), copy=False)
            P[cb._FSIZE] = pattern.float_size
            P[cb._LNNZ] = pattern.float_entries
            P[cb._LDLWORK] = arr(pattern.int_block, np.int64)
        rows = asm.band_scatter if band else asm.supernodal_scatter  # read, never written
        P[cb._NUP] = rows.shape[0]
        P[cb._UFLAT] = arr(flat, np.int64, copy=False)
        P[cb._SCP], P[cb._SCI], P[cb._SCX] = (arr(rows.indptr, np.int64, copy=False),
                                              arr(rows.indices, np.int64, copy=False),
                                              arr(rows.data, copy=False))
        P[cb._SCNNZ] = rows.nnz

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
                  times: np.ndarray, load0: float, slope: float, outputs,
                  targets: np.ndarray, max_steps: int, piece=None) -> dict:
        """Integrate from ``(y0, yp0)`` at local time 0 through ``times`` (the last one
        is the piece's end, the stop time) under the load ``load0 + slope t``, or, when
        ``piece`` is given, under its own formula (a :class:`~kelvinnet.model.loads.Piece`
        that is not affine; ``load0`` and ``slope`` are then unused: :func:`set_load`);
        the state at ``times[i]`` is output ``targets[i]`` of ``outputs`` (an
        :class:`~kelvinnet.assembly.outputs.OutputPlan`: the compiled loop writes the
        free displacements and arm sums it selects; ``None`` keeps nothing) for
        ``i < targets.size``, and streamed outputs are released after each slice; in at
        most ``max_steps`` steps
        (counted over the piece, whatever its outputs).  Returns the piece's counters;
        a failure raises :class:`IDAFailure` with the local time reached and IDA's
        flag name."""
        ida, cb = self.lib.ida, self._cb
        self.y[:] = y0
        self.ydot[:] = yp0
        self._load_arrays = set_load(self.P, self.floats, piece, load0, slope)
        self.P[cb._MAXSTEPS] = int(max_steps)
        self.floats[cb._REFRESHES] = 0.0
        if not self._initialized:
            self._check(ida.IDAInit(self.mem, self._residual_address, 0.0, self.yy, self.yp),
                        "IDAInit")
            self._check(ida.IDASVtolerances(self.mem, self.rtol, self.atol), "IDASVtolerances")
            self._check(ida.IDASetUserData(self.mem, self.P.ctypes.data), "IDASetUserData")
            self._check(ida.IDASetLinearSolver(self.mem, self.ls, self.A), "IDASetLinearSolver")
            if self._precond is not None:
                self._check(ida.IDASetPreconditioner(self.mem, *self._precond),
                            "IDASetPreconditioner")
            if self._jacobian is not None:
                self._check(ida.IDASetJacFn(self.mem, self._jacobian), "IDASetJacFn")
            if self.linear_solver == "direct":
                self._check(ida.IDASetDeltaCjLSetup(self.mem, DIRECT_DELTA_CJ),
                            "IDASetDeltaCjLSetup")
            self._check(ida.IDASetId(self.mem, self.ids), "IDASetId")
            # No IDASetMaxNumSteps: in one-step mode the output loop counts the steps.
            self._initialized = True
        else:
            self._check(ida.IDAReInit(self.mem, 0.0, self.yy, self.yp), "IDAReInit")
        self._check(ida.IDASetInitStep(self.mem, float(first_step)), "IDASetInitStep")
        self._run_outputs(times, outputs, targets)
        return self._counters()

    def continue_piece(self, times: np.ndarray, load0, slope, outputs, targets: np.ndarray,
                       max_steps: int, origin: float, piece=None) -> dict:
        """Carry on from where the last integration stopped, without re-initializing
        IDA (its step history, order and step size are kept), through ``times`` on the
        same local clock (the last one is the new stop time) under the load ``load0 +
        slope t`` on that clock, or ``piece``'s formula on the global clock ``origin +
        t`` (:func:`set_load`): for a load continuous at the old stop time, whose
        formula may change there.  Outputs, budget and failures as in
        :meth:`run_piece`; returns IDA's counters since its last initialization (they
        add up over the pieces it carried on across)."""
        self._carry_on("continue_piece", load0, slope, max_steps, piece, origin)
        self._run_outputs(times, outputs, targets)
        return self._counters()

    def _carry_on(self, caller: str, load0, slope, max_steps: int, piece=None,
                  origin: float | None = None) -> None:
        """The next stretch's load and step budget, IDA left as it stopped."""
        if not self._initialized:
            raise RuntimeError(f"{caller} needs a first run_piece")
        self._load_arrays = set_load(self.P, self.floats, piece, load0, slope, origin)
        self.P[self._cb._MAXSTEPS] = int(max_steps)

    def _run_outputs(self, times: np.ndarray, outputs, targets: np.ndarray) -> None:
        """The compiled output loop to the stop time ``times[-1]`` (:meth:`run_piece`);
        a failure raises :class:`IDAFailure` or :class:`NotPositiveDefinite`."""
        ida, cb = self.lib.ida, self._cb
        self._check(ida.IDASetStopTime(self.mem, float(times[-1])), "IDASetStopTime")
        state = np.zeros(2, dtype=np.int64)  # carried between the slices of the loop
        flag = cb.PAUSED
        o = outputs
        if o is None:
            sinks = self._no_sinks()
        else:
            V, vcols = (self._no_sinks()[-2:] if o.V is None or o.vcols.size == 0
                        else (np.asarray(o.V), o.vcols))
            sinks = (np.asarray(o.Xr), np.asarray(o.Sr), o.rcols, o.rlinks, np.asarray(o.Xf),
                     np.asarray(o.Sf), o.fcols, o.flinks, o.frow, V, vcols)
        while flag == cb.PAUSED:  # a KeyboardInterrupt raised here leaves via close()
            flag = self._output_loop(self.P, self.mem.value, times, self.yy, self.yp,
                                  self.yout, *sinks, targets, self._tret, state)
            if flag == cb.PAUSED and o is not None:
                o.release()
        if flag < 0:
            if not np.isnan(self.floats[cb._NOTPD]):
                raise NotPositiveDefinite(float(self.floats[cb._NOTPD]))
            reached = C.c_double()
            ida.IDAGetCurrentTime(self.mem, C.byref(reached))
            name = ida.IDAGetReturnFlagName(flag).decode()
            raise IDAFailure(reached.value, name)

    def _counters(self) -> dict:
        """IDA's counters since its last initialization."""
        ida, cb = self.lib.ida, self._cb
        return {"steps": self._counter(ida.IDAGetNumSteps),
                "preconditioner_setups": self._counter(ida.IDAGetNumPrecEvals),
                "linear_setups": self._counter(ida.IDAGetNumLinSolvSetups),
                "direct_refreshes": int(self.floats[cb._REFRESHES]),
                "linear_iterations": self._counter(ida.IDAGetNumLinIters),
                "product_residual_evals": self._counter(ida.IDAGetNumLinResEvals),
                "residual_evals": self._counter(ida.IDAGetNumResEvals),
                "newton_iterations": self._counter(ida.IDAGetNumNonlinSolvIters),
                "newton_failures": self._counter(ida.IDAGetNumNonlinSolvConvFails),
                "error_test_failures": self._counter(ida.IDAGetNumErrTestFails)}

    def suppress_algebraic_error_test(self) -> None:
        """Leave the algebraic displacements out of IDA's local error test from now on
        (``IDASetSuppressAlg``; it persists across :meth:`run_piece`).  For the stepper,
        whose frames kink the load at every frame's start: in an index-1 DAE ``x`` is
        the equilibrium with the error-controlled ``Q`` and the load at each step,
        solved to the Newton tolerance, while the kink in ``x'`` would otherwise be
        resolved by many small steps."""
        self._check(self.lib.ida.IDASetSuppressAlg(self.mem, 1), "IDASetSuppressAlg")

    def continue_to(self, tstop: float, load0: float, slope: float, max_steps: int) -> None:
        """Carry on from where the last integration stopped, without re-initializing
        IDA (its step history is kept), to the new stop time ``tstop`` (local clock)
        under the load ``load0 + slope t``: for a load continuous at the old stop time
        whose slope may change there (:class:`kelvinnet.solvers.stepper.Stepper`).  The
        state at ``tstop`` is then in :attr:`y`; at most ``max_steps`` steps; a failure
        raises as in :meth:`run_piece`."""
        self._carry_on("continue_to", load0, slope, max_steps)
        self._run_outputs(np.array([float(tstop)]), None, np.empty(0, dtype=np.int64))

    @staticmethod
    def _no_sinks() -> tuple:
        """:func:`~.callbacks.output_loop`'s output arrays when nothing is kept."""
        none = np.zeros(0, dtype=np.int64)
        return (np.empty((1, 0)), np.empty((1, 0)), none, none, np.empty((1, 0)),
                np.empty((1, 0)), none, none, none, np.empty((1, 0)), none)

    def close(self) -> None:
        if getattr(self, "schur_kind", None) == SUPERNODAL:
            # the float block a restart's factorization left for the next one: none
            # comes after the integration (a kept assembly would hold it between solves)
            self.asm._factorizer.sparse_pattern.drop_spare()
        lib = getattr(self, "lib", None)
        if lib is None:
            return
        if self.mem:
            lib.ida.IDAFree(C.byref(self.mem))
            self.mem = C.c_void_p()
        if self.ls:
            if self.linear_solver != "gmres":
                lib.core.SUNLinSolFreeEmpty(self.ls)
            else:
                lib.spgmr.SUNLinSolFree_SPGMR(self.ls)
            self.ls = None
        if self.A:
            lib.core.SUNMatDestroy(self.A)
            self.A = None
        for v in (self.yy, self.yp, self.yout, self.atol, self.ids):
            if v:
                lib.core.N_VDestroy(v)
        self.yy = self.yp = self.yout = self.atol = self.ids = None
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
