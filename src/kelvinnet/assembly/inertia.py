"""The mass and damping rows of the DAE (DESIGN.md 9.3), outside the printed link loop.

State ``y = [x_free, Q, v]``: the velocities ``v`` of the massed free degrees of
freedom come last.  On a massed dof ``i`` (velocity ``v_j``)

    row i :  m_i v_j' + c_i v_j + f_int,i - F_i     (the equation of motion)
    row j :  x_i' - v_j                              (the kinematic relation)

both differential; on a massless damped dof the equilibrium row gains ``c_i x_i'``
(a dashpot to ground: differential, first order, no velocity unknown); every other
free dof keeps today's algebraic equilibrium row.  The equation of motion sits in the
row of ``x_i``, where the link loop accumulates ``f_int``, so that loop is untouched
and the Newton matrix keeps the displacement block ``dR_x/dx = K`` in place; the new
entries are ``cj m_i + c_i`` at (i, j), ``cj`` at (j, i), ``-1`` at (j, j), and
``cj c_i`` on the diagonal of a massless damped dof.
"""

from __future__ import annotations

import numpy as np

__all__ = ["Inertia"]


class Inertia:
    """Which free dofs carry mass or damping, and their rows of ``R`` and ``J``.

    Parameters
    ----------
    mass, damping : ndarray or None
        Per node (the scene's, validated by :func:`kelvinnet.model.inertia.nodal_values`).
    free_dofs : ndarray
        Global dof index (``node * dim + axis``) of each free displacement.
    dim : int
    v_start : int
        Index in ``y`` of the first velocity (``n_free + n_q``).
    """

    def __init__(self, mass: np.ndarray | None, damping: np.ndarray | None,
                 free_dofs: np.ndarray, dim: int, v_start: int) -> None:
        node = free_dofs // dim
        m = np.zeros(free_dofs.size) if mass is None else np.asarray(mass, float)[node]
        c = np.zeros(free_dofs.size) if damping is None else np.asarray(damping, float)[node]
        #: free-displacement indices of the massed dofs, each with a velocity unknown
        self.massed = np.flatnonzero(m > 0)
        self.m, self.c_massed = m[self.massed], c[self.massed]
        #: free-displacement indices of the massless damped dofs (first-order rows)
        self.damped = np.flatnonzero((m == 0) & (c > 0))
        self.c_damped = c[self.damped]
        #: the massless undamped dofs: IDA's algebraic unknowns
        self.algebraic = np.flatnonzero((m == 0) & (c == 0))
        #: every free displacement whose row is differential (held at a restart)
        self.differential = np.flatnonzero((m > 0) | (c > 0))
        self.n_v = int(self.massed.size)
        self.v_rows = v_start + np.arange(self.n_v)
        self.v_start = v_start

    def velocities(self, y: np.ndarray) -> np.ndarray:
        return y[..., self.v_start:]

    def add_residual(self, y: np.ndarray, yp: np.ndarray, out: np.ndarray) -> None:
        """Add the inertia and damping terms to ``out`` (rows of ``x`` already hold
        ``f_int - F``) and fill the kinematic rows."""
        i, j = self.massed, self.v_rows
        if i.size:
            v = y[self.v_start:]
            out[i] += self.m * yp[self.v_start:] + self.c_massed * v
            out[j] = yp[i] - v
        if self.damped.size:
            out[self.damped] += self.c_damped * yp[self.damped]

    def jacobian_entries(self, one_idx: int, cj_idx: int):
        """``(row, col, V index, coefficient)`` of the new Newton-matrix entries, in the
        form of :meth:`kelvinnet.assembly.Assembly._jacobian_map` (``V[one_idx] = 1``,
        ``V[cj_idx] = cj``)."""
        i, j = self.massed, self.v_rows
        one, cj = np.full(i.size, one_idx), np.full(i.size, cj_idx)
        yield i, j, cj, self.m                       # cj m on the equation of motion
        yield i, j, one, self.c_massed               # + c
        yield j, i, cj, np.ones(i.size)              # x' in the kinematic row
        yield j, j, one, -np.ones(i.size)            # - v
        d = self.damped
        yield d, d, np.full(d.size, cj_idx), self.c_damped  # cj c on a damped row

    def displacement_diagonal(self, cj: float, n_free: int) -> np.ndarray:
        """What eliminating ``v`` adds to the diagonal of the displacement system:
        ``cj^2 m + cj c`` on a massed dof, ``cj c`` on a massless damped one."""
        diag = np.zeros(n_free)
        diag[self.massed] = cj * (cj * self.m + self.c_massed)
        diag[self.damped] = cj * self.c_damped
        return diag

    def velocity_field(self, V: np.ndarray, free_dofs: np.ndarray,
                       fixed: np.ndarray) -> np.ndarray:
        """``(n_t, n_nodes, dim)`` nodal velocities from the kept velocity unknowns
        ``V`` (``n_t x n_v``): ``v`` on the massed dofs, ``0`` on the clamped ones, and
        NaN on every other dof (massless free or prescribed), which has no velocity
        unknown: its rate is not a state of the model, and a zero there would be false."""
        n_nodes, dim = fixed.shape
        out = np.full((V.shape[0], n_nodes * dim), np.nan)
        out[:, np.flatnonzero(np.asarray(fixed).reshape(-1))] = 0.0
        out[:, free_dofs[self.massed]] = V
        return out.reshape(V.shape[0], n_nodes, dim)
