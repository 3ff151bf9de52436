"""Relaxation kernels for the Volterra reference solver.

The Volterra solver sees the memory of a link only through a normalised relaxation
function ``g(t) = G(t) / G(0)`` (so ``g(0) = 1``; the instantaneous modulus lives in
the elastic law, ``W''(0) = K~``).  Any callable of arrays serves; this module ships

- :class:`PronyKernel`: a :class:`~kelvinnet.Prony` spectrum seen as a function;
- :class:`BoxSpectrum`: Fung's continuous box spectrum, which no finite set of
  internal variables represents exactly;
- :func:`fit_prony`: a non-negative least-squares Prony fit of any kernel, so that
  the IDA solver can run an approximation of it;
- :func:`check_kernel`: the validation every kernel passes before any work.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from .checks import check_positive
from .spectrum import Prony

__all__ = ["PronyKernel", "LinkKernels", "BoxSpectrum", "fit_prony", "check_kernel"]

Kernel = Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True, eq=False)
class PronyKernel:
    """``g(t) = gamma0 + sum_n gamma_n exp(-t / tau_n)`` of a Prony spectrum."""

    spec: Prony

    def __post_init__(self) -> None:
        if not isinstance(self.spec, Prony):
            raise ValueError(f"spec must be a Prony spectrum, got {type(self.spec).__name__}")

    def __call__(self, t: np.ndarray) -> np.ndarray:
        return self.spec.relaxation(t) / self.spec.modulus


@dataclass(frozen=True, eq=False)
class LinkKernels:
    """Per-link normalised kernels ``g_k(t)`` of a multi-material scene: each link's
    material's :class:`PronyKernel`; ``g(t)`` has shape ``t.shape + (n_links,)``."""

    materials: tuple  # ((link_indices, Material), ...), every link once
    n_links: int

    def __call__(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        out = np.empty(t.shape + (self.n_links,))
        for links, mat in self.materials:
            out[..., links] = PronyKernel(mat.spec)(t)[..., None]
        return out


@dataclass(frozen=True)
class BoxSpectrum:
    """Fung's continuous box spectrum of relaxation times between ``tau1`` and ``tau2``.

    .. math::

        g(t) = \\frac{1 + C\\,[E_1(t/\\tau_2) - E_1(t/\\tau_1)]}{1 + C \\ln(\\tau_2/\\tau_1)}

    with the exponential integral ``E1`` (``scipy.special.exp1``).  ``g(0) = 1`` and
    ``g(inf) = 1 / (1 + C ln(tau2/tau1))``; the relaxation spectrum is ``C`` per unit
    ``ln tau`` on ``[tau1, tau2]``, which is why a Prony fit needs a few terms per decade.

    Parameters
    ----------
    C : float
        Spectrum height, ``C > 0``.
    tau1, tau2 : float
        Shortest and longest relaxation times, ``0 < tau1 < tau2``.
    """

    C: float
    tau1: float
    tau2: float

    def __post_init__(self) -> None:
        check_positive("C", self.C)
        check_positive("tau1", self.tau1)
        check_positive("tau2", self.tau2)
        if self.tau2 <= self.tau1:
            raise ValueError(f"tau2 must exceed tau1, got tau1={self.tau1}, tau2={self.tau2}")

    @property
    def equilibrium(self) -> float:
        """``g(inf)``."""
        return 1.0 / (1.0 + self.C * np.log(self.tau2 / self.tau1))

    def __call__(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        out = np.empty_like(t)
        zero = t == 0
        # E1 diverges at 0 but the difference tends to ln(tau2/tau1): take the limit
        # exactly; for t > 0 the difference of two accurate E1 values loses at most
        # eps * |ln t| absolutely, far below any discretisation error.
        out[zero] = np.log(self.tau2 / self.tau1)
        tp = t[~zero]
        import scipy.special as ssp  # on first use: a fifth of a second at import

        out[~zero] = ssp.exp1(tp / self.tau2) - ssp.exp1(tp / self.tau1)
        return (1.0 + self.C * out) * self.equilibrium


def check_kernel(kernel, t_end: float) -> Kernel:
    """Validate ``kernel`` and return it normalised to ``g(0) = 1``.

    A kernel must be a callable of float arrays returning finite values of the same
    shape, with ``g(0) > 0``.  It is probed on a small array spanning ``[0, t_end]``
    before any work.  A kernel with ``g(0) != 1`` is divided by ``g(0)``: the
    instantaneous modulus is the elastic law's ``W''(0)``, not the kernel's.

    Raises
    ------
    ValueError
        Naming ``kernel`` and what is wrong.
    """
    if not callable(kernel):
        raise ValueError(f"kernel must be a callable g(t) of arrays, got {kernel!r}")
    probe = np.array([0.0, 1e-6 * t_end, 0.1 * t_end, 0.5 * t_end, t_end])
    try:
        values = kernel(probe.copy())
    except Exception as exc:  # any failure on arrays means "not a callable of arrays"
        raise ValueError(f"kernel must be a callable of arrays: calling it on an array "
                         f"raised {type(exc).__name__}: {exc}") from None
    try:
        values = np.asarray(values, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"kernel must return real numbers, got {values!r}") from None
    if values.shape != probe.shape:
        raise ValueError(f"kernel must return an array of the input's shape {probe.shape}, "
                         f"got shape {values.shape}")
    if not np.isfinite(values[0]):
        raise ValueError(f"kernel must be finite at t=0, got g(0)={values[0]!r}")
    if not np.all(np.isfinite(values)):
        raise ValueError(f"kernel must be finite on [0, t_end], got {values.tolist()}")
    g0 = float(values[0])
    if g0 <= 0:
        raise ValueError(f"kernel must be positive at t=0, got g(0)={g0!r}")
    if g0 == 1.0:
        return kernel
    return lambda t: np.asarray(kernel(t), dtype=float) / g0


def fit_prony(kernel: Kernel, t_min: float, t_max: float, per_decade: int = 2,
              modulus: float = 1.0, samples_per_decade: int = 40) -> Prony:
    """Non-negative least-squares Prony fit of a normalised kernel.

    Relaxation times are log-spaced from ``t_min`` to ``t_max`` with ``per_decade``
    per decade; the weights ``gamma0, gamma_n >= 0`` minimise the squared error at
    ``samples_per_decade`` log-spaced times per decade over ``[t_min/10, 10 t_max]``
    plus ``t = 0`` and the far tail, with ``g(0) = 1`` imposed by a heavily weighted row
    and an exact final rescaling (a :class:`Prony` must have weights summing to 1).

    Parameters
    ----------
    kernel : callable
        ``g(t)`` with ``g(0) = 1`` (normalised by :func:`check_kernel` if not).
    t_min, t_max : float
        Shortest and longest relaxation time of the fit, ``0 < t_min < t_max``.
    per_decade : int
        Terms per decade (2 gives a sup error of order 1e-3 for a box spectrum).
    modulus : float
        ``K~`` of the returned spectrum (the scene's ``W''(0)``).
    samples_per_decade : int
        Collocation density.

    Returns
    -------
    Prony
    """
    t_min = check_positive("t_min", t_min)
    t_max = check_positive("t_max", t_max)
    if t_max <= t_min:
        raise ValueError(f"t_max must exceed t_min, got t_min={t_min}, t_max={t_max}")
    if isinstance(per_decade, bool) or not isinstance(per_decade, (int, np.integer)) \
            or per_decade < 1:
        raise ValueError(f"per_decade must be an integer >= 1, got {per_decade!r}")
    g = check_kernel(kernel, 10 * t_max)
    decades = np.log10(t_max / t_min)
    n_tau = int(np.ceil(decades * per_decade)) + 1
    taus = np.logspace(np.log10(t_min), np.log10(t_max), n_tau)
    lo, hi = np.log10(t_min) - 1, np.log10(t_max) + 1
    t = np.concatenate([[0.0], np.logspace(lo, hi, int((hi - lo) * samples_per_decade) + 1),
                        [1e3 * t_max]])
    A = np.column_stack([np.ones_like(t), np.exp(-t[:, None] / taus)])
    b = np.asarray(g(t), dtype=float)
    w = np.ones_like(t)
    w[0] = 1e3  # g(0) = 1: the instantaneous modulus must be kept
    import scipy.optimize as so  # here, not at import: importing it is slow (docs/developer.md)

    coef, _ = so.nnls(A * w[:, None], b * w)
    coef = coef / coef.sum()
    keep = coef[1:] > 0
    return Prony(taus[keep], gamma0=float(coef[0]), gammas=coef[1:][keep],
                 modulus=modulus)
