"""Link strain measures as sympy expressions of the relative displacement.

For a link from node ``a`` to node ``b`` with reference vector ``D = X_b - X_a``
(length ``L``) and relative displacement ``d = u_b - u_a``:

- ``linear``  (small strain, the paper's "pre-set linear"): ``e = D.d / L^2``
- ``green``   (the paper's "pre-set quadratic"):           ``e = (|D + d|^2 - L^2) / (2 L^2)``
- ``stretch``:                                               ``e = |D + d| / L - 1``
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:  # sympy is imported where an expression is built, not with the package
    import sympy as sp

__all__ = ["STRAINS", "strain_expression", "link_symbols"]

STRAINS = ("linear", "green", "stretch")


def link_symbols(dim: int) -> tuple[tuple[sp.Symbol, ...], tuple[sp.Symbol, ...]]:
    """Symbols ``(d_0.., D_0..)`` for one link in ``dim`` dimensions."""
    import sympy as sp
    d = sp.symbols(f"d0:{dim}", real=True)
    D = sp.symbols(f"D0:{dim}", real=True)
    return d, D


def strain_expression(measure: str, dim: int) -> sp.Expr:
    """The strain ``e(d; D)`` of one link; ``L^2 = D.D``."""
    import sympy as sp
    d, D = link_symbols(dim)
    L2 = sum(Di**2 for Di in D)
    if measure == "linear":
        return sum(Di * di for Di, di in zip(D, d)) / L2
    # |D + d|^2 - L^2 written without the cancellation: at strains of 1e-4 the
    # difference of squares would lose four digits of e (and of every stress).
    excess2 = 2 * sum(Di * di for Di, di in zip(D, d)) + sum(di**2 for di in d)
    if measure == "green":
        return excess2 / (2 * L2)
    if measure == "stretch":
        # |x|/L - 1 = (|x|^2 - L^2) / (L (|x| + L)), same cancellation-free form; |x| is
        # the root of the expanded square so that sympy does not rewrite sqrt(x**2) as
        # Abs(x) in 1-D (whose derivatives carry sign() and DiracDelta terms).
        current = sp.sqrt(sp.expand(sum((Di + di) ** 2 for Di, di in zip(D, d))))
        L = sp.sqrt(L2)
        return excess2 / (L * (current + L))
    raise ValueError(f"unknown strain {measure!r}; choose one of {list(STRAINS)}")
