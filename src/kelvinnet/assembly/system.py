"""Global residual, CSC sparsity pattern and Jacobian scatter for a scene.

Unknowns ``y = [x_free, Q]``: the free nodal displacements, then ``N`` internal
variables per link (link-major); a scene with mass appends the velocities of its massed
dofs, ``y = [x_free, Q, v]`` (their rows: :mod:`kelvinnet.assembly.inertia`).  Residuals

    R_x = sum_k r_k - F(t)                        (algebraic)
    R_Q = tau_n Q_n' + Q_n - gamma_n sigma_e(e)   (differential)

The Jacobian ``dR/dy + cj dR/dy'`` is never built dense or as COO at run time: the
kernel outputs of all links are stacked into one vector ``V`` (plus the two scalars
``1`` and ``cj``), and a sparse *scatter matrix* ``P`` built once maps ``V`` to the
CSC data array, signs, ``gamma_n`` and ``tau_n`` folded into its entries.
"""

from __future__ import annotations

from functools import cached_property

import numpy as np
import scipy.sparse as sps

from .factor import DisplacementFactorizer
from .inertia import Inertia
from .memory import output_array
from ..model.scene import Scene
from ..symbolic.expressions import link_kernels

__all__ = ["Assembly"]


class Assembly:
    """Index maps and evaluators for one scene.  Holds no time-dependent state."""

    def __init__(self, scene: Scene) -> None:
        self.scene = scene
        net = scene.net
        self.dim = dim = net.dim
        self.n_nodes, self.n_links = net.n_nodes, net.n_links
        self.taus, self.gammas = scene.arms
        self.N = scene.n_arms
        self._ones_arms = np.ones(self.N)
        self.kernels = link_kernels(scene.strain, scene.energy, scene.spec.modulus, scene.dim)
        a, b = (np.ascontiguousarray(net.links[:, c]) for c in (0, 1))
        self.a, self.b = a, b
        # Reference vectors by component, (dim, n_links): the compiled loops take the
        # array, the numpy kernels its (contiguous) rows.
        self._D = np.ascontiguousarray((net.positions[b] - net.positions[a]).T, dtype=float)
        self.D = list(self._D)

        n_dofs = self.n_nodes * dim
        fixed = net.fixed.reshape(-1).copy()
        direction = net.direction
        axis = int(np.flatnonzero(direction)[0]) if scene.control == "displacement" else -1
        prescribed = np.zeros(n_dofs, dtype=bool)
        if axis >= 0:
            prescribed[net.loaded * dim + axis] = True
        self.prescribed_dofs = np.flatnonzero(prescribed)
        self.prescribed_sign = float(direction[axis]) if axis >= 0 else 0.0
        free = ~(fixed | prescribed)
        self.free_dofs = np.flatnonzero(free)
        self.n_free = int(self.free_dofs.size)
        #: mass and damping rows (None for the overdamped model: today's DAE)
        self.inertia = (Inertia(scene.mass, scene.damping, self.free_dofs, dim,
                                self.n_free + self.n_q) if scene.dynamic else None)
        self.n_v = 0 if self.inertia is None else self.inertia.n_v
        self.n_y = self.n_free + self.n_q + self.n_v
        self.y_of_dof = np.full(n_dofs, -1, dtype=np.int64)
        self.y_of_dof[self.free_dofs] = np.arange(self.n_free)
        self.algebraic_idx = (np.arange(self.n_free) if self.inertia is None
                              else self.inertia.algebraic)

        # Load vector per unit load value (force control) on free dofs.
        fvec = np.zeros(n_dofs)
        if scene.control == "force":
            for c in range(dim):
                fvec[net.loaded * dim + c] += direction[c]
        self.force_vector = fvec[self.free_dofs]
        # Response weights on full dofs (mean displacement or total reaction).
        w = np.zeros(n_dofs)
        for c in range(dim):
            w[net.loaded * dim + c] = direction[c]
        self.response_weights = w / (net.loaded.size if scene.control == "force" else 1.0)

        # Link force r (n_links x dim, row-major) -> nodal force on every dof.
        cols = np.arange(self.n_links * dim)
        link_of = cols // dim
        comp = cols % dim
        rows = np.concatenate([b[link_of] * dim + comp, a[link_of] * dim + comp])
        self.scatter_full = sps.csr_matrix(
            (np.concatenate([np.ones(cols.size), -np.ones(cols.size)]),
             (rows, np.concatenate([cols, cols]))), shape=(n_dofs, cols.size))
        self.scatter_free = self.scatter_full[self.free_dofs]
        # Its transpose gathers the link relative displacements d = u_b - u_a.
        self.gather_full = self.scatter_full.T.tocsr()

    @property
    def n_q(self) -> int:
        """Number of internal variables ``Q`` in the state."""
        return self.n_links * self.N

    # -- state -> link quantities ---------------------------------------------------
    def displacements(self, y: np.ndarray, prescribed_value: float) -> np.ndarray:
        """Full nodal displacement vector (``n_nodes * dim``) from ``y``."""
        u = np.zeros(self.n_nodes * self.dim)
        u[self.free_dofs] = y[: self.n_free]
        if self.prescribed_dofs.size:
            u[self.prescribed_dofs] = self.prescribed_sign * prescribed_value
        return u

    def link_args(self, u: np.ndarray, Q: np.ndarray) -> list[np.ndarray]:
        """Kernel arguments ``(*d, *D, S)`` for all links."""
        d = (self.gather_full @ u).reshape(self.n_links, self.dim)
        return [*d.T, *self.D, self.arm_sum(Q)]

    def arm_sum(self, Q: np.ndarray) -> np.ndarray:
        """``S = sum_n Q_n`` per link (last axis).  A product with ones: numpy's
        reduction over a short last axis is several times slower, and this runs once
        per callback (docs/developer.md)."""
        if Q.shape[-1] != self.N:  # Newton passes S itself as one column
            return Q.sum(axis=-1)
        return Q @ self._ones_arms

    def split(self, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return y[: self.n_free], y[self.n_free: self.n_free + self.n_q].reshape(self.n_links,
                                                                                 self.N)

    # -- residual -------------------------------------------------------------------
    def residual(self, y: np.ndarray, yp: np.ndarray, value: float, out: np.ndarray) -> None:
        """Fill ``out`` with ``R(y, y')`` at load value ``value``.

        One compiled pass over the links (:func:`kelvinnet.symbolic.loops.residual_loop`,
        printed from the same sympy expressions as the numpy kernels), always on the
        relative displacements ``d = u_b - u_a``, never as one product with the
        (constant, for affine links) Jacobian: the difference of two nearby nodal
        displacements is exact (Sterbenz), while ``K x`` rounds each product of a
        large nodal displacement first.  At long-term creep displacements the product
        form's round-off is many times this loop's and grows with the lattice, and at
        rtol 1e-12 that noise made IDA's steps collapse on the stiff scene S1 (the
        figures are in docs/developer.md).
        """
        self._residual_loop(self.displacements(y, value), y, yp, self.a, self.b, self._D,
                            self.taus, self.gammas, self.y_of_dof, self.n_free, out)
        if self.scene.control == "force":
            out[: self.n_free] -= value * self.force_vector
        if self.inertia is not None:
            self.inertia.add_residual(y, yp, out)

    @cached_property
    def _residual_loop(self):
        from ..symbolic.loops import residual_loop
        return residual_loop(self.kernels.expressions, self.dim)

    def residual_numpy(self, y: np.ndarray, yp: np.ndarray, value: float, out: np.ndarray) -> None:
        """:meth:`residual` from the numpy kernels and sparse scatters: the reference
        that the compiled loop is tested against (slower, same formulas)."""
        _, Q = self.split(y)
        sigma, *force = self.kernels.residual(*self.link_args(self.displacements(y, value), Q))
        r = np.column_stack(force).reshape(-1)
        nf = self.n_free
        out[:nf] = self.scatter_free @ r
        if self.scene.control == "force":
            out[:nf] -= value * self.force_vector
        if self.N:
            _, Qp = self.split(yp)
            out[nf: nf + self.n_q] = (self.taus * Qp + Q - self.gammas * sigma[:, None]).reshape(-1)
        if self.inertia is not None:
            self.inertia.add_residual(y, yp, out)

    def equilibrium_residual(self, x: np.ndarray, Q: np.ndarray, value: float) -> np.ndarray:
        """``R_x`` for free displacements ``x`` at internal variables ``Q`` (any number
        of columns per link: only their sum enters), by the compiled loop."""
        y = np.concatenate([x, np.asarray(Q, dtype=float).reshape(-1)])
        no_arms = np.zeros(Q.shape[1])  # the loop's Q rows come out as Q itself: unused
        out = np.empty(y.size)
        self._residual_loop(self.displacements(y, value), y, y, self.a, self.b, self._D,
                            no_arms, no_arms, self.y_of_dof, self.n_free, out)
        R = out[: self.n_free]
        if self.scene.control == "force":
            R -= value * self.force_vector
        return R

    # -- Jacobian -------------------------------------------------------------------
    @property
    def sparsity(self) -> sps.csc_matrix:
        """CSC pattern of the full Jacobian (int32 indices, sorted), built on first use:
        only the whole-system sparse path and implicit peers need it, and building it
        is not free (docs/developer.md), so the other paths never pay for it."""
        return self._jacobian_map["pattern"]

    @property
    def nnz(self) -> int:
        return self._jacobian_map["nnz"]

    @cached_property
    def _jacobian_map(self) -> dict:
        dim, nl, N, nf = self.dim, self.n_links, self.N, self.n_free
        k = np.arange(nl)
        ends = ((self.a, -1.0), (self.b, 1.0))
        n_stiff = dim * dim
        one_idx = (n_stiff + 2 * dim) * nl  # V = [dr/dd, dr/dS, dsigma/dd, 1, cj]
        cj_idx = one_idx + 1
        rows, cols, vidx, coef = [], [], [], []

        def add(r, c, v, s):
            keep = (r >= 0) & (c >= 0)
            rows.append(r[keep]); cols.append(c[keep])
            vidx.append(np.broadcast_to(v, r.shape)[keep])
            coef.append(np.broadcast_to(s, r.shape)[keep])

        for r, c, v, sgn in self._stiffness_entries():
            add(r, c, v, sgn)
        for node_p, sp_ in ends:
            for i in range(dim):
                row_x = self.y_of_dof[node_p * dim + i]
                for n in range(N):
                    col_q = nf + k * N + n
                    add(row_x, col_q, (n_stiff + i) * nl + k, sp_)
                    add(col_q, row_x, (n_stiff + dim + i) * nl + k, -self.gammas[n] * sp_)
        for n in range(N):
            q = nf + k * N + n
            add(q, q, np.full(nl, one_idx), 1.0)
            add(q, q, np.full(nl, cj_idx), self.taus[n])
        if self.inertia is not None:
            for r, c, v, s in self.inertia.jacobian_entries(one_idx, cj_idx):
                add(r, c, v, s)
        rows, cols = np.concatenate(rows), np.concatenate(cols)
        vidx, coef = np.concatenate(vidx), np.concatenate(coef)
        key = cols * self.n_y + rows
        uniq, inverse = np.unique(key, return_inverse=True)
        nnz = int(uniq.size)
        scatter = sps.csr_matrix((coef, (inverse, vidx)), shape=(nnz, cj_idx + 1))
        pattern = sps.csc_matrix(
            (np.ones(nnz), ((uniq % self.n_y), (uniq // self.n_y))),
            shape=(self.n_y, self.n_y))
        pattern.sort_indices()
        pattern.indices = pattern.indices.astype(np.int32)  # int64 indices segfault IDA
        pattern.indptr = pattern.indptr.astype(np.int32)
        return {"nnz": nnz, "scatter": scatter, "pattern": pattern,
                "cj_column": scatter[:, cj_idx].toarray().ravel()}

    def _stiffness_entries(self):
        """``(row, col, kernel index, sign)`` of every link's ``dr/dd`` block on the free
        displacements: ``+dr/dd`` on (b, b) and (a, a), ``-dr/dd`` across."""
        dim, nl = self.dim, self.n_links
        k = np.arange(nl)
        ends = ((self.a, -1.0), (self.b, 1.0))
        for node_p, sp_ in ends:
            for i in range(dim):
                row = self.y_of_dof[node_p * dim + i]
                for node_q, sq in ends:
                    for j in range(dim):
                        yield row, self.y_of_dof[node_q * dim + j], (i * dim + j) * nl + k, sp_ * sq

    @cached_property
    def _displacement_map(self) -> tuple[sps.csr_matrix, np.ndarray, np.ndarray]:
        """Scatter of per-link ``dim x dim`` blocks into the CSC data of the free
        displacement system (the sparsity of ``K_xx``), built once."""
        rows, cols, vidx, coef = [], [], [], []
        for r, c, v, sgn in self._stiffness_entries():
            keep = (r >= 0) & (c >= 0)
            rows.append(r[keep]); cols.append(c[keep]); vidx.append(v[keep])
            coef.append(np.full(int(keep.sum()), sgn))
        nf = self.n_free
        key = np.concatenate(cols) * nf + np.concatenate(rows)
        uniq, inverse = np.unique(key, return_inverse=True)
        scatter = sps.csr_matrix((np.concatenate(coef), (inverse, np.concatenate(vidx))),
                                 shape=(uniq.size, self.dim * self.dim * self.n_links))
        indices = (uniq % nf).astype(np.int32)
        indptr = np.searchsorted(uniq // nf, np.arange(nf + 1)).astype(np.int32)
        return scatter, indices, indptr

    def link_jacobian(self, y: np.ndarray, value: float) -> list[np.ndarray]:
        """Kernel outputs ``[dr/dd .., dr/dS .., dsigma/dd ..]`` of all links at ``y``."""
        _, Q = self.split(y)
        return self.kernels.jacobian(*self.link_args(self.displacements(y, value), Q))

    def split_link_jacobian(self, parts: list[np.ndarray]) -> tuple[np.ndarray, ...]:
        """``(dr/dd, dr/dS, dsigma/dd)`` from :meth:`link_jacobian`'s flat list, shaped
        ``(dim, dim, nl)``, ``(dim, nl)`` and ``(dim, nl)``."""
        dim = self.dim
        local = np.array(parts[: dim * dim]).reshape(dim, dim, -1)
        return local, np.array(parts[dim * dim: dim * dim + dim]), np.array(parts[dim * dim + dim:])

    def displacement_matrix(self, parts: list[np.ndarray], beta: float = 0.0) -> sps.csc_matrix:
        """``K_xx + beta (dr/dS)(dsigma/dd)^T`` per link, on the free displacements.

        ``beta = 0`` is the tangent stiffness at fixed ``Q`` (Newton); ``beta(cj)`` gives
        the Schur complement of the ``Q`` block (:mod:`kelvinnet.solvers.schur`).
        """
        local, f_dS, sig_dd = self.split_link_jacobian(parts)
        if beta:
            local = local + beta * f_dS[:, None, :] * sig_dd[None, :, :]
        scatter, indices, indptr = self._displacement_map
        nf = self.n_free
        return sps.csc_matrix((scatter @ local.reshape(-1), indices, indptr), shape=(nf, nf))

    @cached_property
    def _factorizer(self) -> DisplacementFactorizer:
        _, indices, indptr = self._displacement_map
        return DisplacementFactorizer(indices, indptr, self.n_free)

    def factorize(self, K: sps.csc_matrix, ldlt: bool = False):
        """Exact factorization of a displacement-system matrix from
        :meth:`displacement_matrix` (banded Cholesky, sparse LDL^T if ``ldlt``, or
        SuperLU: :mod:`kelvinnet.assembly.factor`); ``.solve(b)`` and ``.kind``."""
        return self._factorizer(K, ldlt)

    @cached_property
    def constant_tangent_lu(self):
        """Affine links only: the factorized constant tangent ``K_xx``, factorized once
        per assembly and shared by every Newton solve and the Schur preconditioner."""
        if not self.kernels.constant_stiffness:
            raise ValueError("constant_tangent_lu needs constant link stiffness (linear "
                             "strain, quadratic energy)")
        zero = np.zeros(self.n_y)
        return self.factorize(self.displacement_matrix(self.link_jacobian(zero, 0.0)), ldlt=True)

    def _kernel_vector(self, u: np.ndarray, Q: np.ndarray, cj: float) -> np.ndarray:
        parts = self.kernels.jacobian(*self.link_args(u, Q))
        return np.concatenate([np.ravel(p) for p in parts] + [np.array([1.0, cj])])

    @cached_property
    def _constant_data(self) -> np.ndarray:
        """For constant kernels (linear strain): the Jacobian data at ``cj = 0``."""
        u = np.zeros(self.n_nodes * self.dim)
        return self._jacobian_map["scatter"] @ self._kernel_vector(
            u, np.zeros((self.n_links, self.N)), 0.0)

    def jacobian_data(self, y: np.ndarray, cj: float, value: float) -> np.ndarray:
        """CSC data of ``dR/dy + cj dR/dy'`` in the order of :attr:`sparsity`."""
        if self.kernels.constant_stiffness:
            return self._constant_data + cj * self._jacobian_map["cj_column"]
        _, Q = self.split(y)
        u = self.displacements(y, value)
        return self._jacobian_map["scatter"] @ self._kernel_vector(u, Q, cj)

    def jacobian(self, y: np.ndarray, cj: float, value: float) -> sps.csc_matrix:
        """The Jacobian as a scipy CSC matrix (for Newton solves and tests)."""
        p = self.sparsity
        return sps.csc_matrix((self.jacobian_data(y, cj, value), p.indices.copy(),
                               p.indptr.copy()), shape=(self.n_y, self.n_y))

    # -- derived fields ---------------------------------------------------------------
    def fields(self, Y: np.ndarray, values: np.ndarray) -> dict[str, np.ndarray]:
        """Displacement, strain, stress and response at each row of ``Y`` (one row per
        output time)."""
        Q = Y[:, self.n_free: self.n_free + self.n_q].reshape(Y.shape[0], self.n_links, self.N)
        return self.fields_of(Y[:, : self.n_free], self.arm_sum(Q), values)

    def fields_of(self, X: np.ndarray, S: np.ndarray, values: np.ndarray) -> dict[str, np.ndarray]:
        """:meth:`fields` from what they depend on: the free displacements ``X``
        (``n_t x n_free``) and the arm sums ``S = sum_n Q_n`` (``n_t x n_links``).  A
        solver that keeps only these at its outputs stores a fraction of the state
        (on the 100 x 100 lattice 49k of 197k numbers per output).

        Strain, stress and the reaction come from one compiled pass over times and
        links (:func:`kelvinnet.symbolic.loops.fields_loop`, printed from the sympy
        expressions; the numpy kernels over every link and time were a large share of
        a big solve, docs/developer.md).  The tests check it against a link-by-link
        evaluation."""
        n_t, dim = X.shape[0], self.dim
        U = output_array((n_t, self.n_nodes * dim))
        U[:, self.free_dofs] = X
        if self.prescribed_dofs.size:
            U[:, self.prescribed_dofs] = self.prescribed_sign * np.asarray(values)[:, None]
        strain = output_array((n_t, self.n_links))
        stress = output_array((n_t, self.n_links))
        reaction = np.empty(n_t)
        self._fields_loop(U, np.ascontiguousarray(S, dtype=float), self.a, self.b, self._D,
                          self._reaction_weights, strain, stress, reaction)
        response = U @ self.response_weights if self.scene.control == "force" else reaction
        return {"displacement": U.reshape(n_t, self.n_nodes, dim), "strain": strain,
                "stress": stress, "response": response}

    @cached_property
    def _fields_loop(self):
        from ..symbolic.loops import fields_loop
        return fields_loop(self.kernels.expressions, self.dim)

    @cached_property
    def _reaction_weights(self) -> np.ndarray:
        """``w[b_k, i] - w[a_k, i]`` (``dim x n_links``): link ``k``'s force ``r`` acts
        on node ``b`` and, reversed, on ``a``; its share of the response is ``r . this``."""
        w = self.response_weights.reshape(self.n_nodes, self.dim)
        return np.ascontiguousarray((w[self.b] - w[self.a]).T)
