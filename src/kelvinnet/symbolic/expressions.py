"""Per-link expressions derived once with sympy and emitted as vectorized numpy kernels.

For one link with relative displacement ``d = u_b - u_a`` (``dim`` components),
reference vector ``D`` and internal-variable sum ``S = sum_n Q_n``, the link's nodal
force on ``b`` (minus it on ``a``) is

    r(d, S) = (sigma_e(e(d)) - S) de/dd,

and everything a solver needs is a derivative of ``r`` or of ``sigma_e(e(d))``:

    dr/dd   (material + geometric stiffness),   dr/dS = -de/dd,   dsigma_e/dd.

These are the single source of truth; assembly only scatters them.  Kernels are
evaluated over all links at once (arrays of any common shape) and cached per
``(strain, energy, modulus, dim)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Callable

import numpy as np
import sympy as sp

from ..model.elastic import E, ElasticLaw
from ..model.strain import link_symbols, strain_expression

__all__ = ["LinkExpressions", "LinkKernels", "link_expressions", "link_kernels"]

S = sp.Symbol("S", real=True)  # sum of the link's internal variables


@dataclass(frozen=True)
class LinkExpressions:
    """The symbolic per-link quantities (see the module docstring)."""

    d: tuple[sp.Symbol, ...]
    D: tuple[sp.Symbol, ...]
    S: sp.Symbol
    strain: sp.Expr
    sigma: sp.Expr                 # sigma_e(e(d))
    force: tuple[sp.Expr, ...]     # r_i
    stiffness: tuple[sp.Expr, ...]  # dr_i/dd_j, row-major
    force_dS: tuple[sp.Expr, ...]  # dr_i/dS = -de/dd_i
    sigma_dd: tuple[sp.Expr, ...]  # dsigma_e/dd_j
    strain_dd: tuple[sp.Expr, ...]  # de/dd_j


def link_expressions(strain: str, W: sp.Expr, dim: int) -> LinkExpressions:
    """Derive the link expressions for a strain measure and an energy ``W(e)``."""
    d, D = link_symbols(dim)
    e = strain_expression(strain, dim)
    sigma_of_e = sp.diff(W, E)
    sigma = sigma_of_e.subs(E, e)
    grad = tuple(sp.diff(e, di) for di in d)
    force = tuple((sigma - S) * gi for gi in grad)
    stiffness = tuple(sp.diff(fi, dj) for fi in force for dj in d)
    force_dS = tuple(sp.diff(fi, S) for fi in force)
    sigma_dd = tuple(sp.diff(sigma, dj) for dj in d)
    return LinkExpressions(d, D, S, e, sigma, force, stiffness, force_dS, sigma_dd, grad)


def _kernel(args, exprs) -> Callable:
    """A vectorized kernel returning a list of arrays broadcast to the inputs' shape."""
    f = sp.lambdify(args, list(exprs), modules="numpy", cse=True)

    def kernel(*values):
        shape = np.broadcast(*values).shape
        # Constant entries (e.g. 0 or D/L^2) come back as scalars or smaller arrays.
        return [v if np.shape(v) == shape else np.broadcast_to(v, shape) for v in f(*values)]

    return kernel


@dataclass(frozen=True)
class LinkKernels:
    """Vectorized kernels; every call takes ``(*d, *D, S)`` arrays of one shape.

    ``residual`` returns ``[sigma, r_0, ..]``; ``jacobian`` returns
    ``[dr/dd (row-major) .., dr/dS .., dsigma/dd ..]``; ``strain`` returns ``[e]``;
    ``stress`` returns ``[sigma]`` alone (the internal-variable rates need no nodal
    forces).  The output fields are a compiled loop printed from the same
    expressions (:func:`kelvinnet.symbolic.loops.fields_loop`).
    """

    dim: int
    expressions: LinkExpressions
    residual: Callable
    jacobian: Callable
    strain: Callable
    stress: Callable
    constant_stiffness: bool  # dr/dd, dr/dS and dsigma/dd do not depend on d or S


@lru_cache(maxsize=64)
def _cached(strain: str, W: sp.Expr, dim: int) -> LinkKernels:
    ex = link_expressions(strain, W, dim)
    args = (*ex.d, *ex.D, ex.S)
    jac = (*ex.stiffness, *ex.force_dS, *ex.sigma_dd)
    state = set(ex.d) | {ex.S}
    constant = not any(state & sp.sympify(j).free_symbols for j in jac)
    return LinkKernels(
        dim=dim,
        expressions=ex,
        residual=_kernel(args, (ex.sigma, *ex.force)),
        jacobian=_kernel(args, jac),
        strain=_kernel(args, (ex.strain,)),
        stress=_kernel(args, (ex.sigma,)),
        constant_stiffness=constant,
    )


def link_kernels(strain: str, law: ElasticLaw, modulus: float, dim: int) -> LinkKernels:
    """Kernels for ``strain`` x ``law`` at ``modulus`` in ``dim`` dimensions (cached)."""
    try:
        return _cached(strain, law.for_modulus(modulus), dim)
    except NotImplementedError as exc:  # sympy's PrintMethodNotImplementedError
        # The energy's own derivatives print (checked by ElasticLaw); composed with the
        # strain measure they may still not: say so before any work, not as a traceback.
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ValueError(f"energy {law.name!r} with strain {strain!r}: the link kernels "
                         f"cannot be printed as numerical code ({first})") from None
