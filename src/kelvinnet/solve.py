"""``kelvinnet.solve``: the method registry and the argument checks done before any work."""

from __future__ import annotations

from typing import Callable

import numpy as np

from .model.checks import check_finite_array, check_positive, check_rtol
from .model.keep import Kept, resolve_keep
from .model.scene import Scene
from .solution import Solution

__all__ = ["solve", "METHODS", "register_method", "method_options", "check_options",
           "default_t_eval"]

#: name -> callable(scene, t_eval, rtol, atol, keep=Kept, **options) -> Solution
METHODS: dict[str, Callable[..., Solution]] = {}
#: name -> (the option names the method takes, whether rtol/atol apply to it)
_OPTIONS: dict[str, tuple[tuple[str, ...], bool]] = {}


def register_method(name: str, fn: Callable[..., Solution], options: tuple[str, ...] = (),
                    tolerances: bool = True) -> None:
    """Make ``fn`` available as ``solve(..., method=name)``.

    Parameters
    ----------
    name : str
    fn : callable
        ``fn(scene, t_eval, rtol, atol, keep=kept, **options) -> Solution``, ``kept`` a
        :class:`~kelvinnet.model.keep.Kept` (what to keep, already checked).
    options : tuple of str
        The option names it takes; :func:`solve` refuses any other.
    tolerances : bool
        ``False`` for a fixed-step method, which refuses an explicit ``atol``.
    """
    METHODS[name] = fn
    _OPTIONS[name] = (tuple(options), tolerances)


def method_options(method: str) -> tuple[tuple[str, ...], bool]:
    """The option names ``method`` takes, and whether ``rtol``/``atol`` apply to it."""
    return _OPTIONS[method]


def check_options(method: str, options: dict, atol: float | None) -> None:
    """A ``ValueError`` naming an unknown or inapplicable option of ``method``."""
    allowed, tolerances = _OPTIONS.get(method, ((), True))
    unknown = sorted(set(options) - set(allowed))
    if unknown:
        takes = f"takes options {list(allowed)}" if allowed else "takes no options"
        raise ValueError(f"method {method!r} {takes}, got unknown option(s) {unknown}")
    if atol is not None and not tolerances:
        raise ValueError(f"atol does not apply to method {method!r}: a fixed-step method, "
                         "its accuracy is set by its step")


def default_t_eval(scene: Scene, n: int = 401) -> np.ndarray:
    """Uniform output times on ``[0, t_end]``."""
    return np.linspace(0.0, scene.t_end, n)


def check_t_eval(scene: Scene, t_eval) -> np.ndarray:
    if t_eval is None:
        return default_t_eval(scene)
    t = check_finite_array("t_eval", t_eval)
    if t.ndim != 1 or t.size == 0:
        raise ValueError("t_eval must be a non-empty one-dimensional array")
    if np.any(np.diff(t) <= 0):
        raise ValueError("t_eval must be strictly increasing")
    if t[0] < 0 or t[-1] > scene.t_end:
        raise ValueError(f"t_eval must lie in [0, t_end={scene.t_end:g}], "
                         f"got [{t[0]:g}, {t[-1]:g}]")
    return t


def solve(scene: Scene, method: str = "ida", rtol: float = 1e-8, atol: float | None = None,
          t_eval=None, keep="all", **options) -> Solution:
    """Simulate ``scene``.

    Parameters
    ----------
    scene : Scene
    method : str
        ``"ida"`` (SUNDIALS IDA on the internal-variable DAE) or ``"volterra"``
        (extended-trapezoid Volterra reference, needs ``dt=``); see ``METHODS``.
    rtol : float
        Relative tolerance (adaptive methods), in ``[1e-15, 1)``: below, a double
        cannot hold the digits asked for (:data:`kelvinnet.model.checks.MIN_RTOL`).
    atol : float, optional
        Absolute tolerance; ``None`` scales ``rtol`` by the scene's own magnitudes.
    t_eval : array_like, optional
        Strictly increasing output times in ``[0, t_end]``; default 401 uniform times.
        An output at a load breakpoint reports the right limit (after the jump).
    keep : "all", "response" or Keep
        What the Solution holds besides the response and the load (always at every
        output time): ``"all"`` (default) every field at every output time;
        ``"response"`` none (``displacement``, ``strain``, ``stress`` are ``None``);
        a :class:`kelvinnet.Keep` the fields at selected output times, on selected
        nodes or links, or streamed to files.  The solve stores only what these need,
        and every method honours it.
    **options
        Method-specific options (``dt`` for ``"volterra"``); an unknown or
        inapplicable one is a ``ValueError`` naming it, on every method.

    Returns
    -------
    Solution

    Raises
    ------
    ValueError
        Bad arguments, before any work starts.
    InsufficientMemory
        (a ``ValueError`` and a ``MemoryError``) The solve's estimated memory
        (:mod:`kelvinnet.assembly.estimate`) exceeds what the machine has available,
        before any work starts; the message names both.
    SolverError
        The integrator failed; the message names the time reached and the cause.
    """
    if not isinstance(scene, Scene):
        raise ValueError(f"scene must be a kelvinnet.Scene, got {type(scene).__name__}")
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; choose one of {sorted(METHODS)}")
    rtol = check_rtol(rtol)
    if atol is not None:
        atol = check_positive("atol", atol)
    t = check_t_eval(scene, t_eval)
    kept = resolve_keep(keep, scene.net, t, scene.t_end)
    check_options(method, options, atol)
    return METHODS[method](scene, t, rtol, atol, keep=kept, **options)


def _ida(scene, t_eval, rtol, atol, keep: Kept, linsolver: str = "auto"):
    from .solvers.ida import LINSOLVERS, solve_ida
    if linsolver not in LINSOLVERS:
        raise ValueError(f"unknown linsolver {linsolver!r}; choose one of {list(LINSOLVERS)}")
    from .assembly.estimate import check_memory
    check_memory(scene, t_eval.size, "ida", linsolver, kept=keep)
    return solve_ida(scene, t_eval, rtol, atol, linsolver, keep=keep)


def _overdamped_only(scene: Scene, method: str, why: str) -> None:
    """A ``ValueError`` when a method of the overdamped model is given a scene with mass
    or damping (before any work)."""
    if scene.dynamic:
        raise ValueError(f"method {method!r} cannot run a scene with mass or damping: {why}; "
                         "method='ida' integrates it")


def _volterra(scene, t_eval, rtol, atol, keep: Kept, dt=None, kernel=None, grid="uniform",
              ratio=None, newton_tol=1e-12, max_newton=50):
    _overdamped_only(scene, "volterra", "it solves the paper's overdamped hereditary "
                     "integral equation (equilibrium at every time, no inertia)")
    from .solvers.volterra import solve_volterra
    return solve_volterra(scene, t_eval, dt, kernel=kernel, grid=grid, ratio=ratio,
                          newton_tol=newton_tol, max_newton=max_newton, keep=keep)


def _recursion(scene, t_eval, rtol, atol, keep: Kept, dt=None, grid=None, max_wall=None):
    """Fixed-step Simo-Hughes/FEBio exponential recursion (``dt=`` or ``grid=``,
    optional ``max_wall=``)."""
    _overdamped_only(scene, "recursion", "the exponential recursion updates Q at nodal "
                     "equilibrium (the overdamped model)")
    from .solvers.recursion import check_options as check, solve_recursion
    dt, grid, max_wall = check(scene, dt, grid, max_wall)
    from .assembly.estimate import check_memory
    check_memory(scene, t_eval.size, "recursion", kept=keep)
    return solve_recursion(scene, t_eval, dt=dt, grid=grid, max_wall=max_wall, keep=keep)


def _reduced(scene, t_eval, rtol, atol, keep: Kept, integrator="RK45", max_wall=None):
    """scipy integrators on the reduced ODE in ``Q`` (``integrator=``, ``max_wall=``)."""
    _overdamped_only(scene, "reduced", "its ODE is in Q alone, with the displacements in "
                     "equilibrium (the overdamped model)")
    from .solvers.reduced import INTEGRATORS, solve_reduced
    if integrator not in INTEGRATORS:
        raise ValueError(f"unknown integrator {integrator!r}; choose one of {list(INTEGRATORS)}")
    if max_wall is not None:
        max_wall = check_positive("max_wall", max_wall)
    from .assembly.estimate import check_memory
    check_memory(scene, t_eval.size, "reduced", kept=keep)
    return solve_reduced(scene, t_eval, rtol, atol, integrator=integrator, max_wall=max_wall,
                         keep=keep)


register_method("ida", _ida, ("linsolver",))
register_method("volterra", _volterra,
                ("dt", "kernel", "grid", "ratio", "newton_tol", "max_newton"), tolerances=False)
register_method("recursion", _recursion, ("dt", "grid", "max_wall"), tolerances=False)
register_method("reduced", _reduced, ("integrator", "max_wall"))
