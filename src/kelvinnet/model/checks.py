"""Argument checks shared by the model classes: every message names the parameter.

A number is a real number: ``bool`` (an ``int`` to Python) and strings (which numpy
would convert) are refused, so that ``gamma0=True`` or ``Prony(["1", "2"])`` fail at
construction instead of being read as ``1.0`` or parsed.
"""

from __future__ import annotations

import csv
import numbers
from pathlib import Path

import numpy as np

#: Smallest positive time a model parameter may take (seconds, or the scene's unit).
#: The integrators square times (IDA's step-size selection and error norms) and the
#: square of a time below about 1e-154 underflows a double: IDA then refuses the run
#: with IDA_ILL_INPUT (measured: t_end, t_on or a tau of 1e-200 fail, 1e-160 runs).
MIN_TIME = 1e-150

#: Tolerances: a relative tolerance must be below 1 (``rtol >= 1`` asks for no digit)
#: and at least :data:`MIN_RTOL`: a double holds about 16 digits (unit round-off
#: 1.1e-16), and IDA's test ``uround * |y|_wrms <= 1`` fails below a few ulps.
MIN_RTOL = 1e-15


def _is_number(value) -> bool:
    return (isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_)))


def check_finite(name: str, value) -> float:
    """Return ``value`` as a float, or raise ``ValueError`` naming ``name``."""
    if not _is_number(value):
        raise ValueError(f"{name} must be a real number, got {value!r}")
    value = float(value)
    if not np.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return value


def check_positive(name: str, value) -> float:
    value = check_finite(name, value)
    if value <= 0:
        raise ValueError(f"{name} must be positive, got {value!r}")
    return value


def check_time(name: str, value, allow_zero: bool = False) -> float:
    """A time parameter: finite, ``>= 0`` (or ``> 0``), and zero or at least
    :data:`MIN_TIME`."""
    value = check_finite(name, value)
    if value < 0 or (value == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "positive"
        raise ValueError(f"{name} must be {bound}, got {value!r}")
    if 0 < value < MIN_TIME:
        raise ValueError(f"{name}={value!r} is below the smallest resolvable time "
                         f"{MIN_TIME:g} (its square underflows a double); rescale the "
                         "time unit")
    return value


def check_rtol(value) -> float:
    """A relative tolerance in ``[MIN_RTOL, 1)``."""
    value = check_positive("rtol", value)
    if value >= 1.0:
        raise ValueError(f"rtol must be below 1 (a relative tolerance of {value!r} asks "
                         "for no correct digit)")
    if value < MIN_RTOL:
        raise ValueError(f"rtol={value!r} is below {MIN_RTOL:g}: a double holds about 16 "
                         "significant digits, so no integrator can meet it")
    return value


def check_finite_array(name: str, value) -> np.ndarray:
    raw = np.asarray(value, dtype=object) if not isinstance(value, np.ndarray) else value
    if raw.dtype.kind in "bUSO" and raw.size:
        flat = raw.ravel().tolist() if raw.dtype.kind == "O" else None
        if flat is None or not all(_is_number(v) for v in flat):
            raise ValueError(f"{name} must be an array of real numbers, got {value!r}")
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be an array of real numbers: {exc}") from None
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    return arr


def check_choice(name: str, value, choices) -> str:
    if not isinstance(value, str) or value not in choices:
        raise ValueError(f"unknown {name} {value!r}; choose one of {sorted(choices)}")
    return value


def read_text(path, what: str) -> tuple[str, str]:
    """``(label, text)``: the quoted file name and the text of the file ``path`` (UTF-8,
    a byte-order mark dropped); a ``ValueError`` naming ``what`` and the file when it is
    missing or unreadable."""
    path = Path(path)
    label = repr(str(path))
    if not path.is_file():
        raise ValueError(f"{what} {label} does not exist")
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"{what} {label} cannot be read: {exc}") from None
    return label, text


def read_csv_rows(path, what: str) -> tuple[str, list[list[str]]]:
    """``(label, rows)``: the quoted file name and the non-blank rows of the CSV file
    ``path``; a ``ValueError`` naming ``what`` and the file when it is missing or
    unreadable."""
    label, text = read_text(path, what)
    return label, [r for r in csv.reader(text.splitlines()) if any(c.strip() for c in r)]
