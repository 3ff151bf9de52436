"""Load histories (force or prescribed displacement), smooth between declared breakpoints.

Every load is right-continuous and ``0`` for ``t < 0``.  A load is described by its
*pieces*: on ``[start, stop)`` it equals a smooth function given by a formula valid on
the whole piece.  Solvers integrate one piece at a time and evaluate that piece's own
formula, so the load branch is selected by phase, never by comparing ``t`` with a
switching time (which an integrator stepping past ``t_off`` would get wrong).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from .checks import MIN_TIME, check_finite, check_positive, check_time

__all__ = ["Load", "Piece", "Step", "OnOff", "Cosine", "Triangle"]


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
        """``(value(start), slope)`` when the formula is affine in ``t``, else ``None``
        (compiled callbacks evaluate such a piece without calling Python)."""
        if isinstance(self.value, _Affine):
            return float(self.value(self.start)), self.value.slope
        return None


@dataclass(frozen=True)
class _Affine:
    """``f0 + slope (t - t0)``: a formula that says what it is."""

    t0: float
    f0: float
    slope: float

    def __call__(self, t):
        return self.f0 + self.slope * (np.asarray(t, dtype=float) - self.t0)


def _constant(c: float) -> tuple[Callable, Callable]:
    return _affine(0.0, c, 0.0)


def _affine(t0: float, f0: float, slope: float) -> tuple[Callable, Callable]:
    return (_Affine(float(t0), float(f0), float(slope)),
            lambda t: np.full_like(np.asarray(t, dtype=float), slope))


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
        A, w = self.amplitude, self.omega
        return [(0.0, lambda t: A * np.cos(w * np.asarray(t, dtype=float)),
                 lambda t: -A * w * np.sin(w * np.asarray(t, dtype=float)))]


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
