"""Reference solver: the hereditary integral by the extended trapezoidal rule.

Independent of the internal-variable (ODE) form, this solver sees the memory only
through a normalised relaxation function ``g(t) = G(t)/G(0)``.  Per link the QLV
hereditary stress, in Stieltjes form with ``sigma_e(e(0-)) = 0``, is

    s(t) = int_{0-}^t g(t - u) d sigma_e(e(u)).

With ``sigma_e`` taken piecewise linear on each panel of a grid and the trapezoidal
rule on ``g``, at grid time ``t_j``

    s_j = sum_{i=1}^{j} (g(t_j - t_{i-1}) + g(t_j - t_i)) / 2 * (sigma_i - sigma_{i-1}).

Every load breakpoint (and ``t = 0``) is a zero-width panel whose left and right
values are both stored, so a jump contributes ``g(t_j - t_b) (sigma(t_b+) - sigma(t_b-))``
exactly.  Splitting off the current panel, ``s_j = a_j sigma_e(e_j) + h_j`` with the
scalar ``a_j = (g(t_j - t_{j-1}) + 1)/2`` and a history term ``h_j`` per link, which
equals ``a_j (sigma_e(e_j) - S_j)`` with ``S_j = -h_j / a_j``: the package's sympy link
kernels evaluate it unchanged and equilibrium becomes ``P r(x; S_j) = F(t_j) / a_j``.
That nonlinear system is solved by Newton-Raphson with the analytic tangent
``P (dr/dd) P^T`` and a sparse LU (``scipy.sparse.linalg.splu``).

A multi-material scene has one kernel per link (its material's, :class:`LinkKernels`),
so ``a_j`` is one number per link: equilibrium is then ``P (a_j r(x; S_j)) = F(t_j)``,
link by link weighted, with the tangent weighted alike.

Cost: the history sum at step ``j`` touches every earlier panel of every link, so a
run of ``n`` steps costs ``O(n^2 * links)`` time (one matrix-vector product per step)
and ``O(n * links)`` memory (``sigma`` increments of every panel are kept).  This is the
price of independence from the exponential form of the kernel.

The scheme is second order in the step for kernels smooth on ``[0, t_end]`` and
loads smooth between breakpoints (checked by the test suite, not assumed).
"""

from __future__ import annotations

import time

import numpy as np
import scipy.sparse as sps
import scipy.sparse.linalg as spla

from ..assembly import Assembly
from ..assembly.estimate import check_bytes, estimate_solve
from ..errors import FailureReason, SolverError
from ..model.checks import check_choice, check_finite, check_positive
from ..model.kernels import LinkKernels, PronyKernel, check_kernel
from ..model.loads import Piece
from ..model.scene import Scene
from ..solution import Solution
from .common import tolerance_scales
from ..model.keep import Kept
from .driver import Driver, Method, Span
from .common import scene_pieces
from .newton import NewtonCounts, damped_newton, raise_if_mechanism

__all__ = ["solve_volterra", "time_grid", "refine_geometric", "GRIDS"]

GRIDS = ("uniform", "geometric")
def _piece_times(piece: Piece, dt: float, grid: str, ratio: float) -> np.ndarray:
    """Grid times of one piece, from its start to its stop inclusive."""
    length = piece.stop - piece.start
    if length == 0.0:  # the closing piece at t_end: its zero-width jump panel only
        return np.array([piece.start])
    if grid == "uniform":
        m = max(1, int(np.ceil(length / dt - 1e-9)))
        return np.linspace(piece.start, piece.stop, m + 1)
    if ratio == 1.0:
        steps = np.full(max(1, int(np.ceil(length / dt - 1e-9))), dt)
    else:
        # smallest m with dt (ratio^m - 1) / (ratio - 1) >= length
        m = max(1, int(np.ceil(np.log1p(length * (ratio - 1) / dt) / np.log(ratio) - 1e-9)))
        steps = dt * ratio ** np.arange(m)
    t = piece.start + np.concatenate([[0.0], np.cumsum(steps)])
    t = t[t < piece.stop - 1e-12 * max(length, 1.0)]
    # A last step much shorter than its neighbour would waste a solve and spoil the
    # smooth grading: merge it into the previous panel.
    if t.size > 1 and piece.stop - t[-1] < 0.25 * (t[-1] - t[-2]):
        t = t[:-1]
    return np.append(t, piece.stop)


def time_grid(pieces: list[Piece], dt: float, grid: str = "uniform",
              ratio: float = 1.0) -> list[np.ndarray]:
    """Grid times per load piece (each from the piece's start to its stop).

    ``"uniform"``: the largest equal steps ``<= dt`` that fit each piece, so every
    breakpoint is a grid point.  ``"geometric"``: steps ``dt, dt r, dt r^2, ...``
    restarting at every breakpoint (fine where the load just changed, coarse in long
    creep), the last step of a piece clipped to its end.
    """
    return [_piece_times(p, dt, grid, ratio) for p in pieces]


def refine_geometric(dt: float, ratio: float) -> tuple[float, float]:
    """The geometric grid that halves every panel of ``(dt, ratio)``: nested refinement.

    Points ``dt (r^k - 1)/(r - 1)`` are every other point of the grid with first step
    ``dt / (1 + sqrt(r))`` and ratio ``sqrt(r)``; use this (not ``dt/2``) for
    convergence studies and Richardson extrapolation on geometric grids.
    """
    root = float(np.sqrt(ratio))
    return dt / (1.0 + root), root


class _Equilibrium:
    """Residual and tangent of ``P r(x; S) - F / a`` for a history ``S`` per link."""

    def __init__(self, asm: Assembly, tol: float, max_iter: int) -> None:
        self.asm = asm
        self.kern = asm.kernels
        self.dim = asm.dim
        self.tol, self.max_iter = tol, max_iter
        nl, dim = asm.n_links, asm.dim
        link = np.repeat(np.arange(nl), dim * dim)
        ij = np.tile(np.arange(dim * dim), nl)
        # block-diagonal dr/dd: row link*dim + i, column link*dim + j
        self._rows = link * dim + ij // dim
        self._cols = link * dim + ij % dim
        self._order = ij * nl + link  # kernel output is component-major
        self.P = asm.scatter_free.tocsr()
        self.PT = self.P.T.tocsr()
        # under load groups every group's force is scaled (displacement groups have none)
        self.force = asm.scene.control == "force" or asm.groups is not None
        self.weights = None  # per-link a_j (several kernels), or None: one a_j
        self._lu_const = None
        self._lu_weights = None
        self.stats = NewtonCounts()

    def args(self, u: np.ndarray, S: np.ndarray) -> list[np.ndarray]:
        U = u.reshape(self.asm.n_nodes, self.dim)
        d = U[self.asm.b] - U[self.asm.a]
        return [*d.T, *self.asm.D, S]

    def residual(self, x, S, value, inv_a):
        self.stats.residual_evals += 1
        u = self.asm.displacements(x, value)
        sigma, *force = self.kern.residual(*self.args(u, S))
        if self.weights is not None:
            R = self.P @ (np.column_stack(force) * self.weights[:, None]).reshape(-1)
        else:
            R = self.P @ np.column_stack(force).reshape(-1)
        if self.force:
            self.asm.subtract_load(R, value * inv_a)
        return R

    def _lu(self, x, S, value):
        if self.kern.constant_stiffness and self._lu_const is not None and (
                self.weights is None or np.array_equal(self.weights, self._lu_weights)):
            return self._lu_const
        parts = self.kern.jacobian(*self.args(self.asm.displacements(x, value), S))
        data = np.concatenate([np.ravel(p) for p in parts[: self.dim * self.dim]])
        nd = self.asm.n_links * self.dim
        data = data[self._order]
        if self.weights is not None:
            data = data * np.repeat(self.weights, self.dim * self.dim)
        Kd = sps.csr_matrix((data, (self._rows, self._cols)), shape=(nd, nd))
        lu = spla.splu((self.P @ Kd @ self.PT).tocsc())
        self.stats.factorizations += 1
        if self.kern.constant_stiffness:
            self._lu_const = lu
            self._lu_weights = None if self.weights is None else self.weights.copy()
        return lu

    def solve(self, x0, S, value, inv_a, t, scale):
        """:func:`~.newton.damped_newton`; returns the free displacements."""
        r_ref = self.asm.force_scale(value * inv_a) if self.force else 0.0
        return damped_newton(lambda x: self.residual(x, S, value, inv_a),
                             lambda x: self._lu(x, S, value), x0, t, tol=self.tol, scale=scale,
                             r_ref=r_ref, counts=self.stats, max_iter=self.max_iter,
                             who="Volterra Newton",
                             diagnose=lambda x: raise_if_mechanism(self.asm, x, S[:, None],
                                                                   value, t))


def check_options(scene: Scene, dt, kernel, grid: str, ratio, newton_tol, max_newton):
    """Validate the Volterra options (before any work); returns them normalised."""
    if dt is None:
        raise ValueError("method 'volterra' needs a step: pass dt=<float>")
    dt = check_positive("dt", dt)
    if dt > scene.t_end:
        raise ValueError(f"dt must not exceed t_end={scene.t_end:g}, got {dt:g}")
    grid = check_choice("grid", grid, GRIDS)
    if grid == "uniform":
        if ratio is not None:
            raise ValueError("ratio applies to grid='geometric' only")
        ratio = 1.0
    else:
        ratio = 1.05 if ratio is None else check_finite("ratio", ratio)
        if not 1.0 <= ratio <= 10.0:
            raise ValueError(f"ratio must lie in [1, 10], got {ratio!r}")
    if not scene.uniform:
        if kernel is not None:
            raise ValueError("kernel: a multi-material scene relaxes with each link's own "
                             "Prony kernel; a user kernel applies to one-material scenes")
        g = LinkKernels(scene.materials, scene.net.n_links)
    else:
        g = check_kernel(PronyKernel(scene.spec) if kernel is None else kernel, scene.t_end)
    newton_tol = check_positive("newton_tol", newton_tol)
    if isinstance(max_newton, bool) or not isinstance(max_newton, (int, np.integer)) \
            or max_newton < 1:
        raise ValueError(f"max_newton must be an integer >= 1, got {max_newton!r}")
    return dt, g, grid, ratio, newton_tol, int(max_newton)


def solve_volterra(scene: Scene, t_eval: np.ndarray, dt: float, kernel=None,
                   grid: str = "uniform", ratio: float | None = None,
                   newton_tol: float = 1e-12, max_newton: int = 50,
                   keep: Kept | None = None) -> Solution:
    """Integrate ``scene`` with the extended-trapezoid Volterra scheme.

    Parameters
    ----------
    scene : Scene
    t_eval : ndarray
        Sorted output times in ``[0, t_end]``.  Times off the grid are linearly
        interpolated within their load piece (second order, but the error then
        depends on the position in the step; for Richardson extrapolation choose
        output times on the coarsest grid).
    dt : float
        Step (``"uniform"``) or first step after each breakpoint (``"geometric"``);
        ``0 < dt <= t_end``.
    kernel : callable, optional
        Normalised relaxation function ``g(t)`` of float arrays (e.g.
        :class:`kelvinnet.BoxSpectrum`).  ``None``: the scene's Prony spectrum.
        A kernel with ``g(0) != 1`` is divided by ``g(0)``.
    grid : {"uniform", "geometric"}
    ratio : float, optional
        Step growth factor of the geometric grid (default 1.05).
    newton_tol : float
        Newton stops when the update is below ``newton_tol`` times the displacement
        scale (the instantaneous linear response to the load's peak).
    max_newton : int
        Newton iterations allowed per step.
    keep : Kept, optional
        What to keep at the outputs (:func:`kelvinnet.model.keep.resolve_keep`): the
        grid nodes store only the kept nodes' displacements and the kept links' strain
        and stress, and only where a kept output needs them.

    Returns
    -------
    Solution
        ``stats.steps`` counts panels of positive width, ``stats.unknowns`` the free
        displacements; ``stats.extra`` has ``newton_iterations``,
        ``max_newton_iterations``, ``kernel_evals``, ``grid``, ``dt``, ``ratio``,
        ``dt_min`` and ``dt_max``.

    Raises
    ------
    ValueError
        Bad options (naming the parameter), before any work.
    SolverError
        Newton failed; the message names the time and the residual norm, ``reason``
        the cause.

    Notes
    -----
    Cost ``O(n^2 * links)`` time and ``O(n * links)`` memory for ``n`` steps.
    """
    dt, g, grid, ratio, newton_tol, max_newton = check_options(
        scene, dt, kernel, grid, ratio, newton_tol, max_newton)
    wall0 = time.perf_counter()
    pieces = scene_pieces(scene)
    grids = time_grid(pieces, dt, grid, ratio)
    n_nodes = 1 + sum(tg.size for tg in grids)  # node 0 is the state at t = 0-
    # The history (one sigma increment per grid node and link) and the outputs; the
    # threshold is the machine's available memory (InsufficientMemory, a ValueError).
    check_bytes(8.0 * n_nodes * scene.net.n_links
                + estimate_solve(scene, t_eval.size, "volterra", kept=keep).total,
                f"dt={dt:g} ({n_nodes} steps x {scene.net.n_links} links of history)",
                "use a larger dt or grid='geometric'")
    asm = Assembly(scene)
    method = _Volterra(asm, g, grids, _Equilibrium(asm, newton_tol, max_newton),
                       dict(grid=grid, dt=dt, ratio=ratio))
    return Driver(asm, t_eval, wall0, kept=keep).run(method)


class _Volterra(Method):
    """The extended-trapezoid scheme, one piece's grid at a time; the history of every
    panel since ``t = 0`` is kept across pieces."""

    name = label = "volterra"

    def __init__(self, asm: Assembly, g, grids: list[np.ndarray], eq: _Equilibrium,
                 options: dict) -> None:
        self.g, self.grids, self.eq, self.options = g, grids, eq, options
        self.u_scale, _ = tolerance_scales(asm)
        n_nodes = 1 + sum(tg.size for tg in grids)  # node 0 is the state at t = 0-
        self.T = np.empty(n_nodes)
        self.T[0] = 0.0
        self.dsig = np.zeros((n_nodes, asm.n_links))  # sigma_e increment of each panel
        self.sig_prev = np.zeros(asm.n_links)
        self.x_prev = np.zeros(asm.n_free)
        self.x_prev2 = None
        self.kernel_evals = 0
        self.j = 0  # the last grid node solved
        self.piece_no = 0
        self.store: dict[int, tuple] = {}

    def unknowns(self, drv: Driver) -> int:
        return drv.asm.n_free  # the history integral leaves only the displacements

    def begin(self, drv: Driver) -> None:
        # Which grid nodes feed which output (linear interpolation inside a piece).
        t_eval = drv.t_eval
        self.lo = lo = np.empty(t_eval.size, dtype=np.int64)
        self.theta = theta = np.zeros(t_eval.size)
        base = 1
        for tg, span in zip(self.grids, drv.spans):
            idx = span.index
            k = np.clip(np.searchsorted(tg, t_eval[idx], side="right") - 1, 0,
                        max(tg.size - 2, 0))
            lo[idx] = base + k
            if tg.size > 1:  # (a closing piece's one node is its own output)
                theta[idx] = (t_eval[idx] - tg[k]) / (tg[k + 1] - tg[k])
            base += tg.size
        theta[np.isclose(theta, 0.0, rtol=0, atol=1e-12)] = 0.0
        self.needed = set(lo.tolist()) | set((lo[theta > 0] + 1).tolist())
        kept = self.kept = drv.kept
        rows = kept.times if (kept.nodes.size or kept.links.size) else kept.times[:0]
        self.needed_fields = set(lo[rows].tolist()) | set((lo[rows][theta[rows] > 0] + 1).tolist())

    def advance(self, drv: Driver, span: Span) -> None:
        asm, eq, g, T, dsig = drv.asm, self.eq, self.g, self.T, self.dsig
        nl = asm.n_links
        tg = self.grids[self.piece_no]
        self.piece_no += 1
        j, sig_prev, x_prev, x_prev2 = self.j, self.sig_prev, self.x_prev, self.x_prev2
        values = np.asarray(span.piece.value(tg), dtype=float)
        grouped = asm.groups is not None
        for k, t in enumerate(tg):
            j += 1
            T[j] = t
            gv = np.asarray(g(t - T[:j]), dtype=float)  # g at every earlier node
            self.kernel_evals += j
            if not np.all(np.isfinite(gv)):
                raise SolverError(f"kernel returned non-finite values at t={t:.9g}", t,
                                  FailureReason.NON_FINITE)
            a = 0.5 * (gv[j - 1] + 1.0)  # one per link when each link has its kernel
            if np.any(a <= 0):
                raise SolverError(f"kernel gives a non-positive current-panel weight "
                                  f"a={np.min(a):.3e} at t={t:.9g}", t, FailureReason.OTHER)
            # sum over finished panels i = 1..j-1 of (g(t - T_{i-1}) + g(t - T_i))/2 dsig_i
            w = 0.5 * (gv[:-1] + gv[1:])
            if j <= 1:
                hist = np.zeros(nl)
            elif gv.ndim == 1:
                hist = w @ dsig[1:j]
            else:
                hist = np.einsum("ik,ik->k", w, dsig[1:j])
            S = sig_prev - hist / a
            if k > 0 and x_prev2 is not None:  # extrapolate inside a piece
                h_now, h_last = t - T[j - 1], T[j - 1] - T[j - 2]
                guess = x_prev + (x_prev - x_prev2) * (h_now / h_last if h_last > 0 else 0)
            else:
                guess = x_prev
            # Trial Newton iterates may overflow a stiffening law; non-finite residuals
            # are handled (backtracking, then a SolverError), so numpy need not warn.
            with np.errstate(over="ignore", invalid="ignore"):
                v = values[k] if grouped else float(values[k])
                if gv.ndim == 1:
                    x = eq.solve(guess, S, v, 1.0 / a, t, self.u_scale)
                else:
                    eq.weights = a
                    x = eq.solve(guess, S, v, 1.0, t, self.u_scale)
            u = asm.displacements(x, v)
            args = eq.args(u, S)
            sigma, *force = asm.kernels.residual(*args)
            dsig[j] = sigma - sig_prev
            if j in self.needed:
                r = (np.asarray(a)[..., None] * np.column_stack(force)).reshape(-1)
                react = asm.held_scatter @ r
                if grouped:  # every group's, whatever fields are kept
                    resp = asm.group_responses(u[None], react[None])[0]
                elif drv.scene.control == "force":
                    resp = float(asm.response_weights @ u)
                else:
                    resp = float(asm.response_weights @ (asm.scatter_full @ r))
                self.store[j] = (*self._fields_at(drv, j, args, u, a, sigma, S), resp,
                                 v, react)
            sig_prev = np.asarray(sigma, dtype=float).copy()
            x_prev2 = x_prev if k > 0 else None
            x_prev = x
        self.j, self.sig_prev, self.x_prev, self.x_prev2 = j, sig_prev, x_prev, x_prev2

    def _fields_at(self, drv: Driver, j: int, args, u, a: float, sigma, S) -> tuple:
        """The kept parts of ``(displacement, strain, stress)`` at grid node ``j``
        (``None`` where nothing of them is needed there)."""
        kept, asm = self.kept, drv.asm
        if j not in self.needed_fields:
            return None, None, None
        e = stress = None
        if kept.links.size:
            (e,) = asm.kernels.strain(*args)
            e, stress = np.array(e, dtype=float), a * (sigma - S)
            if not kept.full:
                e, stress = e[kept.links], stress[kept.links]
        if not kept.nodes.size:
            u = None
        elif not kept.full:
            u = u.reshape(asm.n_nodes, asm.dim)[kept.nodes].reshape(-1)
        return u, e, stress

    def finish(self, drv: Driver) -> None:
        c, n = drv.tally, self.eq.stats
        # A step is a panel of positive width; the zero-width panel at each piece's
        # start (the jump) is a restart.
        c.steps = sum(tg.size - 1 for tg in self.grids)
        c.residual_evals = n.residual_evals
        c.jacobian_evals = c.factorizations = n.factorizations
        widths = np.diff(np.concatenate(self.grids)) if self.grids else np.zeros(0)
        widths = widths[widths > 0]
        c.extra.update(self.options, newton_iterations=n.iterations,
                       max_newton_iterations=n.max_iterations, kernel_evals=self.kernel_evals,
                       dt_min=float(widths.min()), dt_max=float(widths.max()))

    def fields(self, drv: Driver) -> dict:
        """The fields at each output, linearly interpolated between the grid nodes that
        bracket it (the scheme's own values, not recomputed from a state)."""
        store, lo, theta, asm, n = self.store, self.lo, self.theta, drv.asm, drv.t_eval.size
        kept = self.kept

        def field(i, parts):
            lo_f, th = store[lo[i]], theta[i]
            if th == 0.0:
                return tuple(lo_f[p] for p in parts)
            hi_f = store[lo[i] + 1]
            return tuple((1 - th) * np.asarray(lo_f[p]) + th * np.asarray(hi_f[p])
                         for p in parts)

        scalars = [field(i, (3, 4, 5)) for i in range(n)]
        rows = kept.times
        with_nodes, with_links = kept.nodes.size > 0, kept.links.size > 0
        parts = (0,) * with_nodes + (1, 2) * with_links
        got = [field(i, parts) for i in rows] if parts else []
        m = rows.size
        disp = strain = stress = None
        if with_nodes:
            disp = np.array([r[0] for r in got]).reshape(m, kept.nodes.size, asm.dim)
        if with_links:
            strain = np.array([r[-2] for r in got]).reshape(m, kept.links.size)
            stress = np.array([r[-1] for r in got]).reshape(m, kept.links.size)
        plan = drv.outputs
        out = dict(
            response=np.array([r[0] for r in scalars]),
            reactions=np.array([r[2] for r in scalars]).reshape(n, asm.held_dofs.size),
            reaction_dofs=asm.reaction_dofs,
            displacement=plan.publish("displacement", disp),
            strain=plan.publish("strain", strain), stress=plan.publish("stress", stress),
            load=np.array([r[1] for r in scalars]),
        )
        if asm.groups is not None:
            out["responses"] = out["response"].reshape(n, -1)
            out["response"] = np.ascontiguousarray(out["responses"][:, 0])
        else:
            out["responses"] = out["response"][:, None]
        return out
