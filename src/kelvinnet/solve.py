"""``kelvinnet.solve``: the method registry and the argument checks done before any work."""

from __future__ import annotations

from typing import Callable

import numpy as np

from .model.checks import check_finite_array, check_positive, check_rtol
from .assembly.estimate import check_memory
from .model.scene import Scene
from .solution import Solution

__all__ = ["solve", "METHODS", "register_method", "default_t_eval"]

#: name -> callable(scene, t_eval, rtol, atol, **options) -> Solution
METHODS: dict[str, Callable[..., Solution]] = {}


def register_method(name: str, fn: Callable[..., Solution]) -> None:
    METHODS[name] = fn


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
          t_eval=None, **options) -> Solution:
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
    **options
        Method-specific options (``dt`` for ``"volterra"``), checked by the method.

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
    return METHODS[method](scene, t, rtol, atol, **options)


def _ida(scene, t_eval, rtol, atol, linsolver: str = "auto", **options):
    if options:
        raise ValueError(f"method 'ida' takes only the option linsolver, not {sorted(options)}")
    from .solvers.ida import LINSOLVERS, solve_ida
    if linsolver not in LINSOLVERS:
        raise ValueError(f"unknown linsolver {linsolver!r}; choose one of {list(LINSOLVERS)}")
    check_memory(scene, t_eval.size, "ida", linsolver)
    return solve_ida(scene, t_eval, rtol, atol, linsolver)


register_method("ida", _ida)


def _volterra(scene, t_eval, rtol, atol, dt=None, kernel=None, grid="uniform", ratio=None,
              newton_tol=1e-12, max_newton=50):
    # A fixed-step method: accuracy is set by dt, so an explicit atol is an error
    # rather than silently ignored (rtol always arrives with its default).
    if atol is not None:
        raise ValueError("atol does not apply to method 'volterra': accuracy is set by dt")
    from .solvers.volterra import solve_volterra
    return solve_volterra(scene, t_eval, dt, kernel=kernel, grid=grid, ratio=ratio,
                          newton_tol=newton_tol, max_newton=max_newton)


register_method("volterra", _volterra)


def _check_option_names(method: str, options: dict, allowed: tuple[str, ...]) -> None:
    unknown = sorted(set(options) - set(allowed))
    if unknown:
        raise ValueError(f"method {method!r} takes options {list(allowed)}, got unknown {unknown}")


def _recursion(scene, t_eval, rtol, atol, **options):
    """Fixed-step Simo-Hughes/FEBio exponential recursion (``dt=`` or ``grid=``,
    optional ``max_wall=``); ``rtol``/``atol`` do not apply to a fixed-step method."""
    _check_option_names("recursion", options, ("dt", "grid", "max_wall"))
    from .solvers.recursion import check_options, solve_recursion
    dt, grid, max_wall = check_options(scene, options.get("dt"), options.get("grid"),
                                       options.get("max_wall"))
    check_memory(scene, t_eval.size, "recursion")
    return solve_recursion(scene, t_eval, dt=dt, grid=grid, max_wall=max_wall)


def _reduced(scene, t_eval, rtol, atol, **options):
    """scipy integrators on the reduced ODE in ``Q`` (``integrator=``, ``max_wall=``)."""
    _check_option_names("reduced", options, ("integrator", "max_wall"))
    from .solvers.reduced import INTEGRATORS, solve_reduced
    integrator = options.get("integrator", "RK45")
    if integrator not in INTEGRATORS:
        raise ValueError(f"unknown integrator {integrator!r}; choose one of {list(INTEGRATORS)}")
    max_wall = options.get("max_wall")
    if max_wall is not None:
        max_wall = check_positive("max_wall", max_wall)
    check_memory(scene, t_eval.size, "reduced")
    return solve_reduced(scene, t_eval, rtol, atol, integrator=integrator, max_wall=max_wall)


register_method("recursion", _recursion)
register_method("reduced", _reduced)
