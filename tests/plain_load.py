"""A user's own load: a :class:`kelvinnet.Load` subclass whose pieces are plain
callables rather than the formulas of :mod:`kelvinnet.model.loads`, which only the
solver paths that call Python can evaluate."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

import kelvinnet as kn


@dataclass(frozen=True)
class PlainCosine(kn.Load):
    """``amplitude cos(omega t)`` for ``t >= 0``, as lambdas."""

    amplitude: float
    omega: float

    @property
    def time_scale(self) -> float:
        return 1.0 / self.omega

    def _pieces(self, t_end):
        A, w = self.amplitude, self.omega
        return [(0.0, lambda t: A * np.cos(w * np.asarray(t, dtype=float)),
                 lambda t: -A * w * np.sin(w * np.asarray(t, dtype=float)))]
