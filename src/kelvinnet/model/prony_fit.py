"""Prony spectra fitted to measurements: a relaxation modulus ``G(t)``, or storage and
loss moduli ``E'(w)``, ``E''(w)`` (a DMA master curve).

The relaxation times are fixed on a log-spaced grid over the data's range (``1/w_max``
to ``1/w_min``, or ``t_min`` to ``t_max``); the long-time modulus and the arm moduli
are then a *linear* least-squares problem with non-negative unknowns, solved by NNLS;
arms whose weight comes out below 1e-12 of the instantaneous modulus are dropped.
Every residual is relative: by default (``relative_to="complex"``)
``(E'_fit - E'_data) / |E*_data|`` and the same for ``E''`` (so a small, noisy ``E''`` is
not over-weighted); with ``relative_to="each"`` each modulus relative to itself,
``(E'_fit - E'_data) / E'_data`` and ``(E''_fit - E''_data) / E''_data``; in the time
domain ``(G_fit - G_data) / G_data``.  The error reported and checked is the same relative one, per data point:
``|E*_fit - E*_data| / |E*_data|``, or ``|G_fit - G_data| / G_data``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .checks import check_finite_array, check_positive

__all__ = ["FitError", "fit_spectrum", "fit_error", "check_measurements"]


@dataclass(frozen=True)
class FitError:
    """How far a spectrum is from measured data (relative, per data point).

    Attributes
    ----------
    relative : ndarray
        ``|E*_fit - E*_data| / |E*_data|`` (frequency data) or ``|G_fit - G_data| / G_data``.
    max, rms : float
        Largest and root-mean-square of ``relative``.
    at : float
        The frequency (rad/s) or time of the largest error.
    """

    relative: np.ndarray
    max: float
    rms: float
    at: float

    def __str__(self) -> str:
        return f"max {self.max:.3g} (at {self.at:.4g}), rms {self.rms:.3g}"


def check_measurements(t=None, relaxation=None, omega=None, storage=None, loss=None,
                       source: str | None = None) -> tuple[str, tuple[np.ndarray, ...]]:
    """Validate one kind of data: ``("time", (t, G))`` or ``("frequency", (w, E', E''))``."""
    where = f" (in {source})" if source else ""
    time = t is not None or relaxation is not None
    freq = omega is not None or storage is not None or loss is not None
    if time == freq:
        raise ValueError("give either t= and relaxation=, or omega=, storage= and loss=")
    names = ("t", "relaxation") if time else ("omega", "storage", "loss")
    values = (t, relaxation) if time else (omega, storage, loss)
    arrays = []
    for name, v in zip(names, values):
        if v is None:
            raise ValueError(f"{name} is missing: give {', '.join(names)} together")
        a = check_finite_array(name, v)
        if a.ndim != 1 or a.size < 2:
            raise ValueError(f"{name}{where} must be a one-dimensional array of at least 2 "
                             f"points, got shape {a.shape}")
        floor_ok = a >= 0 if name == "t" else a > 0
        if not np.all(floor_ok):
            i = int(np.flatnonzero(~floor_ok)[0])
            kind = "negative" if name == "t" else "non-positive"
            raise ValueError(f"{name}{where} has a {kind} value {a[i]!r} at point {i}: "
                             f"{'times' if name == 't' else name} must be "
                             f"{'>= 0' if name == 't' else '> 0'}")
        arrays.append(a)
    if len({a.size for a in arrays}) != 1:
        raise ValueError(f"{', '.join(names)}{where} must have one value per point, got "
                         f"lengths {[a.size for a in arrays]}")
    x = arrays[0]
    if np.unique(x).size != x.size:
        raise ValueError(f"{names[0]}{where} has repeated values")
    if time and not np.any(x > 0):
        raise ValueError(f"t{where} needs a positive time")
    return ("time" if time else "frequency"), tuple(arrays)


def _tau_grid(kind: str, x: np.ndarray, taus, n_terms, per_decade) -> np.ndarray:
    given = sum(v is not None for v in (taus, n_terms, per_decade))
    if given > 1:
        raise ValueError("give at most one of taus=, n_terms=, per_decade=")
    if taus is not None:
        grid = check_finite_array("taus", taus).reshape(-1)
        if grid.size == 0 or np.any(grid <= 0) or np.unique(grid).size != grid.size:
            raise ValueError("taus must be distinct positive relaxation times")
        return np.sort(grid)
    if kind == "frequency":
        lo, hi = 1.0 / x.max(), 1.0 / x.min()
    else:
        lo, hi = x[x > 0].min(), x.max()
    decades = np.log10(hi / lo)
    if n_terms is not None:
        if isinstance(n_terms, bool) or not isinstance(n_terms, (int, np.integer)) or n_terms < 1:
            raise ValueError(f"n_terms must be an integer >= 1, got {n_terms!r}")
        n = int(n_terms)
    else:
        per = 2.0 if per_decade is None else check_positive("per_decade", per_decade)
        n = max(1, int(np.ceil(decades * per - 1e-9)) + 1)
    return np.logspace(np.log10(lo), np.log10(hi), n) if n > 1 else np.array([np.sqrt(lo * hi)])


RELATIVE_TO = ("complex", "each")
_NEGLIGIBLE = 1e-12


def _design(kind: str, data: tuple[np.ndarray, ...], taus: np.ndarray, relative_to: str):
    """Rows of the relative residuals: ``A @ [E_inf, E_1..E_n] - b``."""
    if kind == "frequency":
        w, Es, El = data
        Ms, Ml = (np.hypot(Es, El),) * 2 if relative_to == "complex" else (Es, El)
        wt = w[:, None] * taus
        As = np.column_stack([np.ones_like(w), wt**2 / (1 + wt**2)])
        Al = np.column_stack([np.zeros_like(w), wt / (1 + wt**2)])
        return (np.vstack([As / Ms[:, None], Al / Ml[:, None]]),
                np.concatenate([Es / Ms, El / Ml]))
    t, G = data
    A = np.column_stack([np.ones_like(t), np.exp(-t[:, None] / taus)])
    return A / G[:, None], np.ones_like(G)


def fit_error(spec, t=None, relaxation=None, omega=None, storage=None, loss=None,
              source: str | None = None) -> FitError:
    """The relative error of ``spec`` against measured data (see :class:`FitError`)."""
    kind, data = check_measurements(t, relaxation, omega, storage, loss, source)
    if kind == "frequency":
        w, Es, El = data
        rel = np.hypot(spec.storage(w) - Es, spec.loss(w) - El) / np.hypot(Es, El)
    else:
        w, G = data
        rel = np.abs(spec.relaxation(w) - G) / G
    i = int(np.argmax(rel))
    return FitError(rel, float(rel[i]), float(np.sqrt(np.mean(rel**2))), float(w[i]))


def fit_spectrum(cls, *, t=None, relaxation=None, omega=None, storage=None, loss=None,
                 taus=None, n_terms=None, per_decade=None, tolerance=None,
                 relative_to: str = "complex", source: str | None = None):
    """See :meth:`kelvinnet.Prony.fit`."""
    if relative_to not in RELATIVE_TO:
        raise ValueError(f"relative_to must be one of {list(RELATIVE_TO)}, got {relative_to!r}")
    from scipy.optimize import nnls  # only when fitting (import time of kelvinnet)

    kind, data = check_measurements(t, relaxation, omega, storage, loss, source)
    if tolerance is not None:
        tolerance = check_positive("tolerance", tolerance)
    grid = _tau_grid(kind, data[0], taus, n_terms, per_decade)
    A, b = _design(kind, data, grid, relative_to)
    # Column scaling: the Debye columns of far-off taus are tiny over the data.
    scale = np.linalg.norm(A, axis=0)
    keep = scale > 0
    coef = np.zeros(A.shape[1])
    sol, _ = nnls(A[:, keep] / scale[keep], b, maxiter=50 * A.shape[1])
    coef[keep] = sol / scale[keep]
    e_inf, arms = coef[0], coef[1:]
    modulus = e_inf + arms.sum()
    if not modulus > 0:
        raise ValueError("the fit found no positive modulus: check the data's units and sign")
    # NNLS leaves round-off weights (~1e-17) on arms the data do not need; an arm below
    # 1e-12 of the instantaneous modulus changes no modulus measurably: drop it.
    active = arms > _NEGLIGIBLE * modulus
    gammas = arms[active] / modulus
    spec = cls(grid[active], gamma0=max(0.0, 1.0 - gammas.sum()), gammas=gammas,
               modulus=modulus)
    if tolerance is not None:
        err = fit_error(spec, t, relaxation, omega, storage, loss, source)
        if err.max > tolerance:
            where = f" to the data in {source}" if source else ""
            x = "omega" if kind == "frequency" else "t"
            raise ValueError(
                f"tolerance={tolerance:g} not met: the fit{where} with {grid.size} relaxation "
                f"times is off by {err.max:.3g} (relative) at {x}={err.at:.4g} (rms "
                f"{err.rms:.3g}); try more terms (per_decade=) or check the data")
    return spec
