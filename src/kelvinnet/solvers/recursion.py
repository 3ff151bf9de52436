"""The fixed-step exponential recursion of finite-element codes (FEBio, Simo & Hughes).

Per link and arm the viscous overstress ``h_n = gamma_n sigma_e - Q_n`` is advanced by

    h_{n}(t+dt) = exp(-dt/tau_n) h_n(t) + gamma_n exp(-dt/(2 tau_n)) (sigma_e(t+dt) - sigma_e(t))

(Simo & Hughes, *Computational Inelasticity*, eq. 10.3.13; FEBio's viscoelastic
material), i.e. the history integral with the strain rate frozen over the step and the
kernel taken at the step midpoint.  In the internal variables of this package

    Q_n(t+dt) = E Q_n(t) + gamma_n [(1 - E2) sigma_e(t+dt) + (E2 - E) sigma_e(t)],
    E = exp(-dt/tau_n),  E2 = exp(-dt/(2 tau_n)),

so the new link stress is ``s = a sigma_e(t+dt) - c`` with ``a = gamma0 + sum gamma_n E2``
and ``c`` known from the step start: ``s = a (sigma_e - c/a)``, and the package kernels
(``S = c/a``, load scaled by ``1/a``) give the nodal equilibrium of every strain measure
and energy.  It is solved per step by modified Newton (factorization kept while it
contracts).  At a load jump ``dt = 0``: ``Q`` carries over and only ``x`` jumps.

The step grid is a uniform ``dt`` per load piece (breakpoints are step ends), or an
explicit ``grid``; output times are inserted into the grid (FEBio "must points").
"""

from __future__ import annotations

import time

import numpy as np

from ..assembly import Assembly
from ..model.keep import Kept
from ..model.scene import Scene
from ..solution import Solution
from .common import load_at, tolerance_scales
from .driver import Driver, Method, Span
from .newton import ModifiedNewton

__all__ = ["solve_recursion", "step_times", "check_options"]


def step_times(t0: float, t1: float, outputs: np.ndarray, dt: float | None,
               grid: np.ndarray | None) -> np.ndarray:
    """The step ends of one load piece ``[t0, t1]``: ``t0``, ``t1``, the outputs inside,
    and the uniform ``dt`` subdivision or the ``grid`` points inside."""
    parts = [np.array([t0, t1]), outputs]
    if dt is not None:
        n = max(1, int(np.ceil((t1 - t0) / dt - 1e-9)))
        parts.append(np.linspace(t0, t1, n + 1))
    else:
        parts.append(grid[(grid > t0) & (grid < t1)])
    times = np.unique(np.concatenate(parts))
    return times[(times >= t0) & (times <= t1)]


def solve_recursion(scene: Scene, t_eval: np.ndarray, dt: float | None = None,
                    grid: np.ndarray | None = None,
                    max_wall: float | None = None, keep: Kept | None = None) -> Solution:
    """Integrate ``scene`` with the Simo-Hughes exponential recursion.

    Parameters
    ----------
    scene : Scene
    t_eval : ndarray
        Output times (checked by :func:`kelvinnet.solve`).
    dt : float, optional
        Uniform step per load piece (the last step of a piece is shortened to hit
        its breakpoint: ``ceil(length/dt)`` equal steps).
    grid : ndarray, optional
        Explicit step times instead of ``dt`` (e.g. geometric for long spectra).
    max_wall : float, optional
        Wall-clock budget in seconds; past it the run stops with a
        :class:`SolverError` (``reason`` ``WALL_TIME``) naming the time reached.
    keep : Kept, optional
        What to keep at the outputs (:func:`kelvinnet.model.keep.resolve_keep`).

    Returns
    -------
    Solution
        ``stats``: residual and Jacobian evaluations and factorizations are those of
        the modified Newton (a Jacobian evaluation is a tangent, factorized at once);
        ``stats.extra["newton_iterations"]``.
    """
    if not scene.uniform:
        raise ValueError("scene: method 'recursion' (the FE peer) takes one-material scenes "
                         "only: its update carries one set of arms for every link")
    wall0 = time.perf_counter()
    asm = Assembly(scene)
    return Driver(asm, t_eval, wall0, max_wall, kept=keep).run(_Recursion(asm, dt, grid))


class _Recursion(Method):
    """The exponential recursion over one piece's step grid."""

    name = label = "recursion"

    def __init__(self, asm: Assembly, dt: float | None, grid: np.ndarray | None) -> None:
        self.dt, self.grid = dt, grid
        u_scale, _ = tolerance_scales(asm)
        self.newton = ModifiedNewton(asm, u_scale)
        self.force = asm.scene.control == "force"
        # load groups: only the force groups' values are scaled by 1/a
        self.group_is_force = getattr(asm, "group_is_force", None) if asm.groups else None
        self.x = np.zeros(asm.n_free)
        self.Q = np.zeros((asm.n_links, asm.N))
        self.steps = 0

    def _scaled(self, v, a: float):
        """The load value the step's equilibrium sees: forces divided by ``a``."""
        if self.group_is_force is not None:
            return np.where(self.group_is_force, v / a, v)
        return v / a if self.force else v

    @staticmethod
    def _link_sigma(asm: Assembly, x: np.ndarray, Q: np.ndarray, value: float) -> np.ndarray:
        u = asm.displacements(np.concatenate([x, np.zeros(asm.n_links * asm.N)]), value)
        return asm.kernels.stress(*asm.link_args(u, Q))[0]

    def advance(self, drv: Driver, span: Span) -> None:
        asm, newton, t_eval = drv.asm, self.newton, drv.t_eval
        taus, gammas = asm.taus, asm.gammas
        piece, idx = span.piece, span.index
        times = step_times(piece.start, piece.stop, t_eval[idx], self.dt, self.grid)
        out_at = {float(t_eval[k]): k for k in idx}
        x, Q = self.x, self.Q
        # The jump at the piece start: Q carries over, x re-equilibrates (a = 1).
        v = load_at(piece, times[0])
        x = newton.solve(x, asm.arm_sum(Q), v, times[0])
        sigma = self._link_sigma(asm, x, Q, v)
        x_prev, h_prev = x, None
        if times[0] in out_at:
            drv.keep(out_at[times[0]], x, asm.arm_sum(Q))
        for j in range(1, times.size):
            t = float(times[j])
            h = t - float(times[j - 1])
            E = np.exp(-h / taus)
            E2 = np.exp(-h / (2 * taus))
            a = 1.0 - float(np.sum(gammas * (1.0 - E2)))
            c = Q @ E + sigma * float(np.sum(gammas * (E2 - E)))
            v = load_at(piece, t)
            # Linear extrapolation of x seeds Newton (a kept tangent then needs one
            # or two iterations on smooth stretches).
            guess = x if h_prev is None else x + (x - x_prev) * (h / h_prev)
            x_prev, h_prev = x, h
            x = newton.solve(guess, c / a, self._scaled(v, a), t)
            sigma_new = self._link_sigma(asm, x, Q, v)
            Q = E * Q + np.outer(sigma_new, gammas * (1.0 - E2)) + np.outer(sigma, gammas * (E2 - E))
            sigma = sigma_new
            self.steps += 1
            if t in out_at:
                drv.keep(out_at[t], x, asm.arm_sum(Q))
            drv.check_wall(t, "recursion")
        self.x, self.Q = x, Q

    def finish(self, drv: Driver) -> None:
        c, n = drv.tally, self.newton.count
        c.steps = self.steps
        c.residual_evals = n.residual_evals
        c.jacobian_evals = c.factorizations = n.factorizations
        c.extra["newton_iterations"] = n.iterations


def check_options(scene: Scene, dt, grid, max_wall) -> tuple:
    """Validate the recursion options (``ValueError`` naming the parameter)."""
    from ..model.checks import check_finite_array, check_positive
    if (dt is None) == (grid is None):
        raise ValueError("method 'recursion' needs exactly one of dt= or grid=")
    if dt is not None:
        dt = check_positive("dt", dt)
    if grid is not None:
        grid = check_finite_array("grid", grid)
        if grid.ndim != 1 or grid.size == 0 or np.any(np.diff(grid) <= 0):
            raise ValueError("grid must be a non-empty strictly increasing 1-D array")
        if grid[0] < 0 or grid[-1] > scene.t_end:
            raise ValueError(f"grid must lie in [0, t_end={scene.t_end:g}]")
    if max_wall is not None:
        max_wall = check_positive("max_wall", max_wall)
    return dt, grid, max_wall
