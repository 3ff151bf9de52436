"""Measured viscoelastic data as users have it: a DMA master curve ``E'(f), E''(f)``
or a relaxation curve ``G(t)``, read from CSV.

Accepted layout: one header row of column names, optionally followed by one row of
units (pyvisco's layout: ``f, E_stor, E_loss`` over ``Hz, MPa, MPa``).  Column names
(case-sensitive, pyvisco's conventions and plain words):

- frequency: ``f`` (Hz) or ``omega`` (rad/s); storage: ``E_stor``, ``G_stor`` or
  ``storage``; loss: ``E_loss``, ``G_loss`` or ``loss``;
- time: ``t``; relaxation: ``E_relax``, ``G_relax`` or ``relaxation``.

Rows are sorted by frequency or time; every value must be a finite number.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from .checks import read_csv_rows
from .prony_fit import FitError, check_measurements

__all__ = ["MasterCurve", "example_path"]

_STORAGE = ("E_stor", "G_stor", "storage")
_LOSS = ("E_loss", "G_loss", "loss")
_RELAX = ("E_relax", "G_relax", "relaxation")


def example_path(name: str) -> Path:
    """Path of a data file shipped with kelvinnet (``kelvinnet/data/``; see its README)."""
    path = Path(str(resources.files("kelvinnet") / "data" / name))
    if not path.is_file():
        shipped = sorted(p.name for p in path.parent.glob("*.csv"))
        raise ValueError(f"no shipped data file {name!r}; there are {shipped}")
    return path


@dataclass(frozen=True, eq=False)
class MasterCurve:
    """Measured moduli: frequency data (``omega``, ``storage``, ``loss``) or time data
    (``t``, ``relaxation``).

    Attributes
    ----------
    omega, storage, loss : ndarray or None
        Angular frequency (rad/s) and the moduli.
    t, relaxation : ndarray or None
        Times and the relaxation modulus.
    modulus_unit, time_unit : str
        As stated in the file's units row (empty when it has none).
    source : str
        The file read.
    """

    omega: np.ndarray | None = None
    storage: np.ndarray | None = None
    loss: np.ndarray | None = None
    t: np.ndarray | None = None
    relaxation: np.ndarray | None = None
    modulus_unit: str = ""
    time_unit: str = ""
    source: str = ""

    def __post_init__(self) -> None:
        kind, arrays = check_measurements(self.t, self.relaxation, self.omega, self.storage,
                                          self.loss, self.source or None)
        names = ("t", "relaxation") if kind == "time" else ("omega", "storage", "loss")
        order = np.argsort(arrays[0])
        for n, a in zip(names, arrays):
            a = a[order]
            a.setflags(write=False)
            object.__setattr__(self, n, a)

    @property
    def kind(self) -> str:
        """``"frequency"`` or ``"time"``."""
        return "time" if self.t is not None else "frequency"

    def data(self) -> dict[str, np.ndarray]:
        """The keyword arguments of :meth:`Prony.fit` and :meth:`Prony.fit_error`."""
        if self.kind == "time":
            return {"t": self.t, "relaxation": self.relaxation}
        return {"omega": self.omega, "storage": self.storage, "loss": self.loss}

    def fit(self, **options):
        """:meth:`kelvinnet.Prony.fit` on this curve (``options``: ``per_decade``,
        ``n_terms``, ``taus``, ``tolerance``); errors name the file."""
        from .spectrum import Prony
        return Prony.fit(**self.data(), source=self.source or None, **options)

    def error_of(self, spec) -> FitError:
        """The relative error of ``spec`` on this curve, point by point."""
        return spec.fit_error(**self.data(), source=self.source or None)

    @classmethod
    def read_csv(cls, path) -> "MasterCurve":
        """Read a master curve or relaxation curve (layout in the module docstring).

        Raises
        ------
        ValueError
            Naming the file: missing columns, a non-number (with its line), a
            non-positive frequency or modulus, a negative time.
        """
        label, rows = read_csv_rows(path, "measured data file")
        if len(rows) < 2:
            raise ValueError(f"measured data file {label} has no data rows")
        header = [h.strip() for h in rows[0]]
        units = [""] * len(header)
        first = 1
        try:
            float(rows[1][0])
        except (ValueError, IndexError):
            units, first = [u.strip() for u in rows[1]] + [""] * len(header), 2

        def column(names) -> tuple[str, np.ndarray, str] | None:
            name = next((n for n in names if n in header), None)
            if name is None:
                return None
            j = header.index(name)
            values = []
            for line, r in enumerate(rows[first:], start=first + 1):
                try:
                    values.append(float(r[j]))
                except (ValueError, IndexError):
                    cell = r[j] if j < len(r) else ""
                    raise ValueError(f"measured data file {label}, line {line}, column "
                                     f"{name!r}: {cell!r} is not a number") from None
            return name, np.array(values), units[j]

        storage, loss, relax = column(_STORAGE), column(_LOSS), column(_RELAX)
        freq = column(("f",)) or column(("omega",))
        time = column(("t",))
        if freq and storage and loss:
            name, x, unit = freq
            if name == "f" and unit not in ("", "Hz"):
                raise ValueError(f"measured data file {label}: column 'f' must be in Hz, "
                                 f"the units row says {unit!r}")
            omega = 2 * np.pi * x if name == "f" else x
            return cls(omega=omega, storage=storage[1], loss=loss[1],
                       modulus_unit=storage[2], source=str(path))
        if time and relax:
            return cls(t=time[1], relaxation=relax[1], modulus_unit=relax[2],
                       time_unit=time[2], source=str(path))
        raise ValueError(f"measured data file {label}: need columns f (or omega) with "
                         f"{'/'.join(_STORAGE)} and {'/'.join(_LOSS)}, or t with "
                         f"{'/'.join(_RELAX)}; it has {header}")
