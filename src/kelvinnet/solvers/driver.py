"""The piece-by-piece driver every method plugs into.

A solve is the same on every method: split the load into its pieces (between
breakpoints, where a method restarts), hand each piece the output times it owns, keep
what the fields need at those outputs, count, time, and build the
:class:`~kelvinnet.solution.Solution`.  The driver owns all of that; a method supplies
only its integration over one piece (:meth:`Method.advance`), as scipy's ``OdeSolver``
owns the bookkeeping and a method supplies ``_step_impl``.

Outputs are kept as what the kept fields depend on, parts of the free displacements
and the arm sums (:meth:`~kelvinnet.assembly.Assembly.fields_of`), in an
:class:`~kelvinnet.assembly.outputs.OutputPlan` (``keep=`` of :func:`kelvinnet.solve`:
every field, the response only, fields at some times, on some nodes or links, or
streamed to disk).  The driver's Python runs once per piece and once per solve, never
per step.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..assembly import Assembly
from ..assembly.outputs import OutputPlan
from ..errors import FailureReason, SolverError
from ..model.keep import Kept, resolve_keep
from ..model.loads import Piece
from ..solution import Solution, SolveStats
from .common import scene_pieces

__all__ = ["Span", "Tally", "Method", "Driver", "outputs_per_piece"]


def outputs_per_piece(pieces: list[Piece], t_eval: np.ndarray) -> list[np.ndarray]:
    """Indices of ``t_eval`` owned by each piece: ``start <= t < stop``, the last
    piece also owning ``t_end``.  An output at a breakpoint reports the right limit."""
    owned = []
    for i, p in enumerate(pieces):
        last = i == len(pieces) - 1
        mask = (t_eval >= p.start) & ((t_eval <= p.stop) if last else (t_eval < p.stop))
        owned.append(np.flatnonzero(mask))
    return owned


@dataclass(frozen=True)
class Span:
    """One load piece and the output times it owns (indices into ``t_eval``)."""

    piece: Piece
    index: np.ndarray     #: every output the piece owns
    at_start: np.ndarray  #: outputs at the piece's start (the right limit of a jump)
    inner: np.ndarray     #: outputs strictly inside the piece
    at_stop: np.ndarray   #: outputs at its stop (only the last piece owns one)

    @classmethod
    def of(cls, piece: Piece, idx: np.ndarray, t_eval: np.ndarray) -> Span:
        t = t_eval[idx]
        return cls(piece, idx, idx[t == piece.start],
                   idx[(t > piece.start) & (t < piece.stop)], idx[t == piece.stop])

    @property
    def start(self) -> float:
        return self.piece.start

    @property
    def stop(self) -> float:
        return self.piece.stop

    def local_times(self, t_eval: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The piece's own clock (``t - start``): the inner outputs, then its end
        (integrated to whether or not it is an output of this piece), and the output
        indices they fill (one shorter than the times when the end is not owned)."""
        times = np.append(t_eval[self.inner] - self.start, self.stop - self.start)
        return times, np.concatenate([self.inner, self.at_stop])


@dataclass
class Tally:
    """The counters of :class:`~kelvinnet.solution.SolveStats` while a solve runs;
    a method adds to them, the driver fills in restarts (the boundaries between pieces
    less those the method ``joined``) and wall time."""

    steps: int = 0
    residual_evals: int = 0
    jacobian_evals: int = 0
    factorizations: int = 0
    #: load boundaries a method integrated across without a restart (continuous load)
    joined: int = 0
    extra: dict = field(default_factory=dict)


class Method:
    """What a method supplies to the :class:`Driver`.

    Attributes
    ----------
    name : str
        ``Solution.method`` (``"ida"``, ``"volterra"``, ...).
    label : str
        ``SolveStats.method``: the method and the path that ran (``"ida/embedded"``).
    """

    name = ""
    label = ""

    def unknowns(self, drv: Driver) -> int:
        """Size of the system the method integrates (default: the whole DAE)."""
        return drv.asm.n_y

    def begin(self, drv: Driver) -> None:
        """Set up before the first piece (default: nothing)."""

    def advance(self, drv: Driver, span: Span) -> None:
        """Integrate over ``span``'s piece from the state left by the previous one and
        keep the outputs it owns (:meth:`Driver.keep`)."""
        raise NotImplementedError

    def finish(self, drv: Driver) -> None:
        """Add the method's counters to ``drv.tally`` after the last piece."""

    def fields(self, drv: Driver) -> dict | None:
        """The Solution's fields, when the method keeps its own (default ``None``:
        the driver's from the kept displacements and arm sums)."""
        return None

    def close(self) -> None:
        """Release what :meth:`begin` acquired; called however the solve ends."""


class Driver:
    """Runs one :class:`Method` over a scene's load pieces.

    Parameters
    ----------
    asm : Assembly
    t_eval : ndarray
        Output times (checked by :func:`kelvinnet.solve`).
    wall0 : float, optional
        ``time.perf_counter()`` at the start of the solve (default: now).
    max_wall : float, optional
        Wall-time budget (s) that :meth:`check_wall` enforces.
    kept : Kept, optional
        What to keep (:func:`kelvinnet.model.keep.resolve_keep`); default every field.
    """

    def __init__(self, asm: Assembly, t_eval: np.ndarray, wall0: float | None = None,
                 max_wall: float | None = None, kept: Kept | None = None) -> None:
        self.asm = asm
        self.scene = asm.scene
        self.t_eval = t_eval
        self.wall0 = time.perf_counter() if wall0 is None else wall0
        self.max_wall = max_wall
        self.pieces = scene_pieces(self.scene)
        self.spans = [Span.of(p, idx, t_eval)
                      for p, idx in zip(self.pieces, outputs_per_piece(self.pieces, t_eval))]
        n = t_eval.size
        if kept is None:
            kept = resolve_keep("all", self.scene.net, t_eval, self.scene.t_end)
        self.kept = kept
        self.outputs = OutputPlan(asm, kept, n)
        self.values = np.empty((n, *asm.value_shape))  # one number per load group
        self.tally = Tally()

    def keep(self, rows, x: np.ndarray, S: np.ndarray) -> None:
        """Keep free displacements ``x`` and arm sums ``S`` as outputs ``rows`` (what
        of them the kept fields need: :meth:`OutputPlan.keep`)."""
        self.outputs.keep(rows, x, S)

    def keep_state(self, rows, Y: np.ndarray) -> None:
        """:meth:`keep` from full states ``Y = [x, Q]`` or ``[x, Q, v]`` (one per row, or
        one); the velocities, when the scene has them, are kept too (on the kept nodes
        at the kept times)."""
        self.outputs.keep_state(rows, Y)

    def check_wall(self, t: float, who: str) -> None:
        """A :class:`SolverError` (``WALL_TIME``) once the budget is spent."""
        if self.max_wall is not None and time.perf_counter() - self.wall0 > self.max_wall:
            raise SolverError(f"{who} stopped at t={t:.9g}: wall-time budget "
                              f"max_wall={self.max_wall:g} s exceeded", t,
                              FailureReason.WALL_TIME)

    def run(self, method: Method) -> Solution:
        """Integrate piece by piece and return the Solution (stats included)."""
        try:
            method.begin(self)
            for span in self.spans:
                method.advance(self, span)
                self.values[span.index] = span.piece.value(self.t_eval[span.index])
                self.outputs.release()
            method.finish(self)
        finally:
            method.close()
        fields = method.fields(self)
        if fields is None:
            fields = self.outputs.fields(self.values)
        fields.setdefault("load", self.values)
        fields.setdefault("kept", self.kept)
        c = self.tally
        stats = SolveStats(method=method.label or method.name, unknowns=method.unknowns(self),
                           steps=c.steps, residual_evals=c.residual_evals,
                           jacobian_evals=c.jacobian_evals, factorizations=c.factorizations,
                           restarts=len(self.pieces) - 1 - c.joined,
                           wall_time=time.perf_counter() - self.wall0, extra=dict(c.extra))
        return Solution(t=self.t_eval.copy(), stats=stats, method=method.name,
                        scene_summary=self.scene.summary(), network=self.scene.net,
                        control=self.scene.control, controls=self._controls(), **fields)

    def _controls(self) -> tuple[str, ...]:
        groups = self.scene.groups
        return (self.scene.control,) if groups is None else tuple(g.control for g in groups)
