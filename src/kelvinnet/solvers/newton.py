"""Modified Newton for the nodal equilibrium, shared by the benchmark peers.

FE codes (FEBio, Abaqus) keep a factorized tangent across iterations and steps and
refactor only when the iteration stops contracting: that is the per-step cost model
of the fixed-step recursion, and it keeps the inner solve of the reduced ODE cheap.

The equilibrium solved is ``R_x(x; S, value) = 0`` with a per-link internal stress
sum ``S`` (passed as an ``(n_links, 1)`` array, since the kernels only see sums).
When the kernels have constant stiffness the residual is affine in ``x`` and one
solve with the (once factorized) tangent is exact.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..assembly import Assembly
from ..solution import SolverError
from ..errors import FailureReason
from .common import raise_if_mechanism, tangent_lu

__all__ = ["ModifiedNewton", "NewtonCounters"]


@dataclass
class NewtonCounters:
    residual_evals: int = 0
    iterations: int = 0
    factorizations: int = 0


class ModifiedNewton:
    """Solve ``R_x(x; S, value) = 0``, keeping the LU while Newton contracts.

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
        self.count = NewtonCounters()

    def _q_for_tangent(self, S: np.ndarray) -> np.ndarray:
        N = self.asm.N
        if N == 0:
            return np.zeros((self.asm.n_links, 0))
        return np.repeat(S[:, None] / N, N, axis=1)

    def _factor(self, x: np.ndarray, S: np.ndarray, value: float, t: float) -> None:
        try:
            self.lu = tangent_lu(self.asm, x, self._q_for_tangent(S), value)
        except RuntimeError as exc:
            raise SolverError(f"Newton at t={t:.9g}: singular tangent stiffness ({exc})", t) from None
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
        n = values.size
        if self.asm.n_free == 0 or n == 0:
            return np.zeros((n, self.asm.n_free))
        zero = np.zeros(self.asm.n_free)
        if self.lu is None:
            self._factor(zero, S[0], float(values[0]), t)
        R = np.stack([self.residual(zero, S[k], float(values[k])) for k in range(n)], axis=1)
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
                raise SolverError(f"Newton at t={t:.9g}: non-finite update", t)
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
                          f"(last update {nd:.3e})", t, reason=FailureReason.NEWTON)
