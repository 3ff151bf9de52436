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

import threading
from collections import OrderedDict
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np

from .csr import CSC, CSR, scipy_sparse
from .factor import DisplacementFactorizer
from .loading import GroupMaps
from .inertia import Inertia
from .memory import output_array, release_free_memory
from ..model.arrays import unique_sorted
from ..model.scene import Scene
from ..symbolic.expressions import link_kernels

if TYPE_CHECKING:
    import scipy.sparse as sps

__all__ = ["Assembly", "SHARED_MAX_UNKNOWNS", "SHARED_SCENES", "TANGENT_MEMO_SIZE",
           "TANGENT_MEMO_MAX_FREE", "RESTART_MEMO_SIZE"]

#: scenes of at most this many unknowns keep their assembly for their next solve
#: (:meth:`Assembly.shared`): on a small scene its set-up (the displacement map, the
#: analysis and factorization of a constant stiffness, the held links) is a large part
#: of a solve, and what it holds is small
SHARED_MAX_UNKNOWNS = 50_000
#: how many scenes keep theirs (the most recently solved)
SHARED_SCENES = 4
_shared: OrderedDict[int, "Assembly"] = OrderedDict()
_shared_lock = threading.Lock()
#: tangent factorizations at rest a kept assembly remembers: the tolerance scales' and
#: the first restart's Newton iterates (two on the 20 x 20 Green lattice; a first
#: restart that the ``restart_memo`` answers factorizes none)
TANGENT_MEMO_SIZE = 8
#: ... when it has at most this many free displacements (each factorization a few
#: hundred kB: the memo holds a few MB)
TANGENT_MEMO_MAX_FREE = 2000
#: consistent states from rest a kept assembly remembers (``restart_memo``; each
#: ``n_free + n_y`` numbers, a few MB at most), one per load value and rate that a piece
#: starts from rest at: every solve of a scene starts from rest
RESTART_MEMO_SIZE = 4
#: the fields place the free displacements into the full ones by slices when the free
#: dofs come in fewer runs of consecutive dofs than this (a lattice's: a few)
FREE_RUNS_MAX = 64


def no_reactions(U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(held_row, reactions)`` for a fields loop over the columns of ``U`` that adds
    no reactions (no column held)."""
    return np.full(U.shape[1], -1, dtype=np.int64), np.zeros((U.shape[0], 0))


class _Memo:
    """The last ``size`` values put, by key (thread-safe)."""

    def __init__(self, size: int) -> None:
        self.size, self._items, self._lock = size, OrderedDict(), threading.Lock()

    def get(self, key):
        with self._lock:
            value = self._items.get(key)
            if value is not None:
                self._items.move_to_end(key)
            return value

    def put(self, key, value) -> None:
        with self._lock:
            self._items[key] = value
            while len(self._items) > self.size:
                self._items.popitem(last=False)

    def __len__(self) -> int:
        return len(self._items)


class Assembly:
    """Index maps and evaluators for one scene.  Holds no time-dependent state.

    ``Assembly(scene)`` of a multi-material scene is a
    :class:`~kelvinnet.assembly.blocks.BlockAssembly` (one block of links per law);
    :attr:`blocks` is ``None`` here, where every link has the scene's one law and ``Q``
    is an ``(n_links, N)`` array.
    """

    blocks = None

    def __new__(cls, scene: Scene):
        if cls is Assembly and not scene.uniform:
            from .blocks import BlockAssembly
            cls = BlockAssembly
        return super().__new__(cls)

    @classmethod
    def shared(cls, scene: Scene) -> Assembly:
        """``Assembly(scene)``, reusing what an earlier solve of the same scene object
        built (scenes are immutable, so every index map, the displacement map, the
        factorizer's analysis and a constant stiffness's factorization are the same).

        The first call returns a new assembly and keeps it, when the scene has at most
        :data:`SHARED_MAX_UNKNOWNS` unknowns, for the :data:`SHARED_SCENES` scenes
        solved last; later calls return a shallow copy of the kept one, sharing its
        arrays and cached properties (what one solve adds to its copy is not seen by
        another, but for the non-affine tangents that :mod:`kelvinnet.solvers.newton`
        remembers in ``tangent_memo``, up to :data:`TANGENT_MEMO_SIZE` of them when the
        scene has at most :data:`TANGENT_MEMO_MAX_FREE` free displacements, and the
        consistent states from rest that :func:`kelvinnet.solvers.ida._restart`
        remembers in ``restart_memo``, up to :data:`RESTART_MEMO_SIZE` of them, and the
        tolerance scales in ``scales_memo``: :func:`kelvinnet.solvers.common.tolerance_scales`).
        Counts stay per solve: the copy holds the constant factorization apart, so the
        first use of it in a solve counts it (:func:`kelvinnet.solvers.newton.tangent_lu`)
        without factorizing again.
        """
        key = id(scene)
        with _shared_lock:
            kept = _shared.get(key)
            if kept is not None and kept.scene is scene:  # (kept holds scene: id unique)
                _shared.move_to_end(key)
                return kept._copy()
        asm = cls(scene)
        if asm.n_y <= SHARED_MAX_UNKNOWNS:
            if asm.n_free <= TANGENT_MEMO_MAX_FREE:
                #: non-affine links' tangent factorizations by their inputs (one store
                #: that every copy shares: solvers.newton)
                asm.tangent_memo = _Memo(TANGENT_MEMO_SIZE)
            #: consistent restarts from rest by their load (solvers.ida)
            asm.restart_memo = _Memo(RESTART_MEMO_SIZE)
            #: the tolerance scales and the zero state's step (solvers.common)
            asm.scales_memo = _Memo(2)
            with _shared_lock:
                _shared[key] = asm
                while len(_shared) > SHARED_SCENES:
                    _shared.popitem(last=False)
        return asm

    def _copy(self) -> Assembly:
        new = object.__new__(type(self))
        state = dict(self.__dict__)
        lu = state.pop("constant_tangent_lu", None)
        if lu is not None:
            state["_kept_constant_tangent_lu"] = lu
        new.__dict__.update(state)
        return new

    def __init__(self, scene: Scene) -> None:
        self.scene = scene
        net = scene.net
        self.dim = dim = net.dim
        self.n_nodes, self.n_links = net.n_nodes, net.n_links
        self._set_laws(scene)
        a, b = (np.ascontiguousarray(net.links[:, c]) for c in (0, 1))
        self.a, self.b = a, b
        # Reference vectors by component, (dim, n_links): the compiled loops take the
        # array, the numpy kernels its (contiguous) rows.
        self._D = np.ascontiguousarray((net.positions[b] - net.positions[a]).T, dtype=float)
        self.D = list(self._D)

        n_dofs = self.n_nodes * dim
        fixed = net.fixed.reshape(-1).copy()
        direction = net.direction
        # Load groups (None: one load on net.loaded along net.direction, today's maps)
        self.groups = scene.groups
        maps = None if self.groups is None else GroupMaps(self.groups, self.n_nodes, dim)
        axis = int(np.flatnonzero(direction)[0]) if scene.control == "displacement" else -1
        prescribed = np.zeros(n_dofs, dtype=bool)
        if maps is not None:
            prescribed[maps.prescribed_dofs] = True
            self.prescribed_group, self.prescribed_coef = maps.prescribed_group, maps.prescribed_coef
            self.prescribed_sign = np.nan  # per dof: prescribed_coef
        elif axis >= 0:
            prescribed[net.loaded * dim + axis] = True
        self.prescribed_dofs = np.flatnonzero(prescribed)
        if maps is None:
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
        #: shape of one load value: () for one load, (n_groups,) for load groups
        self.value_shape = () if maps is None else (len(self.groups),)
        if maps is not None:
            self.force_matrix = np.ascontiguousarray(maps.force_full[self.free_dofs])
            self.group_is_force = maps.is_force
            self.response_matrix = maps.response_matrix
            self.response_weights = maps.response_matrix[:, 0].copy()
            self.force_vector = None  # per group: force_matrix
        # Clamped and prescribed dofs, where sol.reactions reports the internal force.
        self.held_dofs = np.flatnonzero(fixed | prescribed)


    # Link force r (n_links x dim, row-major) -> nodal force on every dof, and its
    # transpose; built on first use (the compiled paths use neither scatter, and on
    # lattice(500, 500) each is 70 MB).
    @cached_property
    def scatter_full(self) -> sps.csr_matrix:
        """Link forces ``r`` (``n_links * dim``, link-major) to every nodal dof."""
        dim, a, b = self.dim, self.a, self.b
        cols = np.arange(self.n_links * dim)
        link_of = cols // dim
        comp = cols % dim
        rows = np.concatenate([b[link_of] * dim + comp, a[link_of] * dim + comp])
        return scipy_sparse().csr_matrix(
            (np.concatenate([np.ones(cols.size), -np.ones(cols.size)]),
             (rows, np.concatenate([cols, cols]))), shape=(self.n_nodes * dim, cols.size))

    @cached_property
    def scatter_free(self) -> sps.csr_matrix:
        """:attr:`scatter_full` on the free dofs."""
        return self.scatter_full[self.free_dofs]

    @cached_property
    def gather_full(self) -> sps.csr_matrix:
        """The transpose of :attr:`scatter_full`, which gathers the link relative
        displacements ``d = u_b - u_a``: row ``k dim + c`` holds ``-1`` at node ``a_k``'s
        component ``c`` and ``+1`` at ``b_k``'s, in column order."""
        dim, nl = self.dim, self.n_links
        ca = (self.a[:, None] * dim + np.arange(dim)).reshape(-1)
        cb = (self.b[:, None] * dim + np.arange(dim)).reshape(-1)
        first = ca < cb
        indices = np.empty(2 * nl * dim, dtype=np.int32 if self.n_nodes * dim < 2**31
                           else np.int64)
        indices[0::2] = np.where(first, ca, cb)
        indices[1::2] = np.where(first, cb, ca)
        data = np.empty(2 * nl * dim)
        data[0::2] = np.where(first, -1.0, 1.0)
        data[1::2] = -data[0::2]
        indptr = np.arange(0, 2 * nl * dim + 1, 2, dtype=indices.dtype)
        return scipy_sparse().csr_matrix((data, indices, indptr),
                                         shape=(nl * dim, self.n_nodes * dim))

    def _set_laws(self, scene: Scene) -> None:
        """The link law: arms, kernels and the number of internal variables ``n_q``."""
        self.taus, self.gammas = scene.arms
        self.N = scene.n_arms
        self._ones_arms = np.ones(self.N)
        self.kernels = link_kernels(scene.strain, scene.energy, scene.spec.modulus, scene.dim)
        self.n_q = self.n_links * self.N

    # -- internal variables (the layout the solvers use through these) ---------------
    def q_zeros(self) -> np.ndarray:
        """``Q = 0`` in this assembly's layout (``n_links x N``)."""
        return np.zeros((self.n_links, self.N))

    def q_rate(self, sigma: np.ndarray, Q: np.ndarray) -> np.ndarray:
        """``Q' = (gamma_n sigma_e - Q_n) / tau_n`` from the link stresses ``sigma``."""
        return (self.gammas * sigma[:, None] - Q) / self.taus

    def q_with_sums(self, S: np.ndarray) -> np.ndarray:
        """A ``Q`` whose arm sums are ``S`` (spread evenly over the arms): only the sum
        enters the tangent stiffness."""
        return np.repeat(S[:, None] / max(self.N, 1), self.N, axis=1)

    def state_sums(self, Y: np.ndarray) -> np.ndarray:
        """Arm sums ``S`` (``... x n_links``) of full states ``Y`` (``... x n_y``)."""
        return self.arm_sum(Y[..., self.n_free: self.n_free + self.n_q].reshape(
            *Y.shape[:-1], self.n_links, self.N))

    # -- state -> link quantities ---------------------------------------------------
    def displacements(self, y: np.ndarray, prescribed_value: float) -> np.ndarray:
        """Full nodal displacement vector (``n_nodes * dim``) from ``y``."""
        u = np.zeros(self.n_nodes * self.dim)
        u[self.free_dofs] = y[: self.n_free]
        if self.prescribed_dofs.size:
            u[self.prescribed_dofs] = self.prescribed_values(prescribed_value)
        return u

    def prescribed_values(self, value):
        """Displacements of the prescribed dofs at load value ``value`` (a float, or one
        number per group; rows of values, ``(n_t, n_groups)``, give ``(n_t, n_pre)``; a
        scalar under load groups is every group's value, as ``0.0`` at the reference)."""
        if self.groups is None:
            return self.prescribed_sign * value
        if np.ndim(value) == 0:
            return self.prescribed_coef * value
        return self.prescribed_coef * np.asarray(value)[..., self.prescribed_group]

    def subtract_load(self, R: np.ndarray, value) -> None:
        """``R -= F(value)`` on the free dofs (force control)."""
        if self.groups is not None:
            R -= self.force_matrix @ np.broadcast_to(value, self.value_shape)
        elif self.scene.control == "force":
            R -= value * self.force_vector

    def force_scale(self, value) -> float:
        """``|F(value)|_inf`` bound, the residual scale of a Newton solve."""
        if self.groups is None:
            return abs(value) * float(np.linalg.norm(self.force_vector, np.inf))
        return float(np.max(np.abs(self.force_matrix) @ np.abs(value), initial=0.0))

    def link_args(self, u: np.ndarray, Q: np.ndarray) -> list[np.ndarray]:
        """Kernel arguments ``(*d, *D, S)`` for all links: ``d = u_b - u_a``, the
        product :attr:`gather_full` ``@ u`` (the same bits: two terms, one of each sign)."""
        un = u.reshape(self.n_nodes, self.dim)
        d = np.take(un, self.b, axis=0) - np.take(un, self.a, axis=0)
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
        self.subtract_load(out[: self.n_free], value)
        if self.inertia is not None:
            self.inertia.add_residual(y, yp, out)

    @cached_property
    def _residual_loop(self):
        from ..symbolic.loops import residual_kernel
        return residual_kernel(self.kernels.expressions, self.dim)

    def residual_numpy(self, y: np.ndarray, yp: np.ndarray, value: float, out: np.ndarray) -> None:
        """:meth:`residual` from the numpy kernels and sparse scatters: the reference
        that the compiled loop is tested against (slower, same formulas)."""
        _, Q = self.split(y)
        sigma, *force = self.kernels.residual(*self.link_args(self.displacements(y, value), Q))
        r = np.column_stack(force).reshape(-1)
        nf = self.n_free
        out[:nf] = self.scatter_free @ r
        self.subtract_load(out[:nf], value)
        if self.n_q:
            _, Qp = self.split(yp)
            out[nf: nf + self.n_q] = self._q_residual(sigma, Q, Qp)
        if self.inertia is not None:
            self.inertia.add_residual(y, yp, out)

    def _q_residual(self, sigma: np.ndarray, Q: np.ndarray, Qp: np.ndarray) -> np.ndarray:
        """``R_Q = tau_n Q_n' + Q_n - gamma_n sigma_e`` (flat, in the layout of ``Q``)."""
        return (self.taus * Qp + Q - self.gammas * sigma[:, None]).reshape(-1)

    def equilibrium_residual(self, x: np.ndarray, Q: np.ndarray, value: float) -> np.ndarray:
        """``R_x`` for free displacements ``x`` at internal variables ``Q`` (any number
        of columns per link: only their sum enters), by the compiled loop."""
        y = np.concatenate([x, np.asarray(Q, dtype=float).reshape(-1)])
        no_arms = np.zeros(Q.shape[1])  # the loop's Q rows come out as Q itself: unused
        out = np.empty(y.size)
        self._residual_loop(self.displacements(y, value), y, y, self.a, self.b, self._D,
                            no_arms, no_arms, self.y_of_dof, self.n_free, out)
        R = out[: self.n_free]
        self.subtract_load(R, value)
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
        dim, nl = self.dim, self.n_links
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
        for r, c, v, sgn in self._arm_entries(one_idx, cj_idx):
            add(r, c, v, sgn)
        if self.inertia is not None:
            for r, c, v, s in self.inertia.jacobian_entries(one_idx, cj_idx):
                add(r, c, v, s)
        rows, cols = np.concatenate(rows), np.concatenate(cols)
        vidx, coef = np.concatenate(vidx), np.concatenate(coef)
        key = cols * self.n_y + rows
        uniq, inverse = np.unique(key, return_inverse=True)
        nnz = int(uniq.size)
        sps = scipy_sparse()
        scatter = sps.csr_matrix((coef, (inverse, vidx)), shape=(nnz, cj_idx + 1))
        pattern = sps.csc_matrix(
            (np.ones(nnz), ((uniq % self.n_y), (uniq // self.n_y))),
            shape=(self.n_y, self.n_y))
        pattern.sort_indices()
        pattern.indices = pattern.indices.astype(np.int32)  # int64 indices segfault IDA
        pattern.indptr = pattern.indptr.astype(np.int32)
        return {"nnz": nnz, "scatter": scatter, "pattern": pattern,
                "cj_column": scatter[:, cj_idx].toarray().ravel()}

    def _arm_entries(self, one_idx: int, cj_idx: int):
        """``(row, col, kernel index, coefficient)`` of the ``Q`` couplings: ``dr/dS`` on
        (x, Q_n), ``-gamma_n dsigma/dd`` on (Q_n, x), ``1 + cj tau_n`` on (Q_n, Q_n)."""
        dim, nl, N, nf = self.dim, self.n_links, self.N, self.n_free
        k = np.arange(nl)
        n_stiff = dim * dim
        for node_p, sp_ in ((self.a, -1.0), (self.b, 1.0)):
            for i in range(dim):
                row_x = self.y_of_dof[node_p * dim + i]
                for n in range(N):
                    col_q = nf + k * N + n
                    yield row_x, col_q, (n_stiff + i) * nl + k, sp_
                    yield col_q, row_x, (n_stiff + dim + i) * nl + k, -self.gammas[n] * sp_
        for n in range(N):
            q = nf + k * N + n
            yield q, q, np.full(nl, one_idx), 1.0
            yield q, q, np.full(nl, cj_idx), self.taus[n]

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
    def band_scatter(self) -> CSR:
        """The rows of the displacement map (:attr:`_displacement_map`) for the upper
        triangle in the band Cholesky's order: the compiled setup assembles the band
        from them (:mod:`kelvinnet.solvers.sundials.embedded`).  Made once per scene,
        by its first solve."""
        return self._displacement_map[0].take_rows(self._factorizer._upper)

    @cached_property
    def supernodal_scatter(self) -> CSR:
        """:attr:`band_scatter` for the supernodal sparse Cholesky's order."""
        return self._displacement_map[0].take_rows(self._factorizer.sparse_pattern.upper)

    @cached_property
    def _displacement_map(self) -> tuple[CSR, np.ndarray, np.ndarray]:
        """Scatter of per-link ``dim x dim`` blocks into the CSC data of the free
        displacement system (the sparsity of ``K_xx``), built once.

        Built from the links' node pairs, not from the ``4 dim^2`` triplets per link:
        the node-level pattern (each node with itself and its link neighbours) is
        sorted once, and every triplet's position in the CSC data follows from its
        node pair's position there, the free components before it and its column's
        start, so no array of all the triplets is ever sorted (on ``lattice(500,
        500)``, 12 million of them).  Rows are sorted within each column, as in
        :attr:`sparsity`; indices are ``int32``, as IDA and SuperLU take them."""
        dim, nl, nn, nf = self.dim, self.n_links, self.n_nodes, self.n_free
        a, b = self.a.astype(np.int64), self.b.astype(np.int64)
        yof = self.y_of_dof.reshape(nn, dim)
        free = yof >= 0
        nfree_node = free.sum(axis=1).astype(np.int64)
        rank = np.cumsum(free, axis=1) - free  # free components before each one, per node
        # node-level pattern, CSC over nodes with sorted rows: keys col * nn + row
        keys = unique_sorted(np.concatenate([a * nn + a, b * nn + b, a * nn + b, b * nn + a]))
        rnode, cnode = keys % nn, keys // nn
        # per node entry: its free row components, and their offset within its column
        fr = nfree_node[rnode]
        before = np.cumsum(fr) - fr
        colcount = np.bincount(cnode, weights=fr, minlength=nn).astype(np.int64)
        rowstart = np.zeros(nn + 1, dtype=np.int64)  # each node column's first row
        np.cumsum(colcount, out=rowstart[1:])
        off = before - rowstart[cnode]
        rowdofs = yof[rnode][free[rnode]]  # entry by entry, its free components in order
        del before, fr
        # free columns in order of y (the order of the free dofs: node, then component);
        # each column of a node has that node column's rows
        col_node = self.free_dofs // dim
        counts = colcount[col_node]
        indptr = np.zeros(nf + 1, dtype=np.int64)
        np.cumsum(counts, out=indptr[1:])
        nnz = int(indptr[-1])
        within = np.arange(nnz) - np.repeat(indptr[:-1], counts)
        indices = rowdofs[within + np.repeat(rowstart[col_node], counts)].astype(np.int32)
        del within, rowdofs, counts
        # each triplet (block of link k at node pair (p, q), components i, j), written
        # into arrays of the final length: no list of parts to concatenate, whose
        # pieces would stay in the allocator's heap after they are freed
        index = np.int32 if max(nnz, dim * dim * nl) < 2**31 else np.int64
        k = np.arange(nl)
        ends = ((a, -1.0), (b, 1.0))
        oks = {(p, q, i, j): free[node_p, i] & free[node_q, j]
               for p, (node_p, _) in enumerate(ends) for q, (node_q, _) in enumerate(ends)
               for i in range(dim) for j in range(dim)}
        total = int(sum(int(ok.sum()) for ok in oks.values()))
        pos, val = np.empty(total, dtype=index), np.empty(total, dtype=index)
        coef = np.empty(total)
        at = 0
        for p, (node_p, sp_) in enumerate(ends):
            for q, (node_q, sq) in enumerate(ends):
                e = np.searchsorted(keys, node_q * nn + node_p)  # row p, column q
                for i in range(dim):
                    for j in range(dim):
                        ok = oks[p, q, i, j]
                        m = int(ok.sum())
                        y_col = yof[node_q[ok], j]
                        pos[at: at + m] = indptr[y_col] + off[e[ok]] + rank[node_p[ok], i]
                        val[at: at + m] = (i * dim + j) * nl + k[ok]
                        coef[at: at + m] = sp_ * sq
                        at += m
        del oks, e, keys, off
        scatter = CSR.from_triplets(pos, val, coef, (nnz, dim * dim * nl), index_dtype=index)
        # the triplets and their conversion's copies, gone by now
        freed = 2 * (pos.nbytes + val.nbytes + coef.nbytes)
        del pos, val, coef
        release_free_memory(freed)
        return scatter, indices, indptr.astype(np.int32)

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

    def displacement_data(self, parts: list[np.ndarray], beta: float = 0.0) -> np.ndarray:
        """The CSC data of ``K_xx + beta (dr/dS)(dsigma/dd)^T`` per link, on the free
        displacements, in the pattern of :attr:`_displacement_map`.

        ``beta = 0`` is the tangent stiffness at fixed ``Q`` (Newton); ``beta(cj)`` gives
        the Schur complement of the ``Q`` block (:mod:`kelvinnet.solvers.schur`); one
        ``beta`` per link where the links' arms differ (several materials).
        """
        local, f_dS, sig_dd = self.split_link_jacobian(parts)
        if np.any(beta):
            local = local + beta * f_dS[:, None, :] * sig_dd[None, :, :]
        return self._displacement_map[0] @ local.reshape(-1)

    def displacement_matrix(self, parts: list[np.ndarray], beta: float = 0.0) -> sps.csc_matrix:
        """:meth:`displacement_data` as a scipy CSC matrix."""
        return self.displacement_operator(parts, beta).to_scipy()

    def displacement_operator(self, parts: list[np.ndarray], beta: float = 0.0) -> CSC:
        """:meth:`displacement_matrix` for products with vectors alone (the same bits),
        without scipy."""
        _, indices, indptr = self._displacement_map
        nf = self.n_free
        return CSC(self.displacement_data(parts, beta), indices, indptr, (nf, nf))

    @cached_property
    def _factorizer(self) -> DisplacementFactorizer:
        _, indices, indptr = self._displacement_map
        coords = self.scene.net.positions[self.free_dofs // self.dim]
        return DisplacementFactorizer(indices, indptr, self.n_free, coords=coords)

    def factorize(self, K: sps.csc_matrix, ldlt: bool = False):
        """Exact factorization of a displacement-system matrix from
        :meth:`displacement_matrix` (banded Cholesky, sparse LDL^T if ``ldlt``, or
        SuperLU: :mod:`kelvinnet.assembly.factor`); ``.solve(b)`` and ``.kind``."""
        return self._factorizer(K, ldlt)

    def factorize_data(self, data: np.ndarray, ldlt: bool = False):
        """:meth:`factorize` of the matrix whose CSC data :meth:`displacement_data` gave."""
        return self._factorizer.factorize_data(data, ldlt)

    @cached_property
    def constant_tangent_lu(self):
        """Affine links only: the factorized constant tangent ``K_xx``, factorized once
        per assembly and shared by every Newton solve and the Schur preconditioner."""
        if not self.kernels.constant_stiffness:
            raise ValueError("constant_tangent_lu needs constant link stiffness (linear "
                             "strain, quadratic energy)")
        kept = self.__dict__.get("_kept_constant_tangent_lu")
        if kept is not None:  # made by an earlier solve of this scene (Assembly.shared)
            return kept
        zero = np.zeros(self.n_y)
        return self.factorize_data(self.displacement_data(self.link_jacobian(zero, 0.0)), ldlt=True)

    def _kernel_vector(self, u: np.ndarray, Q: np.ndarray, cj: float) -> np.ndarray:
        parts = self.kernels.jacobian(*self.link_args(u, Q))
        return np.concatenate([np.ravel(p) for p in parts] + [np.array([1.0, cj])])

    @cached_property
    def _constant_data(self) -> np.ndarray:
        """For constant kernels (linear strain): the Jacobian data at ``cj = 0``."""
        u = np.zeros(self.n_nodes * self.dim)
        return self._jacobian_map["scatter"] @ self._kernel_vector(u, self.q_zeros(), 0.0)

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
        return scipy_sparse().csc_matrix((self.jacobian_data(y, cj, value), p.indices.copy(),
                                          p.indptr.copy()), shape=(self.n_y, self.n_y))

    # -- derived fields ---------------------------------------------------------------
    def fields(self, Y: np.ndarray, values: np.ndarray) -> dict[str, np.ndarray]:
        """Displacement, strain, stress and response at each row of ``Y`` (one row per
        output time)."""
        return self.fields_of(Y[:, : self.n_free], self.state_sums(Y), values)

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
        # every dof is free or held: the free ones are written, the held ones zeroed
        # (and the prescribed of them set below)
        U = output_array((n_t, self.n_nodes * dim), zero=False)
        self._put_free(U, X)
        U[:, self.held_dofs] = 0.0
        if self.prescribed_dofs.size:
            values = np.asarray(values)
            U[:, self.prescribed_dofs] = self.prescribed_values(
                values if self.groups is not None else values[:, None])
        strain = output_array((n_t, self.n_links), zero=False)  # every entry written
        stress = output_array((n_t, self.n_links), zero=False)
        reaction = np.empty(n_t)
        reactions = np.zeros((n_t, self.held_dofs.size))
        self._link_fields(U, np.ascontiguousarray(S, dtype=float), strain, stress, reaction,
                          reactions)
        if self.groups is None:
            response = self.force_response(U) if self.scene.control == "force" else reaction
            responses = response[:, None]
        else:
            responses = self.group_responses(U, reactions)
            response = np.ascontiguousarray(responses[:, 0])
        return {"displacement": U.reshape(n_t, self.n_nodes, dim), "strain": strain,
                "stress": stress, "response": response, "responses": responses,
                "reactions": reactions, "reaction_dofs": self.reaction_dofs}

    @cached_property
    def _free_runs(self) -> np.ndarray | None:
        """Rows ``(start, stop)``: :attr:`free_dofs` ``[start:stop]`` are consecutive
        dofs; ``None`` when there are :data:`FREE_RUNS_MAX` runs or more (a general
        mesh's numbering)."""
        f = self.free_dofs
        if f.size == 0:
            return np.zeros((0, 2), dtype=np.int64)
        breaks = np.flatnonzero(np.diff(f) != 1) + 1
        if breaks.size >= FREE_RUNS_MAX:
            return None
        starts = np.concatenate([[0], breaks])
        stops = np.concatenate([breaks, [f.size]])
        return np.column_stack([starts, stops])

    def _put_free(self, U: np.ndarray, X: np.ndarray) -> None:
        """``U[:, free_dofs] = X``, by slices where the free dofs come in a few runs
        (a copy either way; numpy's assignment through an index array along the second
        axis costs several times the copy)."""
        runs = self._free_runs
        if runs is None:
            U[:, self.free_dofs] = X
            return
        f = self.free_dofs
        for lo, hi in runs:
            U[:, f[lo]: f[lo] + hi - lo] = X[:, lo:hi]

    # -- reactions and per-group responses ------------------------------------------
    @property
    def reaction_dofs(self) -> np.ndarray:
        """``(node, axis)`` of every clamped or prescribed dof (rows of
        :attr:`held_dofs`, ascending), shape ``(n_held, 2)``."""
        return np.column_stack([self.held_dofs // self.dim, self.held_dofs % self.dim])

    @cached_property
    def _held_links(self) -> np.ndarray:
        """The links with an end at a held dof, ascending (what the reactions come
        from)."""
        held, dim = self._held_row >= 0, self.dim
        at_held = np.zeros(self.n_links, dtype=bool)
        for node in (self.b, self.a):
            at_held |= np.any(held[node[:, None] * dim + np.arange(dim)], axis=1)
        return np.flatnonzero(at_held)

    @cached_property
    def held_scatter(self) -> sps.csr_matrix:
        """Link forces ``r`` (``n_links * dim``, link-major) to the held dofs."""
        return self.scatter_full[self.held_dofs].tocsr()

    def residual_on(self, links: np.ndarray, *values) -> list[np.ndarray]:
        """The numpy residual kernels ``[sigma, r_0, ..]`` on the network's links
        ``links`` alone (``values``: ``(*d, *D, S)`` over those links, last axis)."""
        return self.kernels.residual(*values)

    def group_responses(self, U: np.ndarray, reactions: np.ndarray) -> np.ndarray:
        """Each load group's response, ``(n_t, n_groups)``: the mean displacement along
        its unit vectors (force control) or the total reaction along them
        (displacement control)."""
        W, dofs = self.response_matrix, self.response_rows
        return np.where(self.group_is_force, U[:, dofs] @ W[dofs], reactions @ W[self.held_dofs])

    @cached_property
    def response_rows(self) -> np.ndarray:
        """The dofs on which some group's response weight is not zero: the force
        groups' responses are products over these alone, so that a solve that stores
        only them (:mod:`kelvinnet.assembly.outputs`) computes the same numbers."""
        return np.flatnonzero(np.any(self.response_matrix != 0.0, axis=1))

    def _link_fields(self, U, S, strain, stress, reaction, reactions) -> None:
        """Fill per-link ``strain``, ``stress``, the ``reaction`` per output, and add the
        link forces at every held dof to ``reactions`` (``n_t x n_held``, zeroed by the
        caller): the internal force the supports or the prescribed motion apply."""
        self._fields_loop(U, S, self.a, self.b, self._D, self._reaction_weights,
                          self._held_row, strain, stress, reaction, reactions,
                          *self._fields_scratch(self.n_links))

    def link_fields_subset(self, links, U, S, a, b, weights, strain, stress, reaction,
                           held_row=None, reactions=None) -> None:
        """:meth:`_link_fields` on the network's links ``links`` alone, from compact
        nodal displacements ``U`` (``a``, ``b``: the links' end nodes as indices into
        ``U``'s nodes), their arm sums ``S`` and reaction ``weights`` (``dim x
        links.size``); fills ``strain``, ``stress`` (``n_t x links.size``) and
        ``reaction``, and with ``held_row`` (per column of ``U``: its column of
        ``reactions``, or -1) adds those links' forces to ``reactions`` (a kept subset:
        :mod:`kelvinnet.assembly.outputs`)."""
        if held_row is None:
            held_row, reactions = no_reactions(U)
        self._fields_loop(U, S, a, b, np.ascontiguousarray(self._D[:, links]), weights,
                          held_row, strain, stress, reaction, reactions,
                          *self._fields_scratch(links.size))

    @cached_property
    def _held_row(self) -> np.ndarray:
        """Per dof: its row among :attr:`held_dofs`, or -1 (the fields loop's map to the
        reactions)."""
        row = np.full(self.n_nodes * self.dim, -1, dtype=np.int64)
        row[self.held_dofs] = np.arange(self.held_dofs.size)
        return row

    def force_response(self, U: np.ndarray) -> np.ndarray:
        """Force control: the response at each row of the nodal displacements ``U``
        (every dof), from the loaded dofs alone, so that a solve that stores only
        those (:mod:`kelvinnet.assembly.outputs`) computes it by the same operations."""
        dofs = np.flatnonzero(self.response_weights)
        return U[:, dofs] @ self.response_weights[dofs]

    @cached_property
    def _fields_loop(self):
        from ..symbolic.loops import fields_kernel
        return fields_kernel(self.kernels.expressions, self.dim)

    def _fields_scratch(self, n_links: int, expressions=None) -> tuple[np.ndarray, np.ndarray]:
        """The fields loop's scratch arrays for ``n_links`` links (of ``expressions``'
        law, by default the network's)."""
        from ..symbolic.loops import fields_scratch
        return fields_scratch(self.kernels.expressions if expressions is None else expressions,
                              self.dim, n_links)

    @cached_property
    def _reaction_weights(self) -> np.ndarray:
        """``w[b_k, i] - w[a_k, i]`` (``dim x n_links``): link ``k``'s force ``r`` acts
        on node ``b`` and, reversed, on ``a``; its share of the response is ``r . this``."""
        w = self.response_weights.reshape(self.n_nodes, self.dim)
        return np.ascontiguousarray((w[self.b] - w[self.a]).T)
