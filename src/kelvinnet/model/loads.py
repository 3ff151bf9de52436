"""Load histories (force or prescribed displacement), smooth between declared breakpoints.

Every load is right-continuous and ``0`` for ``t < 0``.  A load is described by its
*pieces*: on ``[start, stop)`` it equals a smooth function given by a formula valid on
the whole piece.  Solvers integrate one piece at a time and evaluate that piece's own
formula, so the load branch is selected by phase, never by comparing ``t`` with a
switching time (which an integrator stepping past ``t_off`` would get wrong).
"""

from __future__ import annotations

import csv
import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, ClassVar

import numpy as np

from .checks import (MIN_TIME, check_choice, check_finite, check_finite_array,
                     check_positive, check_time)

__all__ = ["Load", "Piece", "Formula", "Affine", "Harmonic", "PiecewiseCubic", "Step",
           "OnOff", "Cosine", "Triangle", "Table"]


@dataclass(frozen=True)
class Piece:
    """The load on ``[start, stop)``: ``value(t)`` and ``rate(t)`` (its derivative).

    ``time_scale`` is the time over which the formula's derivatives change by a factor
    of order one (``1/omega`` for a cosine; ``inf`` for an affine formula): solvers size
    first steps and step budgets by it, since the formula alone does not say.
    """

    start: float
    stop: float
    value: Callable[[np.ndarray], np.ndarray]
    rate: Callable[[np.ndarray], np.ndarray]
    time_scale: float = math.inf

    @property
    def affine(self) -> tuple[float, float] | None:
        """``(value(start), slope)`` when the formula is affine in ``t``, else ``None``."""
        if isinstance(self.value, Affine):
            return float(self.value(self.start)), self.value.slope
        return None

    @property
    def formula(self) -> Formula | None:
        """The piece's formula as data (:class:`Affine`, :class:`Harmonic`,
        :class:`PiecewiseCubic`), which compiled callbacks evaluate without calling
        Python; ``None`` when ``value`` is any other callable (a solver can only call
        it)."""
        return self.value if isinstance(self.value, Formula) else None


class Formula:
    """A piece's formula that says what it is: its fields are plain data (numbers and
    read-only arrays), from which a compiled solver evaluates it; calling it evaluates
    it with numpy, on the global clock.  ``kind`` names the family.

    A :class:`Load` subclass whose pieces use these formulas runs on every solver path;
    one whose pieces are other callables runs on the paths that call Python.
    """

    kind: ClassVar[str]

    def __call__(self, t):
        raise NotImplementedError

    def rate(self, t):
        """The formula's derivative in ``t``."""
        raise NotImplementedError


@dataclass(frozen=True)
class Affine(Formula):
    """``f0 + slope (t - t0)``."""

    t0: float
    f0: float
    slope: float
    kind: ClassVar[str] = "affine"

    def __call__(self, t):
        return self.f0 + self.slope * (np.asarray(t, dtype=float) - self.t0)

    def rate(self, t):
        return np.full_like(np.asarray(t, dtype=float), self.slope)


_Affine = Affine  # the name app/scenes.py and older code use


@dataclass(frozen=True)
class Harmonic(Formula):
    """``amplitude cos(omega t + phase) + offset``."""

    amplitude: float
    omega: float
    phase: float = 0.0
    offset: float = 0.0
    kind: ClassVar[str] = "harmonic"

    # A zero phase or offset is not added: the result is the same to the bit (but for
    # the sign of a zero), and the Python paths call this at every residual.
    def __call__(self, t):
        arg = self.omega * np.asarray(t, dtype=float)
        if self.phase:
            arg = arg + self.phase
        value = self.amplitude * np.cos(arg)
        return value + self.offset if self.offset else value

    def rate(self, t):
        arg = self.omega * np.asarray(t, dtype=float)
        if self.phase:
            arg = arg + self.phase
        return -self.amplitude * self.omega * np.sin(arg)


class PiecewiseCubic(Formula):
    """A cubic in each interval ``[breaks[i], breaks[i + 1])``:
    ``sum_k coefficients[k, i] (t - breaks[i])^(3 - k)``, the layout of scipy's
    :class:`~scipy.interpolate.PPoly` (and evaluated as it evaluates one: the interval
    by bisection, the first and last ones extended beyond the breaks, the powers summed
    from the constant term up).

    Parameters
    ----------
    breaks : array_like, shape (m + 1,)
        Strictly increasing.
    coefficients : array_like, shape (4, m)
    """

    kind: ClassVar[str] = "cubic"

    def __init__(self, breaks, coefficients) -> None:
        from scipy.interpolate import PPoly

        x = np.array(breaks, dtype=float)
        c = np.array(coefficients, dtype=float)
        if x.ndim != 1 or x.size < 2 or c.shape != (4, x.size - 1):
            raise ValueError(f"breaks must have shape (m + 1,) and coefficients (4, m), got "
                             f"{x.shape} and {c.shape}")
        x.setflags(write=False)
        c.setflags(write=False)
        self._x, self._c = x, c
        self._ppoly = PPoly(c, x, extrapolate=True)
        self._slope = self._ppoly.derivative()

    @classmethod
    def of(cls, ppoly) -> "PiecewiseCubic":
        """From a cubic scipy :class:`~scipy.interpolate.PPoly` (e.g. a
        :class:`~scipy.interpolate.PchipInterpolator`)."""
        return cls(ppoly.x, ppoly.c)

    @property
    def breaks(self) -> np.ndarray:
        return self._x

    @property
    def coefficients(self) -> np.ndarray:
        return self._c

    def __repr__(self) -> str:
        return (f"PiecewiseCubic({self._x.size - 1} intervals, "
                f"t in [{self._x[0]:g}, {self._x[-1]:g}])")

    def __call__(self, t):
        return self._ppoly(np.asarray(t, dtype=float))

    def rate(self, t):
        return self._slope(np.asarray(t, dtype=float))


def _constant(c: float) -> tuple[Callable, Callable]:
    return _affine(0.0, c, 0.0)


def _formula(f: Formula) -> tuple[Callable, Callable]:
    """A formula and its derivative, as a piece's ``(value, rate)``."""
    return f, f.rate


def _affine(t0: float, f0: float, slope: float) -> tuple[Callable, Callable]:
    return _formula(Affine(float(t0), float(f0), float(slope)))


class Load:
    """Base class: subclasses define :meth:`_pieces` on ``[0, inf)``."""

    amplitude: float

    @property
    def time_scale(self) -> float:
        """Time over which the formula of a piece changes its derivatives by a factor
        of order one (``inf``: every piece is affine in ``t``)."""
        return math.inf

    def _pieces(self, t_end: float) -> list[tuple[float, Callable, Callable]]:
        """``(start, value, rate)`` per piece, starts increasing from 0."""
        raise NotImplementedError

    def pieces(self, t_end: float) -> list[Piece]:
        """The pieces that cover ``[0, t_end]``, clipped to it."""
        raw = [p for p in self._pieces(t_end) if p[0] < t_end]
        out = []
        for i, (start, value, rate) in enumerate(raw):
            stop = raw[i + 1][0] if i + 1 < len(raw) else t_end
            out.append(Piece(float(start), float(stop), value, rate, self.time_scale))
        return out

    def closing_piece(self, t_end: float) -> Piece | None:
        """The zero-length piece ``[t_end, t_end]`` when the load jumps exactly at
        ``t_end``, else ``None``.

        :meth:`pieces` ends with the piece that runs *up to* ``t_end``; an output at
        ``t_end`` must still report the right limit, as at every other breakpoint, so
        solvers append this piece and re-equilibrate at ``t_end`` under its formula.
        """
        t_end = float(t_end)
        if t_end <= 0.0:
            return None
        beyond = self._pieces(float(np.nextafter(t_end, np.inf)))
        at_end = [p for p in beyond if p[0] == t_end]
        if not at_end:
            return None
        _, value, rate = at_end[-1]
        before = self.pieces(t_end)[-1].value(t_end)
        if float(value(t_end)) == float(before):
            return None  # a kink: the left and right limits agree
        return Piece(t_end, t_end, value, rate, self.time_scale)

    def breakpoints(self, t_end: float) -> np.ndarray:
        """Times in ``(0, t_end)`` where the load jumps or has a kink."""
        return np.array([p.start for p in self.pieces(t_end)[1:]])

    def __call__(self, t: np.ndarray | float) -> np.ndarray:
        """Right-continuous load value at ``t`` (for plots and references)."""
        t = np.asarray(t, dtype=float)
        t_end = float(np.max(t)) + 1.0 if t.size else 1.0
        out = np.zeros_like(t)
        for p in self.pieces(t_end):
            mask = (t >= p.start) & (t < p.stop)
            out[mask] = p.value(t[mask])
        return out

    @property
    def peak(self) -> float:
        """An upper bound of ``|load|``, used to scale absolute tolerances."""
        return abs(self.amplitude)


@dataclass(frozen=True)
class Step(Load):
    """``amplitude`` for ``t >= t_on``."""

    amplitude: float
    t_on: float = 0.0

    def __post_init__(self):
        check_finite("amplitude", self.amplitude)
        check_time("t_on", self.t_on, allow_zero=True)

    def _pieces(self, t_end):
        on = (self.t_on, *_constant(self.amplitude))
        return [on] if self.t_on == 0 else [(0.0, *_constant(0.0)), on]


@dataclass(frozen=True)
class OnOff(Load):
    """``amplitude`` for ``t_on <= t < t_off``, zero otherwise (creep and recovery)."""

    amplitude: float
    t_on: float
    t_off: float

    def __post_init__(self):
        check_finite("amplitude", self.amplitude)
        check_time("t_on", self.t_on, allow_zero=True)
        if check_time("t_off", self.t_off) <= self.t_on:
            raise ValueError(f"t_off must be > t_on, got t_on={self.t_on}, t_off={self.t_off}")

    def _pieces(self, t_end):
        pieces = [] if self.t_on == 0 else [(0.0, *_constant(0.0))]
        return pieces + [(self.t_on, *_constant(self.amplitude)), (self.t_off, *_constant(0.0))]


@dataclass(frozen=True)
class Cosine(Load):
    """``amplitude * cos(omega t)`` for ``t >= 0`` (a jump to ``amplitude`` at 0)."""

    amplitude: float
    omega: float

    def __post_init__(self):
        check_finite("amplitude", self.amplitude)
        if check_positive("omega", self.omega) > 1.0 / MIN_TIME:
            raise ValueError(f"omega={self.omega!r} exceeds {1 / MIN_TIME:g}: its period is "
                             "below the smallest resolvable time; rescale the time unit")

    @property
    def time_scale(self) -> float:
        return 1.0 / self.omega

    def _pieces(self, t_end):
        return [(0.0, *_formula(Harmonic(float(self.amplitude), float(self.omega))))]


@dataclass(frozen=True)
class Triangle(Load):
    """Zero-mean triangle wave with slopes ``+-slope``: up from 0 for a quarter period,
    down to ``-peak``, back up to 0 at ``period``; ``peak = slope * period / 4``.

    The paper's hysteresis uses ``slope = 1 / (2 pi)``.
    """

    slope: float
    period: float

    def __post_init__(self):
        if check_finite("slope", self.slope) == 0:
            raise ValueError("slope must be non-zero")
        check_time("period", self.period)

    @property
    def amplitude(self) -> float:  # the peak value
        return self.slope * self.period / 4

    def _pieces(self, t_end):
        q, A, s = self.period / 4, self.amplitude, self.slope
        pieces = [(0.0, *_affine(0.0, 0.0, s))]
        k = 0
        while (2 * k + 1) * q < t_end:
            t0 = (2 * k + 1) * q
            sign = -1.0 if k % 2 == 0 else 1.0
            pieces.append((t0, *_affine(t0, -sign * A, sign * s)))
            k += 1
        return pieces


class Table(Load):
    """A tabulated history: samples ``(t_i, f_i)``, e.g. an experimental protocol.

    Right-continuous, ``0`` for ``t < t_0`` (a jump to ``f_0`` at ``t_0`` when
    ``f_0 != 0``, a breakpoint like a :class:`Step`'s), held at ``f_last`` for
    ``t >= t_last``.

    ``kind="linear"``: linear between samples, one affine piece per sample interval, so
    every sample is a breakpoint (an integrator restarts there and never steps across
    a kink; but :func:`kelvinnet.solve` on a scene with mass or damping on every node
    carries IDA on across the small kinks of a finely sampled table:
    ``kelvinnet.solvers.inertia.join_unavailable``).  ``kind="pchip"``: scipy's
    monotone cubic :class:`~scipy.interpolate.PchipInterpolator` through the samples
    (no overshoot, ``C^1``), one cubic piece per sample interval, so that here too
    every sample is a breakpoint: the curvature jumps there, and an integrator that
    stepped across it would lose an order (on a 3 x 3 lattice under displacement
    control at rtol 1e-9, 5.8e-8 against 5.8e-9 with a piece per interval).  A
    piece's time scale is its interval over ``2 pi``.  ``kind="previous"``: piecewise
    constant, ``f_i`` on ``[t_i, t_(i+1))`` (a staircase: a jump at every sample where
    the value changes, each sample a breakpoint, like a sequence of steps).
    Every kind's formulas are data (:class:`Affine`, :class:`PiecewiseCubic`), which
    the compiled embedded driver evaluates.

    Parameters
    ----------
    t : array_like, shape (n,)
        Sample times: finite, strictly increasing, ``t[0] >= 0``.  ``n >= 1`` for
        ``"linear"`` and ``"previous"`` (one sample is a step to ``f[0]`` at ``t[0]``),
        ``n >= 2`` for ``"pchip"``.
    f : array_like, shape (n,)
        Sample values (finite).
    kind : {"linear", "pchip", "previous"}

    Raises
    ------
    ValueError
        Naming the parameter: not one-dimensional, lengths that differ, too few
        samples, a non-finite value, ``t`` not strictly increasing or negative.

    Examples
    --------
    >>> load = Table([0.0, 1.0, 3.0], [0.0, 0.01, 0.01])
    >>> float(load(0.5)), float(load(10.0))
    (0.005, 0.01)
    """

    KINDS = ("linear", "pchip", "previous")

    def __init__(self, t, f, kind: str = "linear") -> None:
        kind = check_choice("kind", kind, self.KINDS)
        t = check_finite_array("t", t)
        f = check_finite_array("f", f)
        for name, a in (("t", t), ("f", f)):
            if a.ndim != 1:
                raise ValueError(f"{name} must be one-dimensional, got shape {a.shape}")
        if t.size != f.size:
            raise ValueError(f"t and f must have the same length, got {t.size} and {f.size}")
        need = 2 if kind == "pchip" else 1
        if t.size < need:
            raise ValueError(f"t must hold at least {need} sample(s) for kind={kind!r}, "
                             f"got {t.size}")
        check_time("t[0]", float(t[0]), allow_zero=True)
        steps = np.diff(t)
        if np.any(steps <= 0):
            i = int(np.argmax(steps <= 0))
            raise ValueError(f"t must be strictly increasing: t[{i}]={float(t[i])!r} >= "
                             f"t[{i + 1}]={float(t[i + 1])!r}")
        if t.size > 1 and float(np.min(steps)) < MIN_TIME:
            raise ValueError(f"t has a sample spacing below the smallest resolvable time "
                             f"{MIN_TIME:g}; rescale the time unit")
        t.setflags(write=False)
        f.setflags(write=False)
        pchip = None
        if kind == "pchip":
            from scipy.interpolate import PchipInterpolator
            pchip = PchipInterpolator(t, f, extrapolate=True)
        self._t, self._f, self._pchip = t, f, pchip
        self._cubics: dict[int, PiecewiseCubic] = {}  # per interval, built when first used
        self._kind = kind  # last: from here on the instance is frozen

    def __setattr__(self, name, value):
        if hasattr(self, "_kind"):
            raise dataclasses.FrozenInstanceError(f"cannot assign to field {name!r}")
        object.__setattr__(self, name, value)

    @property
    def t(self) -> np.ndarray:
        """Sample times (read-only)."""
        return self._t

    @property
    def f(self) -> np.ndarray:
        """Sample values (read-only)."""
        return self._f

    @property
    def kind(self) -> str:
        return self._kind

    def __repr__(self) -> str:
        return (f"Table({self._t.size} samples, t in [{self._t[0]:g}, {self._t[-1]:g}], "
                f"kind={self._kind!r})")

    def __eq__(self, other) -> bool:
        return (isinstance(other, Table) and self._kind == other._kind
                and np.array_equal(self._t, other._t) and np.array_equal(self._f, other._f))

    def __hash__(self) -> int:
        return hash((self._kind, self._t.tobytes(), self._f.tobytes()))

    @property
    def amplitude(self) -> float:
        """The largest ``|f_i|`` (monotone cubic interpolation does not overshoot it)."""
        return float(np.max(np.abs(self._f)))

    @property
    def time_scale(self) -> float:
        if self._pchip is None:
            return math.inf
        return float(np.min(np.diff(self._t))) / (2 * math.pi)

    @classmethod
    def read_csv(cls, path, t_column: str = "t", f_column: str = "f",
                 kind: str = "linear") -> "Table":
        """Read samples from a CSV file with a header row naming the columns.

        Blank lines and lines starting with ``#`` are skipped; other columns are
        ignored.

        Parameters
        ----------
        path : str or Path
        t_column, f_column : str
            Header names of the time and value columns.
        kind : {"linear", "pchip", "previous"}

        Raises
        ------
        ValueError
            Naming the file (and the line): unreadable file, a missing column, a cell
            that is not a finite number, times that are not strictly increasing.
        """
        kind = check_choice("kind", kind, cls.KINDS)
        for name, col in (("t_column", t_column), ("f_column", f_column)):
            if not isinstance(col, str) or not col:
                raise ValueError(f"{name} must be a column name, got {col!r}")
        path = Path(path)
        try:
            with path.open(newline="", encoding="utf-8") as fh:
                rows = [(n, row) for n, row in enumerate(csv.reader(fh), start=1)
                        if row and any(c.strip() for c in row)
                        and not row[0].lstrip().startswith("#")]
        except UnicodeDecodeError:
            raise ValueError(f"{path}: not a text file (not UTF-8)") from None
        except (OSError, csv.Error) as exc:
            raise ValueError(f"{path}: cannot read: {getattr(exc, 'strerror', None) or exc}"
                             ) from None
        if not rows:
            raise ValueError(f"{path}: empty file (expected a header row with columns "
                             f"{t_column!r} and {f_column!r})")
        head_line, header = rows[0]
        header = [c.strip() for c in header]
        cols = []
        for col in (t_column, f_column):
            if col not in header:
                raise ValueError(f"{path}, line {head_line}: no column {col!r} in the header "
                                 f"{header}")
            cols.append(header.index(col))
        t, f = [], []
        for n, row in rows[1:]:
            if len(row) != len(header):
                raise ValueError(f"{path}, line {n}: {len(row)} cells, the header has "
                                 f"{len(header)}")
            for j, out in zip(cols, (t, f)):
                cell = row[j].strip()
                try:
                    v = float(cell)
                except ValueError:
                    v = math.nan
                if not math.isfinite(v):
                    raise ValueError(f"{path}, line {n}: column {header[j]!r}: {cell!r} is "
                                     "not a finite number")
                out.append(v)
            if len(t) > 1 and t[-1] <= t[-2]:
                raise ValueError(f"{path}, line {n}: {t_column} must be strictly "
                                 f"increasing, got {t[-2]!r} then {t[-1]!r}")
        try:
            return cls(np.array(t), np.array(f), kind=kind)
        except ValueError as exc:
            raise ValueError(f"{path}: {exc}") from None

    def _pieces(self, t_end):
        t, f = self._t, self._f
        out = [] if t[0] == 0 else [(0.0, *_constant(0.0))]
        # Only the intervals that start before t_end: a long table clipped to a short
        # run builds no piece it will not use.
        n = int(np.searchsorted(t, t_end, side="left"))
        if self._pchip is not None:
            out.extend((float(t[i]), *_formula(self._cubic(i)))
                       for i in range(min(n, t.size - 1)))
        elif self._kind == "previous":
            out.extend((float(t[i]), *_constant(float(f[i])))
                       for i in range(min(n, t.size - 1)))
        else:
            slopes = np.diff(f[: n + 1]) / np.diff(t[: n + 1])
            out.extend((float(t[i]), *_affine(t[i], f[i], slopes[i]))
                       for i in range(min(n, t.size - 1)))
        out.append((float(t[-1]), *_constant(float(f[-1]))))
        return out

    def _cubic(self, i: int) -> PiecewiseCubic:
        """The interpolant on sample interval ``i`` alone: the interpolant's own
        coefficients there, so it gives the whole interpolant's values bit for bit."""
        if i not in self._cubics:
            pp = self._pchip
            self._cubics[i] = PiecewiseCubic(pp.x[i: i + 2], pp.c[:, i: i + 1])
        return self._cubics[i]

    def closing_piece(self, t_end: float) -> Piece | None:
        """A table is continuous except at ``t_0`` (when ``f_0 != 0``); the base class's
        comparison of left and right limits would see a jump at every sample where the
        affine formula of one interval, evaluated at its end, differs from the next
        sample in its last bits.  A staircase (``"previous"``) jumps wherever its value
        changes, and its constants compare exactly."""
        if self._kind == "previous" or (float(t_end) == float(self._t[0])
                                        and self._f[0] != 0.0):
            return super().closing_piece(t_end)
        return None

    def pieces(self, t_end: float) -> list[Piece]:
        if self._pchip is None:
            return super().pieces(t_end)
        # A cubic piece's time scale is its own interval's; the constant pieces before
        # and after the samples are affine.
        out = []
        for p in super().pieces(t_end):
            if p.affine is None:
                i = int(np.searchsorted(self._t, p.start, side="right")) - 1
                scale = float(self._t[i + 1] - self._t[i]) / (2 * math.pi)
            else:
                scale = math.inf
            out.append(dataclasses.replace(p, time_scale=scale))
        return out

    def __call__(self, t: np.ndarray | float) -> np.ndarray:
        """Right-continuous load value at ``t``: the pieces' own formulas, with the
        arithmetic of :meth:`pieces`, found by bisection (``O(log n)`` per time rather
        than a pass over every piece)."""
        t = np.asarray(t, dtype=float)
        ts, fs = self._t, self._f
        out = np.zeros_like(t)
        inside = (t >= ts[0]) & (t < ts[-1])
        if self._pchip is not None:
            out[inside] = self._pchip(t[inside])
        elif self._kind == "previous":
            out[inside] = fs[np.searchsorted(ts, t[inside], side="right") - 1]
        elif np.any(inside):
            i = np.searchsorted(ts, t[inside], side="right") - 1
            slopes = np.diff(fs) / np.diff(ts)
            out[inside] = fs[i] + slopes[i] * (t[inside] - ts[i])
        out[t >= ts[-1]] = fs[-1]
        return out
