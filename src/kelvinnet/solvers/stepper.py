"""Real-time stepping: a running simulation advanced frame by frame, with each frame's
load given when the frame is asked for (:class:`Stepper`).

:func:`kelvinnet.solve` integrates a load history known in advance.  A surgical
simulator knows the load only as it arrives: once per frame of 1/60 s, say.  A
:class:`Stepper` holds IDA between frames and integrates one frame per
:meth:`Stepper.advance`, under a load that is constant or affine over the frame.

A frame is a load piece like the pieces of :mod:`kelvinnet.solvers.ida`, with one
difference that makes stepping cheap: where the load is *continuous* at the frame's
start (the frame starts from the value the previous one ended at), IDA is not
restarted.  The new affine coefficients are set and IDA carries on, with its step
history, to the frame's end as its stop time; on the embedded driver no Python runs
inside the frame.  (``kn.solve`` on the same piecewise-linear history restarts at
every sample, since a :class:`~kelvinnet.Table` makes every sample a breakpoint, except
on a dynamic scene with no algebraic unknown, where the embedded driver carries on
there too (:func:`kelvinnet.solvers.inertia.join_unavailable`); the two agree to the
tolerance, which the tests check.  A kink inside IDA's history costs
it at most a smaller step or two, not a cascade: the algebraic displacements stay
continuous.)  Where the load *jumps* between frames (it always does at the first
frame unless that starts from 0), the frame starts as at a breakpoint: ``Q`` carried
over, ``x(t+)`` re-equilibrated by Newton under the new value, consistent rates and a
fresh first step (:func:`kelvinnet.solvers.ida._restart`), and IDA re-initialized.

On the embedded driver the algebraic displacements are left out of IDA's local error
test (``IDASetSuppressAlg``); ``kn.solve`` keeps them in.  A frame's load is affine, but
its slope changes at every frame's start, and so does ``x'``: with ``x`` in the error
test IDA resolved that kink anew at every frame, with several small steps and
error-test failures per frame (BENCHMARKS.md has the counts).  ``Q`` stays continuous with a continuous ``Q'`` there, and in this
index-1 DAE ``x`` is at every step the equilibrium with the error-controlled ``Q`` and
the frame's load, solved to IDA's Newton tolerance (which still weighs every
component).  So ``x`` is as accurate as ``Q`` allows, and the tests check the stepped
trajectory against ``kn.solve`` and against exact references over a tolerance series.
scikit-sundae has no such option: on its paths (the fallback) every frame pays for the
kink.

That argument needs ``x`` converged by IDA's Newton at every step, and the error test
no longer backs up the convergence test on ``x``.  ``kn.solve``'s linear solve for
non-affine links on the embedded driver, ``"direct"``, follows ``cj`` by a scale of the
last factorization and refactorizes rarely; IDA resets its convergence-rate estimate
only at its setups, so a stale, optimistic estimate accepted corrections too early.  On
the real-time target scene (20 x 20 Green, 600 frames, rtol 1e-6) an error in ``x``
then alternated in sign and doubled from frame to frame for a few frames at a time, to
6.0e-5 of the peak response (``kn.solve`` at the same rtol: 1.0e-5); a tighter
convergence coefficient (``IDASetNonlinConvCoef`` 0.01) only brought it to 1.7e-5.  So
the stepper takes ``"lagged"`` (:data:`NONAFFINE`), IDA's modified Newton with its own
setups and rate resets: the same 639 steps, error 5.6e-6, about 1.4 times the time per
frame (0.40 against 0.29 ms; BENCHMARKS.md).  Scenes with mass or damping take
``"lagged"`` in ``kn.solve`` too.

Each restart starts a new local clock at the frame's start, as each piece of a solve
runs on its own clock.

Scenes with mass or damping (state ``[x, Q, v]``, :mod:`kelvinnet.assembly.inertia`)
run on the same paths as in :func:`kelvinnet.solve` (a scene with mass or damping and
no internal variables too: IDA on ``[x, v]``, on the scikit-sundae paths, where the
overdamped elastic scene is static), with the same two kinds of frame.  A frame that joins carries
on.  A jump restarts as :func:`kelvinnet.solve` does at a breakpoint of a dynamic scene
(:func:`~kelvinnet.solvers.inertia.dynamic_restart`): ``Q``, the velocities and the
displacements of the massed and of the massless damped dofs are carried over (none of
them can jump), only the massless undamped displacements are re-equilibrated, and the
rates follow from the equations of motion.

What is differential there: the displacement of a massed dof (``x' = v``) and its
velocity (``m v' = F - f_int - c v``), the displacement of a massless damped dof
(``c x' = F - f_int``, first order), and ``Q``; only the massless undamped
displacements are algebraic (``Assembly.algebraic_idx``, IDA's id 0).  So the
suppression above stays, and stays right: ``IDASetSuppressAlg`` leaves out exactly the
components whose id is 0, the massless undamped displacements, and keeps every
differential one, massed and damped displacements included, in the error test.  With
mass on every free node nothing is suppressed.  At a frame boundary the load's slope
changes but its value does not, so every differential unknown keeps a continuous first
derivative there (``v' = (F - f_int - c v) / m``, ``x' = (F - f_int) / c`` and ``Q'``
depend on the load's value, not on its slope); only the algebraic displacements have a
kink in ``x'``, the one the suppression is for.  The tests check dynamic frames against
the matrix exponential and against one solve of the same load, over a tolerance series.
"""

from __future__ import annotations

import math
import numbers
from functools import cached_property

import numpy as np

from ..model.checks import check_positive, check_rtol

__all__ = ["Stepper", "StepState", "PATHS"]

#: What ``Stepper(linsolver=...)`` accepts: the paths of :func:`kelvinnet.solve`'s IDA.
PATHS = ("auto", "embedded", "schur", "sparse")
#: The embedded driver's linear solve for non-affine links
#: (:data:`kelvinnet.solvers.sundials.embedded.NONAFFINE_SOLVER`): IDA's modified Newton
#: with its own setups, not ``kn.solve``'s ``"direct"`` solve, which follows ``cj`` by a
#: scale between rare refactorizations.  With the algebraic displacements out of the
#: error test nothing checks their Newton convergence but the convergence test, and
#: under ``"direct"`` that test, on a rate estimate IDA resets only at its setups, let
#: an error in ``x`` alternate in sign and double from frame to frame (the module
#: docstring has the measurements).
NONAFFINE = "lagged"


class StepState:
    """The state of a :class:`Stepper` at the end of a frame.

    Attributes
    ----------
    t : float
        Time.
    load : float or ndarray
        The load value at ``t`` (the frame's end value); with load groups one number
        per group, shape ``(n_groups,)``.
    displacement : ndarray, shape (n_nodes, dim)
    velocity : ndarray, shape (n_nodes, dim), or None
        As a row of ``Solution.velocity``: the velocity unknown on every massed degree
        of freedom, 0 on clamped ones, NaN on the others (massless or prescribed: no
        velocity unknown); ``None`` for a scene without mass.
    response : float
        As ``Solution.response``: the mean loaded-node displacement along the load
        (force control) or the total reaction force (displacement control); with load
        groups, group 0's.
    responses : ndarray, shape (n_groups,)
        As a row of ``Solution.responses``: each group's response (one entry without
        groups).
    strain, stress : ndarray, shape (n_links,)
        Link strain and stress, computed on first access.
    """

    def __init__(self, asm, t: float, load: float, y: np.ndarray) -> None:
        self._asm, self.t, self.load, self._y = asm, t, load, y

    @cached_property
    def displacement(self) -> np.ndarray:
        asm = self._asm
        u = asm.displacements(self._y, self.load)
        u.setflags(write=False)
        return u.reshape(asm.n_nodes, asm.dim)

    @cached_property
    def velocity(self) -> np.ndarray | None:
        asm = self._asm
        if not asm.n_v:
            return None
        V = asm.inertia.velocities(self._y)[None]
        v = asm.inertia.velocity_field(V, asm.free_dofs, asm.scene.net.fixed)[0]
        v.setflags(write=False)
        return v

    @cached_property
    def response(self) -> float:
        if self._asm.groups is None and self._asm.scene.control == "force":
            return float(self.displacement.reshape(-1) @ self._asm.response_weights)
        return float(self._fields["response"][0])

    @property
    def responses(self) -> np.ndarray:
        return self._fields["responses"][0]

    @property
    def strain(self) -> np.ndarray:
        return self._fields["strain"][0]

    @property
    def stress(self) -> np.ndarray:
        return self._fields["stress"][0]

    @cached_property
    def _fields(self) -> dict:
        asm, y = self._asm, self._y
        fields = asm.fields_of(y[None, : asm.n_free], asm.state_sums(y)[None],
                               np.array([self.load]))
        for a in fields.values():
            a.setflags(write=False)
        return fields

    def __repr__(self) -> str:
        load = (f"{self.load:.9g}" if np.ndim(self.load) == 0
                else "[" + ", ".join(f"{v:.9g}" for v in self.load) + "]")
        return f"StepState(t={self.t:.9g}, load={load}, response={self.response:.9g})"


def _group_frame_load(load, current: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_frame_load` for a scene with load groups: ``load`` is a dict
    ``{group: number or pair}``; a group it does not name holds its value (``current``,
    the last frame's end value) over the frame."""
    n = current.size
    if not isinstance(load, dict):
        raise ValueError(f"load: this scene has {n} load groups; give a dict "
                         f"{{group index: number or (start, end)}}, got {load!r}")
    bad = [k for k in load if not isinstance(k, numbers.Integral) or isinstance(k, bool)
           or not 0 <= k < n]
    if bad:
        raise ValueError(f"load: keys are load-group indices 0..{n - 1}, got {bad!r}")
    v0, v1 = current.copy(), current.copy()
    for g, entry in load.items():
        v0[g], v1[g] = _frame_load({0: entry})
    return v0, v1


def _frame_load(load) -> tuple[float, float]:
    """``(value at the frame's start, value at its end)`` from ``advance``'s ``load``.

    Forms: a number (constant over the frame), a pair ``(start, end)`` (linear over
    the frame), or a dict ``{group: number or pair}`` keyed by load-group index.  A
    scene has one load today, group ``0``; with load groups each group gets its
    entry and the values become one per group (:func:`_group_frame_load`)."""
    if isinstance(load, dict):
        if set(load) != {0}:
            raise ValueError(f"load: a dict is keyed by load-group index, and this scene "
                             f"has one load (group 0); got keys {sorted(load, key=repr)}")
        load = load[0]
    if isinstance(load, (tuple, list, np.ndarray)):
        pair = list(np.asarray(load, dtype=object).reshape(-1)) if isinstance(
            load, np.ndarray) else list(load)
        if len(pair) != 2:
            raise ValueError(f"load: a linear frame is a pair (start value, end value), "
                             f"got {len(pair)} value(s)")
        return _value("load", pair[0]), _value("load", pair[1])
    v = _value("load", load)
    return v, v


def _value(name: str, v) -> float:
    if not isinstance(v, numbers.Real) or isinstance(v, (bool, np.bool_)):
        raise ValueError(f"{name} must be a number, a pair (start, end) of numbers or a "
                         f"dict {{group: value}}, got {v!r}")
    v = float(v)
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {v!r}")
    return v


class Stepper:
    """A running simulation of ``scene``, advanced one frame at a time.

    Starts at rest at ``t = 0`` (no displacement, no internal stress, no velocity,
    load 0).  A scene with mass or damping runs with its inertia (``m x'' + c x' + f_int
    = F`` on a massed node, ``c x' + f_int = F`` on a massless damped one), as in
    :func:`kelvinnet.solve`; :attr:`StepState.velocity` then holds the velocities.

    Parameters
    ----------
    scene : Scene
        The network, materials, strain measure, energy, control, mass and damping.
        Its load history is not integrated (each frame's load is given to :meth:`advance`); only its
        peak sets the magnitudes of the absolute tolerances when ``atol`` is ``None``,
        as in :func:`kelvinnet.solve`, so give the scene a load of the size the frames
        will carry.  ``t_end`` is not a limit.
    rtol : float
        Relative tolerance, in ``[1e-15, 1)``.
    atol : float, optional
        Absolute tolerance; ``None`` scales ``rtol`` by the scene's own magnitudes.
    linsolver : {"auto", "embedded", "schur", "sparse"}
        IDA's linear-solver path, as in :func:`kelvinnet.solve`.  ``"auto"`` takes the
        embedded driver (compiled callbacks, no Python inside a frame) where it runs,
        else the scikit-sundae paths, which call Python at every residual and are much
        slower per frame.

    Attributes
    ----------
    path : str
        The path that runs: ``"embedded"``, ``"schur"``, ``"sparse"``, or ``"static"``
        (a purely elastic scene without mass: equilibrium at each frame's end).
    embedded_unavailable : str or None
        Why the embedded driver does not run (``None`` when it does).
    t : float
        The time reached.
    restarts : int
        Frames that started with a re-equilibration (a load jump, or the first frame).

    Raises
    ------
    ValueError
        Bad arguments, before any work.

    Notes
    -----
    :meth:`advance` takes ``load`` as a number (constant over the frame), a pair
    ``(start, end)`` (linear over the frame), or ``{0: number or pair}`` (by load
    group; a scene has one load, group 0).  A scene with load groups takes the dict
    ``{group: number or pair}``, keyed by group index (the order of the scene's
    groups); a group the dict does not name holds its last value over the frame.  A
    frame whose start value differs from the previous frame's end value (the first
    frame: from 0) starts with a jump, handled as a breakpoint of
    :func:`kelvinnet.solve`: the state just after the jump is the right limit (with mass
    or damping, only the massless undamped displacements jump; the velocities and the
    other displacements are continuous).  Continuous frames (linear frames that join,
    or repeated constants) carry on without a restart.  Continuity is exact equality of
    the two values (of every group's).
    """

    def __init__(self, scene, rtol: float = 1e-6, atol: float | None = None,
                 linsolver: str = "auto") -> None:
        from ..model.scene import Scene

        if not isinstance(scene, Scene):
            raise ValueError(f"scene must be a kelvinnet.Scene, got {type(scene).__name__}")
        self.rtol = check_rtol(rtol)
        if atol is not None:
            atol = check_positive("atol", atol)
        if linsolver not in PATHS:
            raise ValueError(f"unknown linsolver {linsolver!r}; choose one of {list(PATHS)}")
        from ..assembly import Assembly
        from .ida import _atol_vector, _choose_path
        from .newton import NewtonCounts

        self.scene = scene
        self._asm = asm = Assembly(scene)
        self.t = 0.0
        self.restarts = 0
        # the load at t (the last frame's end value): one number per group with groups
        self._value = 0.0 if asm.groups is None else np.zeros(len(asm.groups))
        self._newton = NewtonCounts()
        self._y = np.zeros(asm.n_y)
        self.embedded_unavailable = None
        if asm.n_q == 0 and asm.inertia is None:  # with mass or damping: IDA on x (and v)
            self.path, self._engine = "static", None
            return
        self._atol = _atol_vector(asm, self.rtol, atol)
        path, pre, why_not = _choose_path(asm, linsolver, [])
        self.embedded_unavailable = why_not
        if path == "embedded":
            from .sundials.embedded import EmbeddedUnavailable
            try:
                self._engine = _EmbeddedEngine(asm, pre, self.rtol, self._atol)
            except EmbeddedUnavailable as exc:
                if linsolver == "embedded":
                    raise ValueError(f"linsolver 'embedded' cannot run this scene: {exc}") from None
                self.embedded_unavailable = str(exc)
                path = "schur" if asm.n_free >= 64 else "sparse"
        if path != "embedded":
            self._engine = _ScikitEngine(asm, path, pre, self.rtol, self._atol)
        self.path = path

    # -- the public face ------------------------------------------------------------
    def advance(self, dt: float, *, load) -> StepState:
        """Integrate one frame, ``[t, t + dt]``, under ``load``; returns the state at
        ``t + dt``.

        Parameters
        ----------
        dt : float
            The frame's length (positive, finite).
        load : float, (float, float), or dict
            The load over the frame: a number (constant), a pair ``(start, end)``
            (linear from ``start`` at ``t`` to ``end`` at ``t + dt``), or
            ``{0: number or pair}`` (by load group; a scene has one load, group 0).
            With load groups, ``{group: number or pair}``; unnamed groups hold.

        Returns
        -------
        StepState

        Raises
        ------
        ValueError
            A bad ``dt`` or ``load``, before any work (the stepper is unchanged).
        SolverError
            IDA or the restart Newton failed; the message names the time reached.
            The stepper cannot continue after one.
        """
        if not isinstance(dt, numbers.Real) or isinstance(dt, (bool, np.bool_)) \
                or not math.isfinite(dt) or dt <= 0:
            raise ValueError(f"dt must be a positive finite number, got {dt!r}")
        if self.t + float(dt) == self.t:
            raise ValueError(f"dt={dt!r} is below the resolution of t={self.t!r}")
        if self._asm.groups is None:
            v0, v1 = _frame_load(load)
        else:
            v0, v1 = _group_frame_load(load, self._value)
        if getattr(self, "_failed", None) is not None:
            raise RuntimeError(f"the stepper failed at t={self._failed:.9g}; make a new one")
        from ..errors import SolverError

        dt = float(dt)
        t0, t1 = self.t, self.t + dt
        slope = (v1 - v0) / dt
        try:
            if self._engine is None:
                self._static(t1, v1)
            elif not np.array_equal(v0, self._value) or not self._engine.started:
                self._restart_frame(t0, t1, v0, slope)
            else:
                self._engine.advance(t1, v0, slope)
        except BaseException as exc:  # a failure or an interrupt inside the frame
            self._failed = exc.t if isinstance(exc, SolverError) else t0
            raise
        if self._engine is not None:
            self._y = self._engine.y.copy()
        self.t, self._value = t1, v1
        return StepState(self._asm, t1, v1, self._y)

    @property
    def state(self) -> StepState:
        """The state at :attr:`t` (at rest before the first frame)."""
        return StepState(self._asm, self.t, self._value, self._y.copy())

    @property
    def steps(self) -> int:
        """IDA's accepted steps so far."""
        return 0 if self._engine is None else self._engine.steps

    def close(self) -> None:
        """Free IDA's memory now (otherwise when the stepper is garbage-collected)."""
        if self._engine is not None:
            self._engine.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass

    # -- frames -----------------------------------------------------------------------
    def _restart_frame(self, t0: float, t1: float, v0: float, slope: float) -> None:
        from ..model.loads import Piece, _affine
        from .ida import _restart

        asm = self._asm
        if asm.groups is None:
            piece = Piece(t0, t1, *_affine(t0, v0, slope))
        else:  # one affine piece per group, stacked as a load-group piece
            from ..model.groups import GroupPiece, _Stacked
            parts = [Piece(t0, t1, *_affine(t0, a, b)) for a, b in zip(v0, slope)]
            piece = GroupPiece(t0, t1, _Stacked(parts, "value"), _Stacked(parts, "rate"))
        x, Q = asm.split(self._y)
        v = self._y[asm.n_free + asm.n_q:].copy()  # the velocities (none without mass)
        _, y0, yp0, h0 = _restart(asm, x.copy(), Q.copy(), piece, self.rtol, self._atol,
                                  self._newton, v)
        self._engine.restart(t0, y0, yp0, h0, t1, v0, slope)
        self.restarts += 1

    def _static(self, t1: float, v1: float) -> None:
        from .newton import equilibrium

        asm = self._asm
        Q = np.zeros((asm.n_links, 0))
        self._y = equilibrium(asm, self._y[: asm.n_free].copy(), Q, v1, t1, self._newton)


class _EmbeddedEngine:
    """The embedded driver kept alive across frames: a restart re-initializes IDA
    (:meth:`EmbeddedIDA.run_piece`), a continuous frame only resets the load's affine
    coefficients and the stop time (:meth:`EmbeddedIDA.continue_to`)."""

    def __init__(self, asm, pre, rtol, atol) -> None:
        from .sundials.embedded import EmbeddedIDA

        from .sundials.embedded import EmbeddedUnavailable

        self.ida = EmbeddedIDA(asm, pre, rtol, atol, nonaffine=NONAFFINE)
        try:
            self.ida.suppress_algebraic_error_test()
        except Exception as exc:  # ctypes or SUNDIALS: nothing has run yet
            self.ida.close()
            raise EmbeddedUnavailable(f"setting up the embedded driver failed: "
                                      f"{type(exc).__name__}: {exc}") from exc
        self.asm = asm
        self.started = False
        self.origin = 0.0   # the global time of the local clock's zero
        self.local = 0.0    # IDA's time (local clock) at the last frame's end
        self._steps_before = 0
        self._none = np.empty(0, dtype=np.int64)

    @property
    def y(self) -> np.ndarray:
        return self.ida.y

    @property
    def steps(self) -> int:
        return self._steps_before + (self._current_steps() if self.started else 0)

    def _current_steps(self) -> int:
        return self.ida._counter(self.ida.lib.ida.IDAGetNumSteps)

    def restart(self, t0, y0, yp0, h0, t1, v0, slope) -> None:
        from .ida import MAX_NUM_STEPS

        if self.started:
            self._steps_before += self._current_steps()
        self.origin, self.started = t0, True
        local1 = t1 - t0
        self._guard(t0, lambda: self.ida.run_piece(
            y0, yp0, h0, np.array([local1]), v0, slope, None, self._none,
            max_steps=MAX_NUM_STEPS))
        self.local = local1

    def advance(self, t1, v0, slope) -> None:
        from .ida import MAX_NUM_STEPS

        s0 = self.local
        s1 = t1 - self.origin
        # value = v0 + slope (s - s0) on the local clock
        self._guard(self.origin + s0, lambda: self.ida.continue_to(
            s1, v0 - slope * s0, slope, max_steps=MAX_NUM_STEPS))
        self.local = s1

    def _guard(self, t_start, call) -> None:
        from ..errors import FailureReason, SolverError
        from .ida import failure_reason
        from .sundials.embedded import IDAFailure, NotPositiveDefinite

        try:
            call()
        except IDAFailure as exc:
            t_fail = self.origin + exc.t_local
            raise SolverError(f"IDA failed at t={t_fail:.9g} (frame from t={t_start:.9g}): "
                              f"{exc.flag_name}", t_fail, failure_reason(exc.flag_name)) from None
        except NotPositiveDefinite as exc:
            t_fail = self.origin + exc.t_local
            raise SolverError(f"IDA failed at t={t_fail:.9g} (frame from t={t_start:.9g}): the "
                              "displacement system is no longer positive definite (a limit "
                              "point or loss of stability), which the embedded driver's "
                              "banded Cholesky cannot factorize; linsolver='schur' "
                              "factorizes it by SuperLU", t_fail,
                              FailureReason.NOT_POSITIVE_DEFINITE) from None

    def close(self) -> None:
        self.ida.close()


class _AffineLoad:
    """The load on the local clock, ``c0 + c1 s``, read by the Python residual."""

    c0 = c1 = 0.0

    def value(self, s: float) -> float:
        return self.c0 + self.c1 * s


class _ScikitEngine:
    """scikit-sundae's IDA kept across frames (Python at every residual): a restart
    builds a solver (scikit-sundae applies a first step only at construction), a
    continuous frame steps the same solver on to the new stop time."""

    def __init__(self, asm, path, pre, rtol, atol) -> None:
        from .ida import _linear_solver_options

        self.asm, self.path, self.rtol, self.atol = asm, path, rtol, atol
        self.load = _AffineLoad()
        self.options, _ = _linear_solver_options(asm, path, self.load, pre)
        self.started = False
        self.origin = self.local = 0.0
        self.solver = None
        self.y = np.zeros(asm.n_y)
        self._steps = 0
        load, asm_residual = self.load, asm.residual

        def resfn(t, y, yp, res):
            asm_residual(y, yp, load.c0 + load.c1 * t, res)

        self.resfn = resfn

    @property
    def steps(self) -> int:
        return self._steps

    def restart(self, t0, y0, yp0, h0, t1, v0, slope) -> None:
        import warnings

        from .ida import MAX_NUM_STEPS
        from .sundials.sksundae import SafeIDA

        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="Custom sparse Jacobian")
            self.solver = SafeIDA(self.resfn, rtol=self.rtol, atol=self.atol,
                                  algebraic_idx=self.asm.algebraic_idx.tolist(),
                                  max_num_steps=MAX_NUM_STEPS, first_step=h0, **self.options)
        self.origin, self.local, self.started = t0, 0.0, True
        self.load.c0, self.load.c1 = v0, slope
        self._check(self.solver.init_step(0.0, y0, yp0), t0)
        self._step_to(t1 - t0, t0)

    def advance(self, t1, v0, slope) -> None:
        s0 = self.local
        self.load.c0, self.load.c1 = v0 - slope * s0, slope
        self._step_to(t1 - self.origin, self.origin + s0)

    def _step_to(self, s1, t_start) -> None:
        from ..errors import FailureReason, SolverError
        from .ida import MAX_NUM_STEPS

        # One-step mode with the frame's end as the stop time: IDA returns there exactly.
        for _ in range(MAX_NUM_STEPS):
            r = self._check(self.solver.step(s1, method="onestep", tstop=s1), t_start)
            self._steps += 1
            if r.t >= s1:
                break
        else:
            t_hit = self.origin + float(r.t)
            raise SolverError(f"IDA failed at t={t_hit:.9g} (frame from t={t_start:.9g}): "
                              f"step budget of {MAX_NUM_STEPS} steps for this frame exhausted",
                              t_hit, FailureReason.STEP_LIMIT)
        self.y = np.asarray(r.y, dtype=float)
        self.local = s1

    def _check(self, r, t_start):
        from ..errors import SolverError
        from .ida import _FLAG_NAMES, failure_reason

        if not r.success:
            t_fail = self.origin + float(np.max(r.t, initial=0.0))
            raise SolverError(f"IDA failed at t={t_fail:.9g} (frame from t={t_start:.9g}): "
                              f"{r.message}", t_fail,
                              failure_reason(_FLAG_NAMES.get(r.status, "")))
        return r

    def close(self) -> None:
        self.solver = None
