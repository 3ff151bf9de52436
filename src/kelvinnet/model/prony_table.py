"""Prony tables as files: what :meth:`Prony.to_csv` writes and :meth:`Prony.read_csv` reads.

kelvinnet writes one header row and one row per term::

    tau_i,weight_i,modulus_i
    inf,0.25,25          <- the long-time term: tau = inf, gamma0, K~ gamma0
    3,0.125,12.5         <- an arm: tau_n, gamma_n, K~ gamma_n

``weight_i`` is the weight relative to the instantaneous modulus ``K~`` (the sum of
``modulus_i``): pyvisco's ``alpha_i``, Abaqus' ``g_i`` (``*VISCOELASTIC, TIME=PRONY``
data lines ``g_i, k_i, tau_i``), ANSYS' ``a_i``.  ``modulus_i`` is pyvisco's ``E_i``.

The reader also takes pyvisco's Prony output as it is (columns ``i, tau_i, alpha_i,
E_0, E_i`` or the ``G_`` names, with or without the second header row of units), and any
table with ``tau_i`` and one of ``weight_i``/``alpha_i``/``g_i`` or
``modulus_i``/``E_i``/``G_i``; the instantaneous modulus then comes from a ``modulus_i``
column, an ``E_0``/``G_0`` column, or the ``modulus=`` argument.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from .checks import read_csv_rows

__all__ = ["read_prony_csv", "write_prony_csv", "PRONY_COLUMNS"]

#: column -> (meaning, unit) of the table kelvinnet writes
PRONY_COLUMNS = {
    "tau_i": ("relaxation time of term i (inf: the long-time spring)", "[time]"),
    "weight_i": ("weight of term i relative to the instantaneous modulus (gamma_i)", "1"),
    "modulus_i": ("modulus of term i (K~ gamma_i)", "[modulus]"),
}
_WEIGHT = ("weight_i", "alpha_i", "g_i")
_MODULUS = ("modulus_i", "E_i", "G_i")
_INSTANT = ("E_0", "G_0")
_LONG = ("E_inf", "G_inf")


def write_prony_csv(spec, path) -> Path:
    """Write ``spec`` as the kelvinnet Prony table (see the module docstring)."""
    from ..export import atomic_write  # the package's one all-or-nothing writer

    path = Path(path)
    rows = [("inf", repr(spec.gamma0), repr(spec.modulus * spec.gamma0))]
    rows += [(repr(float(t)), repr(float(g)), repr(float(spec.modulus * g)))
             for t, g in zip(spec.taus, spec.gammas)]

    def write(tmp: Path) -> None:
        with open(tmp, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(PRONY_COLUMNS)
            w.writerows(rows)

    atomic_write([(path, write)])
    return path


def _number(text: str, column: str, line: int, label: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f"Prony table {label}, line {line}, column {column!r}: {text!r} is "
                         "not a number") from None
    if np.isnan(value) or (np.isinf(value) and column != "tau_i"):
        raise ValueError(f"Prony table {label}, line {line}, column {column!r}: {text!r} is "
                         "not finite")
    return value


def read_prony_csv(cls, path, modulus: float | None = None):
    """See :meth:`kelvinnet.Prony.read_csv`."""
    label, rows = read_csv_rows(path, "Prony table")
    if not rows:
        raise ValueError(f"Prony table {label} is empty")
    header = [h.strip() for h in rows[0]]
    first = 1
    # pyvisco writes a second header row of units ("s", "-", "MPa").
    if len(rows) > 1 and "tau_i" in header:
        try:
            float(rows[1][header.index("tau_i")])
        except (ValueError, IndexError):
            first = 2
    if "tau_i" not in header:
        raise ValueError(f"Prony table {label} has no tau_i column (columns: {header})")
    weight = next((c for c in _WEIGHT if c in header), None)
    mod = next((c for c in _MODULUS if c in header), None)
    if weight is None and mod is None:
        raise ValueError(f"Prony table {label} needs a weight column ({', '.join(_WEIGHT)}) or "
                         f"a modulus column ({', '.join(_MODULUS)}); it has {header}")
    wanted = [c for c in ("tau_i", weight, mod) + _INSTANT + _LONG if c and c in header]
    cols: dict[str, list[float]] = {c: [] for c in wanted}
    for line, r in enumerate(rows[first:], start=first + 1):
        if len(r) != len(header):
            raise ValueError(f"Prony table {label}, line {line}: {len(r)} fields, the header "
                             f"has {len(header)}")
        for c in wanted:
            cols[c].append(_number(r[header.index(c)].strip(), c, line, label))
    data = {c: np.array(v) for c, v in cols.items()}
    tau = data["tau_i"]
    if tau.size == 0:
        raise ValueError(f"Prony table {label} has no rows")
    for c in (weight, mod):
        if c is not None and np.any(data[c] < 0):
            i = int(np.flatnonzero(data[c] < 0)[0])
            raise ValueError(f"Prony table {label}, line {i + first + 1}: {c} = {float(data[c][i])!r} "
                             "is negative; Prony weights must be >= 0")
    if np.any(tau <= 0):
        i = int(np.flatnonzero(tau <= 0)[0])
        raise ValueError(f"Prony table {label}, line {i + first + 1}: tau_i = {float(tau[i])!r} must "
                         "be positive")
    long = np.isinf(tau)
    if long.sum() > 1:
        raise ValueError(f"Prony table {label} has {long.sum()} long-time rows (tau_i = inf)")
    instant = next((data[c] for c in _INSTANT if c in data), None)
    if mod is not None:
        K = data[mod].sum()
        if long.sum() == 0 and any(c in data for c in _LONG):
            K += next(data[c] for c in _LONG if c in data)[0]
        if instant is not None and long.sum() == 0 and not any(c in data for c in _LONG):
            K = instant[0]  # pyvisco: E_0 is given, E_inf = E_0 - sum E_i
        gammas = data[mod][~long] / K
    else:
        if instant is not None:
            K = instant[0]
        elif modulus is not None:
            K = modulus
        else:
            raise ValueError(f"Prony table {label} has relative weights only: give modulus= "
                             "(the instantaneous modulus)")
        gammas = data[weight][~long]
    if not np.isfinite(K) or K <= 0:
        raise ValueError(f"Prony table {label}: the instantaneous modulus {K!r} must be positive")
    if modulus is not None and not np.isclose(modulus, K, rtol=1e-12):
        raise ValueError(f"Prony table {label} gives the instantaneous modulus {K!r}, "
                         f"modulus={modulus!r} disagrees")
    total = gammas.sum()
    if total > 1 + 1e-9:
        raise ValueError(f"Prony table {label}: the arm weights sum to {total!r} > 1")
    if total > 1.0:  # at most 1e-9 over: the table's rounding, not a second spring
        gammas, total = gammas / total, 1.0
    gamma0 = 1.0 - total
    if long.any():
        stated = (data[weight][long][0] if weight else data[mod][long][0] / K)
        if not np.isclose(stated, gamma0, rtol=1e-9, atol=1e-12):
            raise ValueError(f"Prony table {label}: the long-time weight {stated!r} and the "
                             f"arm weights (sum {total!r}) do not add up to 1")
    try:
        return cls(tau[~long], gamma0=max(gamma0, 0.0), gammas=gammas, modulus=K)
    except ValueError as exc:
        raise ValueError(f"Prony table {label}: {exc}") from None
