"""Elastic laws: a stored energy ``W(e)`` per link, given as a sympy expression.

The law is written in the symbols ``e`` (link strain) and ``K`` (the spectrum's
instantaneous modulus ``K~``), so one law serves every spectrum; the elastic stress
``sigma_e = W'(e)`` and its tangent are derived symbolically, never by hand.
QLV requires ``W''(0) = K~`` so that the small-strain limit is the linear device.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import TYPE_CHECKING

from .checks import check_positive

if TYPE_CHECKING:
    import sympy as sp

__all__ = ["ElasticLaw", "Quadratic", "Fung", "Energy", "elastic_law", "E", "K"]

_SYMBOLS: dict = {}


def _sympy():
    """sympy, imported on first use: ``import kelvinnet`` does not pay for it."""
    import sympy

    return sympy


def symbols():
    """``(E, K)``: the package's strain symbol ``e`` (real) and modulus symbol ``K``."""
    if not _SYMBOLS:
        sp = _sympy()
        _SYMBOLS["E"] = sp.Symbol("e", real=True)
        _SYMBOLS["K"] = sp.Symbol("K", positive=True)
    return _SYMBOLS["E"], _SYMBOLS["K"]


def __getattr__(name: str):
    # ``elastic.E`` and ``elastic.K`` are built on first access (module __getattr__).
    if name in ("E", "K"):
        return dict(zip(("E", "K"), symbols()))[name]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


@dataclass(frozen=True, eq=False)
class ElasticLaw:
    """A stored energy ``W(e; K)``.

    Parameters
    ----------
    energy : sympy.Expr
        ``W`` in the symbols ``kelvinnet.model.elastic.E`` (``e``) and optionally
        ``kelvinnet.model.elastic.K`` (``K``); no other free symbols.
    name : str
        Label used in summaries and file names.
    """

    energy: sp.Expr
    name: str = "user"

    def __post_init__(self) -> None:
        sp = _sympy()
        E, K = symbols()
        if not isinstance(self.energy, sp.Expr):
            raise ValueError(f"energy must be a sympy expression in e, got {self.energy!r}")
        # Symbols are matched by name, whatever their assumptions: a user's
        # ``sympy.Symbol("e")`` is the package's (real) ``e``.
        ours = {"e": E, "K": K}
        free = self.energy.free_symbols
        extra = sorted(str(s) for s in free if not (isinstance(s, sp.Symbol) and s.name in ours))
        if extra:
            raise ValueError(
                f"energy may only use symbols named e (the link strain) and K (the "
                f"modulus), found {extra}"
            )
        energy = self.energy.xreplace({s: ours[s.name] for s in free if s.name in ours})
        if E not in energy.free_symbols:
            raise ValueError("energy must depend on the strain symbol e")
        object.__setattr__(self, "energy", energy)
        _check_printable(energy, self.name)

    @property
    def key(self) -> str:
        """A text naming the energy exactly (two laws with the same key have the same
        ``W``): the key of what is derived from it and kept on disk
        (:func:`kelvinnet.cache.derived`)."""
        key = self.__dict__.get("_key")
        if key is None:
            key = "W:" + _sympy().srepr(self.energy)
            object.__setattr__(self, "_key", key)
        return key

    def __eq__(self, other) -> bool:
        if not isinstance(other, ElasticLaw):
            return NotImplemented
        return self.name == other.name and self.key == other.key

    def __hash__(self) -> int:
        return hash((self.name, self.key))

    def check_modulus(self, modulus: float) -> None:
        """:class:`ValueError` unless ``W'(0) = 0`` and ``W''(0) = modulus``
        (:meth:`for_modulus`, which also returns ``W``)."""
        self.for_modulus(modulus)

    def stress(self) -> sp.Expr:
        """``sigma_e(e) = dW/de``."""
        sp = _sympy()
        return sp.diff(self.energy, symbols()[0])

    def for_modulus(self, modulus: float) -> sp.Expr:
        """``W`` with ``K`` replaced by ``modulus``, checked against ``W''(0) = K~``."""
        sp = _sympy()
        E, K = symbols()
        W = self.energy.subs(K, modulus)
        stiffness0 = sp.diff(W, E, 2).subs(E, 0)
        try:
            stiffness0 = float(stiffness0)
        except TypeError:
            raise ValueError(f"energy {self.name}: W''(0) is not a number ({stiffness0})") from None
        slope0 = float(sp.diff(W, E).subs(E, 0))
        if abs(slope0) > 1e-12 * modulus:
            raise ValueError(f"energy {self.name}: stress at zero strain must vanish, got {slope0}")
        if abs(stiffness0 - modulus) > 1e-10 * modulus:
            raise ValueError(
                f"energy {self.name}: W''(0) = {stiffness0} must equal the spectrum's "
                f"modulus {modulus} (quasi-linear viscoelasticity)"
            )
        return W


def _unprintable(expr: sp.Expr) -> list[str]:
    """Names of the functions in ``expr`` that the code printers cannot print (the
    kernels are printed as numpy and as plain ``math`` code)."""
    from sympy.printing.numpy import NumPyPrinter
    from sympy.printing.pycode import PythonCodePrinter

    sp = _sympy()

    bad = set()
    for part in expr.atoms(sp.Function, sp.Derivative, sp.Subs):
        for printer in (NumPyPrinter(), PythonCodePrinter()):
            try:
                printer.doprint(part)
            except Exception:  # sympy's PrintMethodNotImplementedError and kin
                bad.add(type(part).__name__ if not isinstance(part, sp.Derivative)
                        else f"Derivative of {part.expr}")
                break
    return sorted(bad)


@lru_cache(maxsize=256)
def _check_printable(W: sp.Expr, name: str) -> None:
    """``W``, ``W'`` and ``W''`` (what the link kernels are printed from) must have
    numerical code: ``Abs`` or ``Heaviside`` differentiate into ``DiracDelta``, and an
    undefined function into an unevaluated ``Derivative``, which no printer can print."""
    sp = _sympy()
    E, _ = symbols()
    for order, label in ((0, "W"), (1, "W'"), (2, "W''")):
        bad = _unprintable(sp.diff(W, E, order) if order else W)
        if bad:
            used = sorted({type(f).__name__ for f in sp.preorder_traversal(W)
                           if isinstance(f, (sp.Function, sp.Min, sp.Max, sp.Piecewise))})
            raise ValueError(
                f"energy {name!r}: {label}(e) contains {', '.join(bad)}, which has no "
                f"numerical code (W uses {', '.join(used) or 'no functions'}); the energy "
                "must be twice differentiable in e with derivatives that print as numpy "
                "code (e.g. replace Abs(e) by sqrt(e**2 + c**2) or a Piecewise)")


def _builtin_energy(spec: tuple) -> sp.Expr:
    """``W`` of a built-in law: ``("quadratic",)`` or ``("fung", b)``."""
    sp = _sympy()
    E, K = symbols()
    if spec[0] == "quadratic":
        return K * E**2 / 2
    bs = sp.Float(spec[1])
    return K / bs**2 * (sp.exp(bs * E) - 1 - bs * E)


class _BuiltinLaw(ElasticLaw):
    """A built-in law (:func:`Quadratic`, :func:`Fung`): its sympy energy is built on
    first use, so a scene whose derived code is on disk never imports sympy.  Its
    checks hold for every modulus (``W'(0) = 0`` and ``W''(0) = K`` by construction),
    and its key names it without sympy."""

    def __init__(self, spec: tuple, name: str) -> None:
        object.__setattr__(self, "name", name)
        object.__setattr__(self, "_spec", spec)
        object.__setattr__(self, "_key", ":".join(
            [spec[0], *(float(v).hex() for v in spec[1:])]))

    def __getattr__(self, attr: str):
        # Only ``energy`` is missing from a new instance: built once, on first access.
        if attr == "energy":
            W = _builtin_energy(self.__dict__["_spec"])
            object.__setattr__(self, "energy", W)
            return W
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {attr!r}")

    def check_modulus(self, modulus: float) -> None:
        return None


def Quadratic() -> ElasticLaw:
    """Linear elasticity, ``W = K e^2 / 2``."""
    return _BuiltinLaw(("quadratic",), name="quadratic")


def Fung(b: float = 10.0) -> ElasticLaw:
    """Fung's exponential stiffening, ``sigma_e = (K/b)(exp(b e) - 1)``, ``b > 0``."""
    b = check_positive("b", b)
    return _BuiltinLaw(("fung", b), name=f"fung(b={b:g})")


def Energy(W: sp.Expr, name: str = "user") -> ElasticLaw:
    """A user energy ``W(e)`` (sympy), optionally scaled by the symbol ``K``."""
    return ElasticLaw(W, name=name)


ENERGIES = {"quadratic": Quadratic, "fung": Fung}


def elastic_law(energy) -> ElasticLaw:
    """Resolve ``energy``: a registered name, an :class:`ElasticLaw`, or a sympy ``W(e)``."""
    if isinstance(energy, ElasticLaw):
        return energy
    if isinstance(energy, str):
        if energy not in ENERGIES:
            raise ValueError(f"unknown energy {energy!r}; choose one of {sorted(ENERGIES)}")
        return ENERGIES[energy]()
    if isinstance(energy, _sympy().Expr):
        return Energy(energy)
    raise ValueError(f"energy must be a name, an ElasticLaw or a sympy expression, got {energy!r}")
