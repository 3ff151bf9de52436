"""Compiled (numba) loops over links for the callbacks IDA calls at every Newton iteration.

IDA calls the residual, and on the Krylov path the preconditioner solve, once or more
per Newton iteration; the output fields are evaluated once per solve over every output
time and link.  Written as numpy
expressions over all links each call costs a dozen array temporaries and sparse
products, about as much as SUNDIALS spends on a whole step on the paper's lattice; one
compiled pass over the links costs a small fraction of that (timings in
docs/developer.md).

The link formulas are not written here: :func:`residual_loop` and
:func:`fields_loop` print the sympy expressions of :mod:`kelvinnet.symbolic` (``sigma_e`` and the nodal force ``r``,
common subexpressions eliminated) into the body of a loop and compiles it, so they
stay the single source of truth.  The fixed linear algebra on the per-link
derivatives (Schur elimination, band Cholesky) is in :mod:`kelvinnet.assembly.compiled`.  The numpy kernels remain the
reference: the tests compare the two on every strain measure and energy.

Summation order: each node receives its links' forces in link order, as the sparse
scatter did; the relative displacements ``d = u_b - u_a`` are formed first (see
:meth:`kelvinnet.assembly.Assembly.residual` on why that matters).
"""

from __future__ import annotations

import functools
import inspect
import re
from functools import lru_cache

import numpy as np

from .. import native
from ..cache import derived, printed_module
from .expressions import LinkExpressions

__all__ = ["residual_loop", "fields_loop", "jacobian_loop", "residual_source",
           "jacobian_source", "JIT_LOOP", "residual_kernel", "fields_kernel",
           "fields_scratch", "RESIDUAL_SPEC", "FIELDS_SPEC"]

#: Appended to a printed loop's source: ``loop`` compiled, cached on disk by numba in
#: the file :func:`kelvinnet.cache.printed_module` names by the source's hash.
JIT_LOOP = "\nimport numba\nloop = numba.njit(cache=True, fastmath=False)(loop)\n"


@lru_cache(maxsize=1)
def _printer_class():
    from sympy.printing.pycode import PythonCodePrinter

    class _Printer(PythonCodePrinter):
        """Plain ``math`` calls (numba compiles them) and float literals."""

        def _print_Rational(self, expr):
            return repr(float(expr))

        def _print_Integer(self, expr):
            return repr(float(expr))

    return _Printer


#: The printed sources this process has read or printed, by kind and key: the disk
#: file is read once per process (every solve asks for its callbacks' sources, to name
#: their compiled code).
_PRINTED: dict[tuple[str, str], str] = {}


def _kept(kind: str):
    """A printed source, kept on disk (:func:`kelvinnet.cache.derived`) under the link
    law's key and the other arguments: printed once, without sympy afterwards."""
    def wrap(fn):
        signature = inspect.signature(fn)

        @functools.wraps(fn)
        def kept(ex: LinkExpressions, *args, **kwargs):
            bound = signature.bind(ex, *args, **kwargs)
            bound.apply_defaults()
            key = repr((ex.key, *list(bound.arguments.values())[1:]))
            source = _PRINTED.get((kind, key))
            if source is None:
                source = derived(kind, key, lambda: fn(*bound.args, **bound.kwargs))
                _PRINTED[kind, key] = source
            return source
        return kept
    return wrap


def _scatter(dim: int, ind: str, row: str, target: str, first: int) -> list[str]:
    """Loop-body lines adding link ``k``'s force (``v{first}``, ``v{first + 1}``, ..) to
    ``target`` at its end ``b`` and subtracting it at ``a``, component by component,
    where the map ``row`` takes the end's dof (``-1``: nowhere)."""
    lines = []
    for i in range(dim):
        for end, op in (("b", "+="), ("a", "-=")):
            lines += [f"{ind}j = {row}[{end}[k] * {dim} + {i}]", f"{ind}if j >= 0:",
                      f"{ind}    {target} {op} v{first + i}"]
    return lines


def _link_state(dim: int, ind: str) -> list[str]:
    """Loop-body lines naming link ``k``'s state as the printed expressions expect:
    ``d_i = u_b - u_a`` from full nodal displacements ``u``, ``D_i``, and the arm sum
    ``S`` from the state ``y`` (internal variables after the ``nf`` displacements)."""
    return ([f"{ind}d{i} = u[b[k] * {dim} + {i}] - u[a[k] * {dim} + {i}]" for i in range(dim)]
            + [f"{ind}D{i} = D[{i}, k]" for i in range(dim)]
            + [f"{ind}S = 0.0", f"{ind}for n in range(N):", f"{ind}    S += y[nf + k * N + n]"])


@_kept("residual_source")
def residual_source(ex: LinkExpressions, dim: int, zero: bool = True) -> str:
    """The printed source of :func:`residual_loop` (a function ``loop``); without
    ``zero`` the loop adds to ``out[:nf]`` instead of zeroing it first (one block of
    links among several, whose ``Q`` start at ``nf``)."""
    ind = " " * 8
    lines = ["import math",
             "def loop(u, y, yp, a, b, D, taus, gammas, y_of_dof, nf, out):",
             "    N = taus.shape[0]"]
    lines += ["    out[:nf] = 0.0"] if zero else []
    lines += ["    for k in range(a.shape[0]):"]
    lines += _link_state(dim, ind)
    lines += [ind + line for line in _printed(ex, (ex.sigma, *ex.force))]  # v0 = sigma
    lines += _scatter(dim, ind, "y_of_dof", "out[j]", 1)
    lines += [f"{ind}for n in range(N):",
              f"{ind}    j = nf + k * N + n",
              f"{ind}    out[j] = taus[n] * yp[j] + y[j] - gammas[n] * v0"]
    return "\n".join(lines) + "\n"


def _cse(ex: LinkExpressions, exprs):
    """``exprs`` in the loop's names (``d0..``, ``D0..``, ``S``), common subexpressions
    eliminated: ``(subs, reduced, printer)`` as :func:`sympy.cse` returns them."""
    import sympy as sp
    names = {s: f"d{i}" for i, s in enumerate(ex.d)}
    names.update({s: f"D{i}" for i, s in enumerate(ex.D)})
    names[ex.S] = "S"
    exprs = [sp.sympify(e).xreplace({k: sp.Symbol(v) for k, v in names.items()})
             for e in exprs]
    subs, reduced = sp.cse(exprs, symbols=sp.numbered_symbols("c"))
    return subs, reduced, _printer_class()({"fully_qualified_modules": True})


def _printed(ex: LinkExpressions, exprs) -> list[str]:
    """Assignments computing ``exprs`` (common subexpressions first) in the loop's
    names: ``d0..``, ``D0..``, ``S``; the results are ``v0, v1, ..``."""
    subs, reduced, p = _cse(ex, exprs)
    return ([f"{s} = {p.doprint(e)}" for s, e in subs]
            + [f"v{i} = {p.doprint(e)}" for i, e in enumerate(reduced)])


def _printed_parts(ex: LinkExpressions, exprs, n_first: int):
    """:func:`_printed` of ``exprs`` in three parts, the same assignments (one
    elimination of common subexpressions over all of ``exprs``, so every value is
    computed by the same operations as there):

    - ``constants``: ``(name, expression)`` of the subexpressions of ``D`` alone (the
      link's geometry), which a loop over times computes once per link;
    - ``first``: the other assignments that the first ``n_first`` results
      (``v0 .. v{n_first - 1}``) need, and those results;
    - ``rest``: the assignments only the other results need, and those results.
    """
    import sympy as sp
    subs, reduced, p = _cse(ex, exprs)
    geometry = {sp.Symbol(f"D{i}") for i in range(len(ex.D))}
    constant = set()
    for s, e in subs:
        if e.free_symbols <= geometry | constant:
            constant.add(s)
    need = set().union(*(sp.sympify(e).free_symbols for e in reduced[:n_first]))
    for s, e in reversed(subs):  # subs are in order of use: one pass closes ``need``
        if s in need:
            need |= e.free_symbols
    constants = [(str(s), p.doprint(e)) for s, e in subs if s in constant]
    first = [f"{s} = {p.doprint(e)}" for s, e in subs if s in need and s not in constant]
    rest = [f"{s} = {p.doprint(e)}" for s, e in subs if s not in need and s not in constant]
    first += [f"v{i} = {p.doprint(e)}" for i, e in enumerate(reduced[:n_first])]
    rest += [f"v{i} = {p.doprint(e)}" for i, e in enumerate(reduced) if i >= n_first]
    return constants, first, rest


@_kept("fields_source")
def _fields_source(ex: LinkExpressions, dim: int) -> str:
    # Over every output time and link.  What depends on the link's geometry alone
    # (1 / |D|^2, say) is computed once per link before the loop over times, by the
    # same operations, and the nodal force only for links with a reaction weight: the
    # others add exactly zero to the reaction (``acc + r * 0.0 == acc`` for finite
    # ``r``), so every number is the one a loop computing everything gives.
    constants, first, rest = _printed_parts(ex, (ex.strain, ex.sigma, *ex.force), 2)
    ind = " " * 12
    # The scratch arrays C (the per-link constants) and react (whether a link has a
    # reaction weight or an end at a held dof) come from the caller
    # (:func:`fields_scratch`): a loop that allocates needs numba's runtime, which a
    # shared library of it lacks.  The reactions at the held dofs add each link's
    # force in link order from zero, at ``b`` and reversed at ``a``: the order and the
    # operations of the held dofs' scatter (Assembly.held_scatter) applied to the forces.
    ends = [f"held_row[{end}[k] * {dim} + {i}] >= 0" for end in ("b", "a") for i in range(dim)]
    lines = ["import math",
             f"N_CONSTANTS = {len(constants)}",
             "def loop(U, S_all, a, b, D, reaction_weights, held_row, strain, stress, reaction,",
             "         reactions, C, react):",
             "    n = a.shape[0]",
             "    for k in range(n):"]
    lines += [f"        D{i} = D[{i}, k]" for i in range(dim)]
    lines += [f"        {name} = {expr}" for name, expr in constants]
    lines += [f"        C[{m}, k] = {name}" for m, (name, _) in enumerate(constants)]
    lines += ["        react[k] = " + " or ".join([f"reaction_weights[{i}, k] != 0.0"
                                                   for i in range(dim)] + ends)]
    lines += ["    for t in range(U.shape[0]):",
              "        acc = 0.0",
              "        for k in range(n):"]
    lines += [f"{ind}d{i} = U[t, b[k] * {dim} + {i}] - U[t, a[k] * {dim} + {i}]"
              for i in range(dim)]
    lines += [f"{ind}D{i} = D[{i}, k]" for i in range(dim)]
    lines += [f"{ind}S = S_all[t, k]"]
    lines += [f"{ind}{name} = C[{m}, k]" for m, (name, _) in enumerate(constants)]
    lines += [ind + line for line in first]
    lines += [f"{ind}strain[t, k] = v0", f"{ind}stress[t, k] = v1 - S",
              f"{ind}if react[k]:"]
    lines += [ind + "    " + line for line in rest]
    lines += [f"{ind}    acc += v{2 + i} * reaction_weights[{i}, k]" for i in range(dim)]
    lines += _scatter(dim, ind + "    ", "held_row", "reactions[t, j]", 2)
    lines += ["        reaction[t] = acc"]
    return "\n".join(lines) + "\n"


@_kept("jacobian_source")
def jacobian_source(ex: LinkExpressions, dim: int) -> str:
    """The printed source of :func:`jacobian_loop` (a function ``loop``)."""
    ind = " " * 8
    lines = ["import math",
             "def loop(u, y, a, b, D, nf, N, local, f_dS, sig_dd):",
             "    for k in range(a.shape[0]):"]
    lines += _link_state(dim, ind)
    lines += [ind + line for line in _printed(ex, (*ex.stiffness, *ex.force_dS, *ex.sigma_dd))]
    lines += [f"{ind}local[{i}, {j}, k] = v{i * dim + j}" for i in range(dim) for j in range(dim)]
    lines += [f"{ind}f_dS[{i}, k] = v{dim * dim + i}" for i in range(dim)]
    lines += [f"{ind}sig_dd[{i}, k] = v{dim * dim + dim + i}" for i in range(dim)]
    return "\n".join(lines) + "\n"


@lru_cache(maxsize=64)
def jacobian_loop(ex: LinkExpressions, dim: int):
    """The compiled per-link derivatives for one link law:
    ``loop(u, y, a, b, D, nf, N, local, f_dS, sig_dd)`` fills ``local = dr/dd``
    (``dim x dim x n_links``), ``f_dS = dr/dS`` and ``sig_dd = dsigma_e/dd``
    (``dim x n_links``) from full nodal displacements ``u`` and the state ``y`` (for
    the arm sums); printed from the same sympy expressions as the numpy kernels."""
    return _jit(jacobian_source(ex, dim), "jacobian_loop")


def _jit(source: str, kind: str):
    """Compile a printed loop (the function ``loop`` in ``source``), or load it from
    the disk cache where the same source was compiled before."""
    return printed_module(source + JIT_LOOP, kind).loop


@lru_cache(maxsize=64)
def fields_loop(ex: LinkExpressions, dim: int):
    """The compiled output fields for one link law:
    ``loop(U, S, a, b, D, reaction_weights, held_row, strain, stress, reaction, reactions,
    C, react)`` fills ``strain`` and ``stress = sigma_e - S`` (``n_t x n_links``) and
    ``reaction[t] = sum_k r_k . reaction_weights[:, k]`` from the full nodal
    displacements ``U`` (``n_t x n_dofs``) and arm sums ``S`` (``n_t x n_links``), and
    adds to ``reactions[t, held_row[dof]]`` the link forces at each dof of ``U`` whose
    ``held_row`` is not ``-1`` (``r`` at ``b``, ``-r`` at ``a``; the caller zeroes it);
    ``C`` and ``react`` are scratch (:func:`fields_scratch`).  Printed from the same
    sympy expressions as the residual."""
    return _jit(_fields_source(ex, dim), "fields_loop")


def fields_scratch(ex: LinkExpressions, dim: int, n_links: int) -> tuple[np.ndarray, np.ndarray]:
    """The scratch arrays the fields loop of ``n_links`` links takes last: ``C``
    (float64, one row per constant of a link's geometry) and ``react`` (bool)."""
    return np.empty((_fields_constants(ex, dim), n_links)), np.empty(n_links, dtype=np.bool_)


@lru_cache(maxsize=64)
def _fields_constants(ex: LinkExpressions, dim: int) -> int:
    return int(re.search(r"^N_CONSTANTS = (\d+)$", _fields_source(ex, dim), re.M).group(1))


#: The argument types of the residual loop (:func:`residual_loop`) as a kernel takes them.
RESIDUAL_SPEC = "f8[:] f8[:] f8[:] i8[:] i8[:] f8[:,:] f8[:] f8[:] i8[:] i8 f8[:]"
#: The argument types of the fields loop (:func:`fields_loop`) as a kernel takes them.
FIELDS_SPEC = ("f8[:,:] f8[:,:] i8[:] i8[:] f8[:,:] f8[:,:] i8[:] f8[:,:] f8[:,:] f8[:] "
               "f8[:,:] f8[:,:] b1[:]")


@lru_cache(maxsize=64)
def residual_kernel(ex: LinkExpressions, dim: int, zero: bool = True) -> native.Kernel:
    """:func:`residual_loop` as a :class:`kelvinnet.native.Kernel` (arguments as
    :data:`RESIDUAL_SPEC`), keyed by its printed source: from its shared library where
    one is cached, so that neither sympy nor numba is imported."""
    return native.kernel("residual_loop", (residual_source(ex, dim, zero),), RESIDUAL_SPEC,
                         "none", lambda: residual_loop(ex, dim, zero))


@lru_cache(maxsize=64)
def fields_kernel(ex: LinkExpressions, dim: int) -> native.Kernel:
    """:func:`fields_loop` as a :class:`kelvinnet.native.Kernel` (arguments as
    :data:`FIELDS_SPEC`, the scratch from :func:`fields_scratch`), keyed by its printed
    source."""
    return native.kernel("fields_loop", (_fields_source(ex, dim),), FIELDS_SPEC, "none",
                         lambda: fields_loop(ex, dim))


@lru_cache(maxsize=64)
def residual_loop(ex: LinkExpressions, dim: int, zero: bool = True):
    """The compiled residual for one link law:
    ``loop(u, y, yp, a, b, D, taus, gammas, y_of_dof, nf, out)`` fills ``out`` with
    ``R(y, y')`` except the external load, from full nodal displacements ``u``
    (prescribed values included).  Compiled once per law and dimension, and cached on
    disk keyed by the printed source.  ``zero=False``: the loop of one block of links
    (see :func:`residual_source`), ``nf`` the offset of the block's ``Q``."""
    return _jit(residual_source(ex, dim, zero), "residual_loop")
