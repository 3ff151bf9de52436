"""Newton solvers for the nodal equilibrium ``R_x(x; Q, value) = 0``.

One damped Newton (:func:`damped_newton`: a full Newton step from a fresh tangent, or
with ``keep`` a chord step with a kept one, then Armijo backtracking, which keeps large
load jumps on stiffening laws in range) serves the consistent restart of IDA at every
breakpoint (:func:`equilibrium`; the chord iteration where the tangent changes with the
state, :func:`kelvinnet.solvers.ida.restart_keep`) and each step of the Volterra
reference; its counters are one :class:`NewtonCounts`.

The peers use :class:`ModifiedNewton` instead: FE codes (FEBio, Abaqus) keep a
factorized tangent across iterations and steps and refactor only when the iteration
stops contracting, which is the per-step cost model of the fixed-step recursion and
keeps the inner solve of the reduced ODE cheap.  When the kernels have constant
stiffness the residual is affine in ``x`` and one solve with the once-factorized
tangent is exact.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..assembly import Assembly
from ..assembly.factor import MECHANISM_RATIO, SingularMatrix, weakest_motion
from ..errors import FailureReason, SolverError

__all__ = ["NewtonCounts", "damped_newton", "equilibrium", "tangent_lu", "ModifiedNewton"]


@dataclass
class NewtonCounts:
    """What the Newton solves of one run did."""

    iterations: int = 0
    max_iterations: int = 0  #: most iterations one solve took
    factorizations: int = 0
    residual_evals: int = 0

    def add(self, other: NewtonCounts) -> None:
        """Count what ``other`` counted, as if those solves had counted here."""
        self.iterations += other.iterations
        self.max_iterations = max(self.max_iterations, other.max_iterations)
        self.factorizations += other.factorizations
        self.residual_evals += other.residual_evals


def stiffness(asm: Assembly, x: np.ndarray, Q: np.ndarray, value: float):
    """Tangent stiffness ``dR_x/dx`` (CSC) at ``(x, Q)``."""
    return asm.displacement_matrix(tangent_parts(asm, x, Q, value))


def tangent_parts(asm: Assembly, x: np.ndarray, Q: np.ndarray, value: float) -> list[np.ndarray]:
    """The link Jacobian (:meth:`Assembly.link_jacobian`) that :func:`stiffness` assembles."""
    return asm.link_jacobian(np.concatenate([x, Q.reshape(-1)]), value)


def _factorize_tangent(asm: Assembly, x: np.ndarray, Q: np.ndarray, value: float):
    """``asm.factorize(stiffness(asm, x, Q, value))``, from the matrix's data alone."""
    return asm.factorize_data(asm.displacement_data(tangent_parts(asm, x, Q, value)))


def mechanism_hint(asm: Assembly, motion: np.ndarray, limit: int = 6) -> str:
    """Which free degrees of freedom carry the motion ``motion`` (one entry per free
    displacement): the nodes where it is largest, and how many take part."""
    big = np.flatnonzero(np.abs(motion) >= 0.5 * np.max(np.abs(motion)))
    big = big[np.argsort(-np.abs(motion[big]), kind="stable")]
    dofs = asm.free_dofs[big]
    axes = "xyz"
    names = [f"node {d // asm.dim}" + (f" {axes[d % asm.dim]}" if asm.dim > 1 else "")
             for d in dofs[:limit]]
    more = f" and {dofs.size - limit} more" if dofs.size > limit else ""
    return (f"the motion it cannot resist moves {dofs.size} free degree(s) of freedom: "
            f"{', '.join(names)}{more}")


def singular_tangent_error(asm: Assembly, t: float, motion: np.ndarray, ratio: float,
                           where: str = "") -> SolverError:
    """The :class:`SolverError` for a tangent stiffness singular at ``t``."""
    return SolverError(
        f"{where}singular tangent stiffness at t={t:.9g} (|K v| = {ratio:.1e} |K| for its "
        "weakest motion v): the network is a mechanism there, able to move without "
        f"straining any link (missing supports or links); {mechanism_hint(asm, motion)}",
        t, reason=FailureReason.SINGULAR)


def tangent_lu(asm: Assembly, x: np.ndarray, Q: np.ndarray, value: float,
               counts: NewtonCounts | None = None, t: float = 0.0):
    """LU of the tangent stiffness at ``(x, Q)``; for affine links the assembly's one
    constant factorization (counted once, when it is made).  A singular tangent is a
    :class:`SolverError` (reason ``SINGULAR``) at ``t`` naming the weakest motion."""
    try:
        return _tangent_lu(asm, x, Q, value, counts)
    except SingularMatrix as exc:
        raise singular_tangent_error(asm, t, exc.motion, exc.ratio) from None


def _tangent_lu(asm, x, Q, value, counts):
    if asm.kernels.constant_stiffness:
        made = "constant_tangent_lu" not in asm.__dict__
        lu = asm.constant_tangent_lu
    else:
        made, lu = True, _factorized_tangent(asm, x, Q, value)
    if counts is not None and made:
        counts.factorizations += 1
    return lu


def _factorized_tangent(asm, x, Q, value):
    """``asm.factorize(stiffness(asm, x, Q, value))``.  An assembly kept for the next
    solve of its scene (:meth:`Assembly.shared`) remembers those at rest (``Q = 0``) by
    their exact inputs: every solve of a scene starts from rest, so its tolerance
    scales factorize the same tangent whatever the tolerance or the outputs, and so
    does its first restart where IDA does not remember that restart's state
    (``restart_memo``: :func:`kelvinnet.solvers.ida._restart`).  (Tangents at a later
    restart depend on the solve; they are not kept.)  The count stays the Newton's (a
    remembered tangent is counted as the solve's factorization, as in a first solve),
    and the factorization is the same, bit for bit."""
    memo = asm.__dict__.get("tangent_memo")
    if memo is None or np.any(Q):
        return _factorize_tangent(asm, x, Q, value)
    key = (np.ascontiguousarray(x, dtype=float).tobytes(),
           np.ascontiguousarray(Q, dtype=float).tobytes(),
           np.ascontiguousarray(value, dtype=float).tobytes())
    lu = memo.get(key)
    if lu is None:
        lu = _factorize_tangent(asm, x, Q, value)
        memo.put(key, lu)
    return lu


def damped_newton(residual: Callable[[np.ndarray], np.ndarray], factor: Callable, x0: np.ndarray,
                  t: float, *, tol: float, scale: float, r_ref: float, counts: NewtonCounts,
                  max_iter: int, who: str = "Newton",
                  diagnose: Callable[[np.ndarray], None] | None = None,
                  keep: float = 0.0, return_tangent: bool = False,
                  dx0: np.ndarray | None = None):
    """Solve ``residual(x) = 0`` by Newton with backtracking.

    Parameters
    ----------
    residual : callable
        ``x -> R(x)``.
    factor : callable
        ``x -> lu`` with ``lu.solve(b)``: the tangent at ``x``; a ``RuntimeError`` means
        it is exactly singular.
    x0 : ndarray
        Initial guess.
    t : float
        Model time, for the error message.
    tol : float
        Converged when the update is below ``tol * max(|x|, scale)``.
    scale : float
        Displacement floor of that test: the solution may be (near) zero, e.g. after
        a prescribed displacement is released, where a purely relative test fails.
    r_ref : float
        Residual scale (the load's): the residual ``1e-15`` below ``max(|R(x0)|,
        r_ref)`` is converged, and so is one ``1e-10`` below it with no descent left
        (the round-off floor of the link-force sums).
    counts : NewtonCounts
    max_iter : int
    who : str
        Names the solver in error messages.
    diagnose : callable, optional
        ``x -> None``, called before a non-finite update or non-convergence is raised;
        it may raise a more telling :class:`SolverError` (a mechanism, say).
    keep : float
        ``0`` (default): a fresh tangent at every iterate (Newton).  ``0 < keep < 1``:
        the tangent is kept while it contracts, each update at most ``keep`` times the
        previous one, and refactorized at the current iterate when an update is larger,
        not finite, or fails the first (full-step) Armijo test (a chord iteration: for
        tangents whose factorization costs many solves and residuals).
    return_tangent : bool
        Return ``(x, lu, contraction)``: also the last factorized tangent (at an iterate
        before the last update; ``None`` when none was factorized) and the ratio of the
        last update to the one before, both made with it (how fast a solve with it
        refines; ``nan`` when the last update came from a fresh tangent).
    dx0 : ndarray, optional
        The first update, already known (the tangent at ``x0`` solved with
        ``-residual(x0)``): the first iteration factorizes nothing.

    Raises
    ------
    SolverError
        Singular tangent, non-finite update, or no convergence (``reason`` says which).
    """
    if not 0.0 <= keep < 1.0:
        raise ValueError(f"keep: expected a number in [0, 1), got {keep!r}")
    x = np.array(x0, dtype=float)
    if x.size == 0:
        return (x, None, np.nan) if return_tangent else x
    R = residual(x)
    norm = float(np.linalg.norm(R, np.inf))
    r_ref = max(norm, r_ref)

    def tangent(x):
        try:
            return factor(x)
        except SolverError:  # already says what is singular and where
            raise
        except RuntimeError as exc:  # exactly singular tangent
            raise SolverError(f"{who} at t={t:.9g}: singular tangent stiffness ({exc}); "
                              f"residual norm {norm:.3e}", t, FailureReason.SINGULAR) from None

    def finite(dx, x):
        if not np.all(np.isfinite(dx)):
            if diagnose is not None:
                diagnose(x)
            raise SolverError(f"{who} at t={t:.9g}: non-finite update; residual norm "
                              f"{norm:.3e}", t, FailureReason.NON_FINITE)

    prev_step, contraction = np.inf, np.nan
    lu, fresh = None, False
    for it in range(1, max_iter + 1):
        if norm == 0.0:
            it -= 1
            break
        if it == 1 and dx0 is not None:
            dx, fresh = np.array(dx0, dtype=float), True
        else:
            if lu is None:
                lu, fresh = tangent(x), True
            dx = lu.solve(-R)
            if not fresh and not (np.all(np.isfinite(dx))
                                  and float(np.linalg.norm(dx, np.inf)) <= keep * prev_step):
                # the kept tangent stopped contracting; dropped first, so that a sparse
                # Cholesky refactorizes into its memory (SparseLDLPattern.take_block)
                lu = None
                lu, fresh = tangent(x), True
                dx = lu.solve(-R)
        finite(dx, x)
        step = float(np.linalg.norm(dx, np.inf))
        contraction = np.nan if fresh else step / prev_step
        size = max(scale, float(np.linalg.norm(x, np.inf)))
        # Converged, or at the round-off floor (quadratic convergence would shrink the
        # update far more than twofold), where the residual cannot fall by the Armijo
        # factor and backtracking would shrink a converged step forever: take it.
        if step <= tol * size or (it > 1 and step >= 0.5 * prev_step
                                  and step <= 1e4 * tol * size):
            x = x + dx
            break
        prev_step = step
        lam = 1.0
        while True:  # backtracking keeps large jumps on stiffening laws in range
            x_new = x + lam * dx
            R_new = residual(x_new)
            norm_new = float(np.linalg.norm(R_new, np.inf))
            if np.isfinite(norm_new) and (norm_new <= (1 - 1e-4 * lam) * norm or lam < 1e-3):
                break
            if not fresh:  # a kept tangent's full step does not descend: a fresh one
                lu = None
                lu, fresh = tangent(x), True
                dx = lu.solve(-R)
                finite(dx, x)
                prev_step, contraction = float(np.linalg.norm(dx, np.inf)), np.nan
                continue
            lam *= 0.5
        if lam < 1e-3 and norm <= 1e-10 * r_ref:
            break  # no descent left, the residual 1e10 below the load: round-off
        x, R, norm = x_new, R_new, norm_new
        if keep > 0.0:
            fresh = False
        else:
            lu = None
        if norm <= 1e-15 * r_ref:
            break
    else:
        counts.iterations += max_iter
        if diagnose is not None:
            diagnose(np.array(x0, dtype=float))
        raise SolverError(f"{who} at t={t:.9g} did not converge in {max_iter} iterations; "
                          f"residual norm {norm:.3e}", t, FailureReason.NEWTON)
    counts.iterations += it
    counts.max_iterations = max(counts.max_iterations, it)
    return (x, lu, contraction) if return_tangent else x


def raise_if_mechanism(asm: Assembly, x: np.ndarray, Q: np.ndarray, value: float,
                        t: float) -> None:
    """After a failed Newton solve: if the tangent where it started is singular to
    working precision (a mechanism whose pivots are round-off, not exact zeros), say so.
    ``Q`` may be the arm sums alone (one column), as the fixed-step solvers keep them."""
    if Q.ndim == 2 and Q.shape[1] != asm.N:  # only the sum enters the tangent: spread it
        Q = asm.q_with_sums(Q.sum(axis=1))
    with np.errstate(all="ignore"):
        K = stiffness(asm, x, Q, value)
        if not np.all(np.isfinite(K.data)):
            return
        ratio, motion = weakest_motion(K)
    if ratio < MECHANISM_RATIO:
        raise singular_tangent_error(asm, t, motion, ratio, where="Newton failed: ")


def equilibrium(asm: Assembly, x0: np.ndarray, Q: np.ndarray, value: float, t: float,
                counts: NewtonCounts | None = None, max_iter: int = 50,
                keep: float = 0.0, return_tangent: bool = False,
                dx0: np.ndarray | None = None):
    """The free displacements in equilibrium with ``(Q, value)``, by :func:`damped_newton`
    from ``x0`` to round-off (update below ``1e-13`` of the displacement scale); ``keep``
    ``return_tangent`` and ``dx0`` as there."""
    counts = NewtonCounts() if counts is None else counts

    def residual(x):
        counts.residual_evals += 1
        return asm.equilibrium_residual(x, Q, value)

    r_ref = asm.force_scale(value)
    return damped_newton(residual, lambda x: tangent_lu(asm, x, Q, value, counts, t=t), x0, t,
                         tol=1e-13, scale=max(float(np.linalg.norm(x0, np.inf)), 1e-300),
                         r_ref=r_ref, counts=counts, max_iter=max_iter,
                         diagnose=lambda x: raise_if_mechanism(asm, x, Q, value, t), keep=keep,
                         return_tangent=return_tangent, dx0=dx0)


class ModifiedNewton:
    """Solve ``R_x(x; S, value) = 0`` with a per-link stress sum ``S``, keeping the LU
    while Newton contracts.

    Parameters
    ----------
    asm : Assembly
    u_scale : float
        Typical displacement; the iteration stops when the update is below
        ``tol * max(|x|, u_scale)``.
    tol : float
        Relative update tolerance (well below any discretization error studied).
    max_iter : int
        Iterations per solve before giving up.
    """

    #: contraction ratio above which a kept (stale) factorization is renewed
    RENEW_RATIO = 0.03

    def __init__(self, asm: Assembly, u_scale: float, tol: float = 1e-12,
                 max_iter: int = 40) -> None:
        self.asm = asm
        self.u_scale = float(u_scale) or 1.0
        self.tol = tol
        self.max_iter = max_iter
        self.affine = asm.kernels.constant_stiffness
        self.lu = None
        self._verified = False
        self.count = NewtonCounts()

    def _q_for_tangent(self, S: np.ndarray) -> np.ndarray:
        N = self.asm.N
        if N == 0:
            return np.zeros((self.asm.n_links, 0))
        return np.repeat(S[:, None] / N, N, axis=1)

    def _factor(self, x: np.ndarray, S: np.ndarray, value: float, t: float) -> None:
        try:
            self.lu = tangent_lu(self.asm, x, self._q_for_tangent(S), value)
        except RuntimeError as exc:
            raise SolverError(f"Newton at t={t:.9g}: singular tangent stiffness ({exc})", t,
                              FailureReason.SINGULAR) from None
        self.count.factorizations += 1

    def _verify(self, x: np.ndarray, R: np.ndarray, S: np.ndarray, value: float,
                t: float) -> None:
        """Once per solve, the first exact step's residual: a tangent singular to working
        precision (a mechanism in general position, whose pivots are round-off) leaves
        one of the order of the right side, where an exact solve leaves round-off."""
        self._verified = True
        left = self.residual(x, S, value)
        if np.linalg.norm(left, np.inf) > 1e-6 * np.linalg.norm(R, np.inf):
            raise_if_mechanism(self.asm, x, S[:, None], value, t)
            raise SolverError(f"Newton at t={t:.9g}: the linear solve left a residual "
                              f"{np.linalg.norm(left, np.inf):.3e} (right side "
                              f"{np.linalg.norm(R, np.inf):.3e}): the tangent is "
                              "ill-conditioned", t, reason=FailureReason.SINGULAR)

    def residual(self, x: np.ndarray, S: np.ndarray, value: float) -> np.ndarray:
        self.count.residual_evals += 1
        return self.asm.equilibrium_residual(x, S[:, None], value)

    def solve_affine_many(self, S: np.ndarray, values: np.ndarray, t: float) -> np.ndarray:
        """Affine links only: the equilibrium displacements for many ``(S, value)`` rows
        at once (one triangular solve with a matrix right side, as a user would
        reconstruct the outputs of an ODE solve)."""
        assert self.affine
        n = values.shape[0]
        if self.asm.n_free == 0 or n == 0:
            return np.zeros((n, self.asm.n_free))
        zero = np.zeros(self.asm.n_free)
        # one float per row, or one number per load group
        value = (lambda k: values[k]) if values.ndim > 1 else (lambda k: float(values[k]))
        if self.lu is None:
            self._factor(zero, S[0], value(0), t)
        R = np.stack([self.residual(zero, S[k], value(k)) for k in range(n)], axis=1)
        self.count.iterations += n
        return self.lu.solve(-R).T

    def solve(self, x0: np.ndarray, S: np.ndarray, value: float, t: float) -> np.ndarray:
        """Equilibrium displacements from the initial guess ``x0``."""
        x = np.array(x0, dtype=float)
        if self.asm.n_free == 0:
            return x
        R = self.residual(x, S, value)
        if self.lu is None:
            self._factor(x, S, value, t)
        if self.affine:  # constant tangent: the Newton step is exact
            self.count.iterations += 1
            x = x + self.lu.solve(-R)
            if not self._verified and np.any(R):
                self._verify(x, R, S, value, t)
            return x
        prev = np.inf
        for _ in range(self.max_iter):
            dx = self.lu.solve(-R)
            self.count.iterations += 1
            if not np.all(np.isfinite(dx)):
                raise SolverError(f"Newton at t={t:.9g}: non-finite update", t,
                                  FailureReason.NON_FINITE)
            nd = float(np.linalg.norm(dx, np.inf))
            scale = max(float(np.linalg.norm(x, np.inf)), self.u_scale)
            if nd > self.RENEW_RATIO * prev:
                if nd >= 0.5 * prev and nd <= 1e-9 * scale:
                    return x + dx  # stagnation at the round-off floor
                # The tangent (kept, or from a far iterate) no longer contracts fast:
                # renew it at the current iterate (prev = inf after a renewal, so a
                # renewal is always followed by at least one step with it).
                self._factor(x, S, value, t)
                prev = np.inf
                continue
            x += dx
            if nd <= self.tol * scale:
                return x
            prev = nd
            R = self.residual(x, S, value)
        raise_if_mechanism(self.asm, x0, S[:, None], value, t)
        raise SolverError(f"Newton at t={t:.9g} did not converge in {self.max_iter} iterations "
                          f"(last update {nd:.3e})", t, FailureReason.NEWTON)
