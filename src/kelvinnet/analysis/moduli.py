"""Post-processing of time-domain runs: complex moduli, cycle energies, loop areas.

Complex modulus from a time-domain run
--------------------------------------
For a *linear* scene driven by ``cos(omega t)`` from ``t = 0`` the response is exactly

    y(t) = Re[A exp(i omega t)] + sum_m c_m exp(-r_m t)

with rates ``r_m`` known in advance: with a spectrum shared by every link, a linear
network's equilibrium reads ``K (g * du) = f F`` (``g = G / K~``, ``*`` the Stieltjes
convolution), so the free nodes follow the elastic solution and

- displacement control: reaction ``= K_eff (G * du)``: the transients decay with the
  relaxation rates ``1 / tau_n``;
- force control: ``u = K^-1 f (J * dF) K~``: they decay with the retardation rates
  (``Prony.retardation``).

A least-squares fit on the columns ``[cos, sin, exp(-r_m t) ...]`` is then exact up to
the integrator's error, from ``t = 0`` on, with no wait for a steady state.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model.loads import Cosine, Load
from ..model.scene import Scene
from ..solve import solve

__all__ = ["transient_rates", "harmonic_fit", "complex_modulus", "ModulusResult",
           "measure_modulus", "cycle_energy", "loop_area", "last_cycle"]


def transient_rates(scene: Scene) -> np.ndarray:
    """Decay rates of the free transients of a linear scene under its control.

    Parameters
    ----------
    scene : Scene

    Returns
    -------
    ndarray
        ``1 / tau_n`` of the active arms (displacement control) or the positive
        retardation rates of the spectrum (force control).
    """
    taus, _ = scene.arms
    if scene.control == "displacement":
        return 1.0 / taus
    rates, _ = scene.spec.retardation()
    return rates[rates > 0]


def harmonic_fit(t: np.ndarray, y: np.ndarray, omega: float,
                 rates: np.ndarray) -> tuple[complex, np.ndarray, float]:
    """Fit ``y = Re[A exp(i omega t)] + sum_m c_m exp(-r_m t)`` by least squares.

    Parameters
    ----------
    t, y : ndarray
        Samples of the run.
    omega : float
        Driving angular frequency (rad/s).
    rates : ndarray
        Known transient decay rates ``r_m`` (1/s).

    Returns
    -------
    A : complex
        Complex amplitude, ``A = a - i b`` for ``y ~ a cos + b sin``.
    c : ndarray
        Transient coefficients.
    residual : float
        ``max |fit - y| / max |y|`` (a check that the model is the right one).
    """
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    cols = [np.cos(omega * t), np.sin(omega * t)] + [np.exp(-r * t) for r in np.asarray(rates)]
    A = np.column_stack(cols)
    # Unit-norm columns: the slow exponentials are nearly collinear over short windows;
    # the SVD solve then resolves what the data determine (the harmonic pair) exactly.
    norms = np.linalg.norm(A, axis=0)
    norms[norms == 0] = 1.0
    coef, *_ = np.linalg.lstsq(A / norms, y, rcond=None)
    coef = coef / norms
    fit = A @ coef
    residual = float(np.max(np.abs(fit - y)) / max(np.max(np.abs(y)), 1e-300))
    return complex(coef[0], -coef[1]), coef[2:], residual


@dataclass(frozen=True)
class ModulusResult:
    """Complex modulus extracted from one run.

    Attributes
    ----------
    omega : float
        Angular frequency (rad/s).
    storage, loss : float
        ``E'`` and ``E''`` of the response: reaction per unit prescribed displacement
        (displacement control) or force per node per unit mean displacement (force
        control).  For a network these are structural moduli.
    fit_residual : float
        Relative misfit of the harmonic-plus-transients model.
    steps : int
        Integrator steps of the run.
    wall_time : float
        Seconds spent in the solve.
    """

    omega: float
    storage: float
    loss: float
    fit_residual: float
    steps: int
    wall_time: float

    @property
    def tan_delta(self) -> float:
        return self.loss / self.storage


def complex_modulus(scene: Scene, t: np.ndarray, response: np.ndarray) -> tuple[complex, float]:
    """Complex modulus ``E*`` of a linear scene driven by :class:`~kelvinnet.Cosine`.

    Parameters
    ----------
    scene : Scene
        Its load must be a ``Cosine``; its strain should be ``"linear"`` (the fit is
        exact only for linear scenes).
    t, response : ndarray
        Output times and ``Solution.response``.

    Returns
    -------
    E : complex
        ``E' + i E''``.
    residual : float
        Relative misfit of the fit.
    """
    if not isinstance(scene.load, Cosine):
        raise ValueError(f"scene.load must be a Cosine to extract a modulus, got {scene.load!r}")
    omega, amp = scene.load.omega, scene.load.amplitude
    A, _, residual = harmonic_fit(t, response, omega, transient_rates(scene))
    if scene.control == "displacement":
        return A / amp, residual
    return amp / A, residual


def measure_modulus(scene: Scene, method: str = "ida", rtol: float = 1e-10,
                    samples_per_period: int = 100) -> ModulusResult:
    """Solve ``scene`` (a Cosine drive) and extract its complex modulus.

    Parameters
    ----------
    scene : Scene
        Linear scene with a :class:`~kelvinnet.Cosine` load; ``t_end`` sets the window
        (a few periods suffice: the transients are part of the fit).
    method : str
        Passed to :func:`kelvinnet.solve`.
    rtol : float
        Integrator tolerance.
    samples_per_period : int
        Output density of the fit.
    """
    if not isinstance(scene.load, Cosine):
        raise ValueError(f"scene.load must be a Cosine to extract a modulus, got {scene.load!r}")
    if samples_per_period < 8:
        raise ValueError(f"samples_per_period must be >= 8, got {samples_per_period!r}")
    periods = scene.t_end * scene.load.omega / (2 * np.pi)
    n = int(np.ceil(periods * samples_per_period)) + 1
    t = np.linspace(0.0, scene.t_end, max(n, 64))
    sol = solve(scene, method=method, rtol=rtol, t_eval=t)
    E, residual = complex_modulus(scene, sol.t, sol.response)
    return ModulusResult(float(scene.load.omega), E.real, E.imag, residual,
                         sol.stats.steps, sol.stats.wall_time)


def last_cycle(t: np.ndarray, period: float, cycle: int | None = None) -> np.ndarray:
    """Indices of the outputs in cycle ``cycle`` (default: the last complete one),
    both ends included.  The output times must fall on the cycle boundaries."""
    t = np.asarray(t, dtype=float)
    n_cycles = int(np.floor(t[-1] / period * (1 + 1e-12)))
    if n_cycles < 1:
        raise ValueError(f"the run ({t[-1]:g} s) holds no complete cycle of {period:g} s")
    k = n_cycles - 1 if cycle is None else int(cycle)
    if not 0 <= k < n_cycles:
        raise ValueError(f"cycle must lie in 0..{n_cycles - 1}, got {cycle!r}")
    t0, t1 = k * period, (k + 1) * period
    tol = 1e-9 * period
    idx = np.flatnonzero((t >= t0 - tol) & (t <= t1 + tol))
    if abs(t[idx[0]] - t0) > tol or abs(t[idx[-1]] - t1) > tol:
        raise ValueError("output times must include the cycle boundaries")
    return idx


def cycle_energy(t: np.ndarray, u: np.ndarray, load: Load) -> float:
    """Work ``int F du`` done by ``load`` over the run ``[t[0], t[-1]]`` (one cycle).

    Uses ``int F du = [F u] - int u F' dt`` with the load's exact rate ``F'``, piece
    by piece (every kink inside the window must be an output time).  For a smooth
    periodic load on uniform samples the trapezoidal rule is spectrally accurate;
    the pieces of a triangle get composite Simpson (even interval counts) instead.

    Parameters
    ----------
    t, u : ndarray
        Output times spanning one cycle, and the work-conjugate displacement
        (for a network loaded with the same force on ``n`` nodes: ``n`` times the
        mean loaded-node displacement).
    load : Load
        The force history.

    Returns
    -------
    float
        The work done on the body (the energy dissipated, for a closed loop).
    """
    t = np.asarray(t, dtype=float)
    u = np.asarray(u, dtype=float)
    if t.shape != u.shape or t.ndim != 1 or t.size < 3:
        raise ValueError("t and u must be one-dimensional of equal length >= 3")
    span = t[-1] - t[0]
    integral = 0.0
    for piece in load.pieces(t[-1] + span):
        lo, hi = max(piece.start, t[0]), min(piece.stop, t[-1])
        if hi <= lo:
            continue
        i0 = int(np.argmin(np.abs(t - lo)))
        i1 = int(np.argmin(np.abs(t - hi)))
        if abs(t[i0] - lo) > 1e-9 * span or abs(t[i1] - hi) > 1e-9 * span:
            raise ValueError(f"load breakpoint at t={lo if abs(t[i0] - lo) > 1e-9 * span else hi:g} "
                             "is not an output time")
        seg = slice(i0, i1 + 1)
        # Each piece's own formula, also at its end point (the rate jumps there).
        integral += _simpson_or_trapezoid(t[seg], u[seg] * piece.rate(t[seg]))
    F0, F1 = load(np.array([t[0], t[-1]]))
    return float(F1 * u[-1] - F0 * u[0] - integral)


def _simpson_or_trapezoid(t: np.ndarray, g: np.ndarray) -> float:
    n = t.size - 1
    h = np.diff(t)
    if n >= 2 and n % 2 == 0 and np.allclose(h, h[0], rtol=1e-9, atol=0):
        return float(h[0] / 3 * (g[0] + g[-1] + 4 * g[1:-1:2].sum() + 2 * g[2:-1:2].sum()))
    return float(np.sum(h * (g[1:] + g[:-1]) / 2))


def loop_area(u: np.ndarray, force: np.ndarray) -> float:
    """Area enclosed by the closed polygon ``(u_i, F_i)`` (shoelace), positive for a
    loop run clockwise in the (u, F) plane, i.e. when the body dissipates."""
    u = np.asarray(u, dtype=float)
    f = np.asarray(force, dtype=float)
    return float(0.5 * np.sum(f * np.roll(u, -1) - np.roll(f, -1) * u))
