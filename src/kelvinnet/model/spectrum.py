"""Prony relaxation spectra of modified Kelvin devices, with exact 1-D functions.

A modified Kelvin device is one spring ``K0`` in parallel with ``N`` Maxwell arms
(``Kn``, ``tau_n``).  Normalised by the instantaneous modulus ``K~ = K0 + sum Kn``:

    G(t) = K~ [gamma0 + sum_n gamma_n exp(-t / tau_n)],   gamma0 + sum gamma_n = 1.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .checks import MIN_TIME, check_finite, check_finite_array, check_positive

__all__ = ["Prony"]

_SUM_TOL = 1e-12


@dataclass(frozen=True, eq=False)
class Prony:
    """A Prony-series relaxation spectrum (one spring and N Maxwell arms).

    Parameters
    ----------
    taus : array_like of float
        Relaxation times ``tau_n > 0``, distinct.  May be empty (a purely elastic
        spring, ``gamma0 = 1``).
    gamma0 : float, default 0.25
        Relative equilibrium modulus ``K0 / K~`` in ``[0, 1]``.
    gammas : array_like of float, optional
        Relative arm moduli ``Kn / K~ >= 0``; ``gamma0 + sum(gammas)`` must be 1.
        ``None`` splits ``1 - gamma0`` equally over the arms.
    modulus : float, default 1.0
        Instantaneous modulus ``K~ = W''(0)``.
    """

    taus: np.ndarray
    gamma0: float = 0.25
    gammas: np.ndarray | None = None
    modulus: float = 1.0

    def __post_init__(self) -> None:
        taus = check_finite_array("taus", self.taus)
        if taus.ndim != 1:
            raise ValueError(f"taus must be one-dimensional, got shape {taus.shape}")
        if np.any(taus <= 0):
            raise ValueError(f"taus must be positive, got {taus.tolist()}")
        if np.any(taus < MIN_TIME):
            raise ValueError(f"taus must be at least {MIN_TIME:g} (the smallest resolvable "
                             f"time), got {taus.min()!r}; rescale the time unit")
        if np.any(np.diff(np.sort(taus)) == 0.0):
            raise ValueError(f"taus must be distinct, got duplicates in {taus.tolist()}")
        gamma0 = check_finite("gamma0", self.gamma0)
        if not 0.0 <= gamma0 <= 1.0:
            raise ValueError(f"gamma0 must lie in [0, 1], got {self.gamma0!r}")
        if self.gammas is None:
            gammas = np.full(taus.size, (1.0 - gamma0) / taus.size) if taus.size else np.zeros(0)
        else:
            gammas = check_finite_array("gammas", self.gammas)
            if gammas.shape != taus.shape:
                raise ValueError(
                    f"gammas must have one entry per tau ({taus.size}), got shape {gammas.shape}"
                )
            if np.any(gammas < 0):
                raise ValueError(f"gammas must be non-negative, got {gammas.tolist()}")
        total = gamma0 + gammas.sum()
        if abs(total - 1.0) > _SUM_TOL:
            raise ValueError(f"gamma0 + sum(gammas) must equal 1, got {total!r}")
        check_positive("modulus", self.modulus)
        # Sorted by tau so that every consumer sees one canonical order.
        order = np.argsort(taus)
        taus, gammas = taus[order], gammas[order]
        taus.setflags(write=False)
        gammas.setflags(write=False)
        object.__setattr__(self, "taus", taus)
        object.__setattr__(self, "gammas", gammas)
        object.__setattr__(self, "gamma0", gamma0)
        object.__setattr__(self, "modulus", float(self.modulus))

    # -- constructors -------------------------------------------------------------
    @classmethod
    def paper(cls, reading: str = "3^n") -> "Prony":
        """The paper's spectrum: N = 6, gamma0 = 0.25, equal split, K~ = 1.

        Parameters
        ----------
        reading : {"3^n", "3n"}
            The extracted text reads ``tau_n = 3n``; the log-spaced ``3**n``
            (3 ... 729 s) is what gives the flat loss modulus the paper shows and is
            the default.  ``"3n"`` gives 3, 6, ..., 18 s.
        """
        n = np.arange(1, 7, dtype=float)
        if reading == "3^n":
            taus = 3.0**n
        elif reading == "3n":
            taus = 3.0 * n
        else:
            raise ValueError(f"reading must be '3^n' or '3n', got {reading!r}")
        return cls(taus, gamma0=0.25)

    @classmethod
    def fit(cls, *, t=None, relaxation=None, omega=None, storage=None, loss=None,
            taus=None, n_terms: int | None = None, per_decade: float | None = None,
            tolerance: float | None = None, relative_to: str = "complex",
            source: str | None = None) -> "Prony":
        """Fit a spectrum to measured data: ``G(t)``, or ``E'(w)`` and ``E''(w)``.

        The relaxation times are log-spaced over the data's range (``1/w_max ... 1/w_min``
        or ``t_min ... t_max``); the long-time modulus and arm moduli are the
        non-negative least-squares solution (NNLS) of the relative residuals
        ``(E'_fit - E'_data)/|E*_data|``, ``(E''_fit - E''_data)/|E*_data|`` (or
        ``(G_fit - G_data)/G_data``).  Arms whose weight comes out below 1e-12 (round-off of NNLS) are dropped.

        Parameters
        ----------
        t, relaxation : array_like, optional
            Times (``>= 0``) and the relaxation modulus (``> 0``) at them.
        omega, storage, loss : array_like, optional
            Angular frequencies (rad/s, ``> 0``; ``2 pi f`` for ``f`` in Hz) and the
            storage and loss moduli (``> 0``) at them.
        taus : array_like, optional
            The relaxation times to use instead of the grid.
        n_terms : int, optional
            Number of log-spaced relaxation times over the data's range.
        per_decade : float, optional
            Relaxation times per decade of the data's range (default 2).
        tolerance : float, optional
            Raise ``ValueError`` unless every data point is fitted to this relative
            error (``|E*_fit - E*_data|/|E*_data|`` or ``|G_fit - G_data|/G_data``); use
            :meth:`fit_error` to see the errors without raising.
        relative_to : {"complex", "each"}
            Frequency data: residuals relative to ``|E*|`` (default; a small ``E''``
            weighs little) or each modulus relative to itself (``E''`` fitted as
            closely as ``E'``).
        source : str, optional
            Where the data came from (a file name), for messages.

        Returns
        -------
        Prony
            ``modulus`` is the fitted instantaneous modulus ``E_inf + sum E_i``,
            ``gamma0 = E_inf / modulus``.
        """
        from .prony_fit import fit_spectrum
        return fit_spectrum(cls, t=t, relaxation=relaxation, omega=omega, storage=storage,
                            loss=loss, taus=taus, n_terms=n_terms, per_decade=per_decade,
                            tolerance=tolerance, relative_to=relative_to, source=source)

    def fit_error(self, *, t=None, relaxation=None, omega=None, storage=None, loss=None,
                  source: str | None = None):
        """Relative error of this spectrum against measured data, point by point.

        Returns a :class:`~kelvinnet.model.prony_fit.FitError` (``relative``, ``max``,
        ``rms``, ``at``); the data as in :meth:`fit`.
        """
        from .prony_fit import fit_error
        return fit_error(self, t, relaxation, omega, storage, loss, source)

    @classmethod
    def read_csv(cls, path, modulus: float | None = None) -> "Prony":
        """Read a Prony table: kelvinnet's own (``tau_i, weight_i, modulus_i``, the
        long-time term as the row ``tau_i = inf``) or pyvisco's Prony output as it is
        (``i, tau_i, alpha_i, E_0, E_i``, units row included).  See docs/data.md.

        Parameters
        ----------
        path : str or Path
        modulus : float, optional
            The instantaneous modulus, needed when the table has relative weights only.

        Raises
        ------
        ValueError
            Naming the file (and line): missing columns, a negative weight, weights
            summing above 1, a non-positive relaxation time.
        """
        from .prony_table import read_prony_csv
        return read_prony_csv(cls, path, modulus)

    def to_csv(self, path) -> Path:
        """Write the spectrum as a Prony table (``tau_i, weight_i, modulus_i``; first
        row ``inf, gamma0, K~ gamma0``); returns the path.  ``weight_i`` is pyvisco's
        ``alpha_i`` and Abaqus' ``g_i``."""
        from .prony_table import write_prony_csv
        return write_prony_csv(self, path)

    # -- properties ----------------------------------------------------------------
    @property
    def n_arms(self) -> int:
        """Number of Maxwell arms ``N`` (internal variables per link)."""
        return int(self.taus.size)

    @property
    def equilibrium_modulus(self) -> float:
        """``G(inf) = K~ gamma0``."""
        return self.modulus * self.gamma0

    # -- exact 1-D functions -------------------------------------------------------
    def relaxation(self, t: np.ndarray | float) -> np.ndarray:
        """Relaxation modulus ``G(t)`` (stress per unit strain step)."""
        t = np.asarray(t, dtype=float)
        arms = np.exp(-t[..., None] / self.taus) @ self.gammas
        return self.modulus * (self.gamma0 + arms)

    def storage(self, w: np.ndarray | float) -> np.ndarray:
        """Storage modulus ``E'(w) = K0 + sum Kn w^2 tau^2 / (1 + w^2 tau^2)``."""
        wt = np.asarray(w, dtype=float)[..., None] * self.taus
        return self.modulus * (self.gamma0 + (wt**2 / (1.0 + wt**2)) @ self.gammas)

    def loss(self, w: np.ndarray | float) -> np.ndarray:
        """Loss modulus ``E''(w) = sum Kn w tau / (1 + w^2 tau^2)``."""
        wt = np.asarray(w, dtype=float)[..., None] * self.taus
        return self.modulus * ((wt / (1.0 + wt**2)) @ self.gammas)

    def retardation(self) -> tuple[np.ndarray, np.ndarray]:
        """Retardation rates and creep modes: ``J(t) = (1 + sum c_m (1 - exp(-r_m t))) / K~``.

        Under unit stress the internal variables obey ``Q' = A Q + gamma / tau`` with
        ``A = diag(1/tau) (gamma 1^T - I)``.  ``A`` is similar to the symmetric
        ``s s^T - diag(1/tau)`` with ``s = sqrt(gamma / tau)``, so its spectrum is real
        and ``eigh`` resolves it stably even over many decades of ``tau``.

        Returns
        -------
        rates : ndarray
            ``r_m = -lambda_m >= 0`` (the inverse retardation times).
        weights : ndarray
            ``c_m`` such that ``K~ J(t) = 1 + sum_m c_m (1 - exp(-r_m t))`` for
            ``r_m > 0``; a zero rate (``gamma0 = 0``) contributes ``c_m t`` instead.
        """
        active = self.gammas > 0
        tau, gam = self.taus[active], self.gammas[active]
        if tau.size == 0:
            return np.zeros(0), np.zeros(0)
        s = np.sqrt(gam / tau)
        lam, V = np.linalg.eigh(np.outer(s, s) - np.diag(1.0 / tau))
        # Q = S z with S = diag(s); z' = Sym z + s, and sum Q = s^T z.
        proj = V.T @ s  # s in the eigenbasis
        rates = -lam
        with np.errstate(divide="ignore", invalid="ignore"):
            weights = np.where(rates > 0, proj**2 / rates, proj**2)
        return rates, weights

    def creep_compliance(self, t: np.ndarray | float) -> np.ndarray:
        """Creep compliance ``J(t)``: strain under a unit stress step at ``t = 0``."""
        t = np.asarray(t, dtype=float)
        rates, weights = self.retardation()
        rt = t[..., None] * rates
        growth = np.where(rates > 0, -np.expm1(-rt), t[..., None])
        return (1.0 + growth @ weights) / self.modulus

    def __repr__(self) -> str:
        return (
            f"Prony(taus={self.taus.tolist()}, gamma0={self.gamma0}, "
            f"gammas={self.gammas.tolist()}, modulus={self.modulus})"
        )
