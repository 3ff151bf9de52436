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
from typing import TYPE_CHECKING, Callable

import numpy as np

from ..cache import derived
from ..model.elastic import ElasticLaw, symbols
from ..model.strain import link_symbols, strain_expression

if TYPE_CHECKING:  # sympy is imported where an expression is derived, not with the package
    import sympy as sp

__all__ = ["LinkExpressions", "LinkKernels", "link_expressions", "link_kernels"]


def __getattr__(name: str):
    # ``expressions.S``, the symbol of the arm sum, built on first access.
    if name == "S":
        return _arm_sum_symbol()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


@lru_cache(maxsize=1)
def _arm_sum_symbol():
    import sympy as sp
    return sp.Symbol("S", real=True)  # sum of the link's internal variables


_FIELDS = ("d", "D", "S", "strain", "sigma", "force", "stiffness", "force_dS", "sigma_dd",
           "strain_dd")


class LinkExpressions:
    """The symbolic per-link quantities (see the module docstring), derived with sympy
    on first access to any of them:

    ``d``, ``D`` (symbols), ``S`` (symbol), ``strain``, ``sigma`` (``sigma_e(e(d))``),
    ``force`` (``r_i``), ``stiffness`` (``dr_i/dd_j``, row-major), ``force_dS``
    (``dr_i/dS = -de/dd_i``), ``sigma_dd`` (``dsigma_e/dd_j``), ``strain_dd``
    (``de/dd_j``).

    Equal (and hashed) by :attr:`key`, which names the strain measure, the energy and
    the dimension exactly: the printed loops are kept on disk under it
    (:func:`kelvinnet.cache.derived`), so code printed before is reused without
    deriving anything.
    """

    def __init__(self, key: str, strain: str, W: Callable[[], sp.Expr], dim: int) -> None:
        self.key = key
        self._recipe = (strain, W, dim)

    def __getattr__(self, name: str):
        if name in _FIELDS:
            strain, W, dim = self.__dict__["_recipe"]
            self.__dict__.update(_derive(strain, W(), dim))
            return self.__dict__[name]
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    def __eq__(self, other) -> bool:
        return isinstance(other, LinkExpressions) and self.key == other.key

    def __hash__(self) -> int:
        return hash(self.key)

    def __repr__(self) -> str:
        return f"LinkExpressions({self.key!r})"


def _derive(strain: str, W: sp.Expr, dim: int) -> dict:
    import sympy as sp
    E, _ = symbols()
    S = _arm_sum_symbol()
    d, D = link_symbols(dim)
    e = strain_expression(strain, dim)
    sigma_of_e = sp.diff(W, E)
    sigma = sigma_of_e.subs(E, e)
    grad = tuple(sp.diff(e, di) for di in d)
    force = tuple((sigma - S) * gi for gi in grad)
    stiffness = tuple(sp.diff(fi, dj) for fi in force for dj in d)
    force_dS = tuple(sp.diff(fi, S) for fi in force)
    sigma_dd = tuple(sp.diff(sigma, dj) for dj in d)
    return dict(zip(_FIELDS, (d, D, S, e, sigma, force, stiffness, force_dS, sigma_dd, grad)))


def link_expressions(strain: str, W: sp.Expr, dim: int) -> LinkExpressions:
    """Derive the link expressions for a strain measure and an energy ``W(e)``."""
    import sympy as sp
    return LinkExpressions(f"{strain}|W:{sp.srepr(W)}|{dim}", strain, lambda: W, dim)


def _kernel_source(args, exprs) -> dict:
    """The source lambdify prints for a vectorized kernel, with the numpy attribute
    behind each global name it uses (``None`` when one is not a numpy function: then
    the kernel cannot be rebuilt without sympy and is not kept)."""
    import inspect
    import sympy as sp
    f = sp.lambdify(args, list(exprs), modules="numpy", cse=True)
    names = {}
    for name in f.__code__.co_names:
        obj = f.__globals__.get(name)
        attr = next((a for a, v in vars(np).items() if v is obj), None) if obj is not None else None
        if attr is None:
            return None
        names[name] = attr
    try:
        source = inspect.getsource(f)  # lambdify keeps it in linecache
    except (OSError, TypeError):
        return None
    return {"source": source, "name": f.__name__, "globals": names}


def _kernel(printed: dict) -> Callable:
    """A vectorized kernel returning a list of arrays broadcast to the inputs' shape,
    from the source :func:`_kernel_source` printed."""
    namespace = {name: getattr(np, attr) for name, attr in printed["globals"].items()}
    exec(compile(printed["source"], f"<kelvinnet kernel {printed['name']}>", "exec"), namespace)
    f = namespace[printed["name"]]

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


_KERNELS = ("residual", "jacobian", "strain", "stress")


def _printed_kernels(ex: LinkExpressions) -> dict | None:
    """Every kernel's printed source and whether the stiffness is constant (sympy)."""
    import sympy as sp
    args = (*ex.d, *ex.D, ex.S)
    jac = (*ex.stiffness, *ex.force_dS, *ex.sigma_dd)
    state = set(ex.d) | {ex.S}
    exprs = {"residual": (ex.sigma, *ex.force), "jacobian": jac, "strain": (ex.strain,),
             "stress": (ex.sigma,)}
    printed = {name: _kernel_source(args, exprs[name]) for name in _KERNELS}
    printed["constant_stiffness"] = not any(state & sp.sympify(j).free_symbols for j in jac)
    return printed


class _Unkept(Exception):
    """A kernel that cannot be rebuilt from its source alone: derived, not kept."""

    def __init__(self, printed: dict) -> None:
        self.printed = printed


@lru_cache(maxsize=64)
def _cached(key: str, strain: str, law: ElasticLaw, modulus: float, dim: int) -> LinkKernels:
    ex = LinkExpressions(key, strain, lambda: law.for_modulus(modulus), dim)

    def build():
        printed = _printed_kernels(ex)
        if any(printed[name] is None for name in _KERNELS):
            raise _Unkept(printed)
        return printed

    try:
        printed = derived("link_kernels", key, build)
    except _Unkept as unkept:
        printed = unkept.printed
        fallback = {name: _sympy_kernel(ex, name) for name in _KERNELS
                    if printed[name] is None}
    else:
        fallback = {}
    kernels = {name: fallback.get(name) or _kernel(printed[name]) for name in _KERNELS}
    return LinkKernels(dim=dim, expressions=ex, constant_stiffness=printed["constant_stiffness"],
                       **kernels)


def _sympy_kernel(ex: LinkExpressions, name: str) -> Callable:
    """A kernel lambdified and used as is (its globals are not all numpy's)."""
    import sympy as sp
    args = (*ex.d, *ex.D, ex.S)
    exprs = {"residual": (ex.sigma, *ex.force),
             "jacobian": (*ex.stiffness, *ex.force_dS, *ex.sigma_dd),
             "strain": (ex.strain,), "stress": (ex.sigma,)}[name]
    f = sp.lambdify(args, list(exprs), modules="numpy", cse=True)

    def kernel(*values):
        shape = np.broadcast(*values).shape
        return [v if np.shape(v) == shape else np.broadcast_to(v, shape) for v in f(*values)]

    return kernel


def link_kernels(strain: str, law: ElasticLaw, modulus: float, dim: int) -> LinkKernels:
    """Kernels for ``strain`` x ``law`` at ``modulus`` in ``dim`` dimensions (cached in
    the process, and their printed source on disk: a law printed before needs no
    sympy)."""
    key = f"{strain}|{law.key}|K={float(modulus).hex()}|{dim}"
    try:
        return _cached(key, strain, law, float(modulus), dim)
    except NotImplementedError as exc:  # sympy's PrintMethodNotImplementedError
        # The energy's own derivatives print (checked by ElasticLaw); composed with the
        # strain measure they may still not: say so before any work, not as a traceback.
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ValueError(f"energy {law.name!r} with strain {strain!r}: the link kernels "
                         f"cannot be printed as numerical code ({first})") from None
