"""The assembly of a multi-material scene: links grouped into blocks of one law each.

Each block is one material (equal laws merged by the scene): its own printed loops (its
energy at its modulus), its own relaxation times and weights, and internal variables
only for its active arms.  ``Q`` is block-major, link-major within a block:
block ``b``'s link ``j`` (``links_b[j]`` in the network) and arm ``n`` sit at
``y[q0_b + j N_b + n]``.  Everything outside this module sees ``Q`` as a flat vector of
``n_q`` numbers described per entry by :attr:`BlockAssembly.q_link`,
:attr:`~BlockAssembly.q_tau` and :attr:`~BlockAssembly.q_gamma`; per-link quantities
(strain, stress, kernel outputs) stay in the network's link order.

A one-material scene never comes here (:class:`~kelvinnet.assembly.system.Assembly`).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .csr import CSR
from .system import Assembly, no_reactions
from ..model.material import Material
from ..model.scene import Scene
from ..symbolic.expressions import LinkKernels, link_kernels

__all__ = ["BlockAssembly", "Block", "BlockKernels"]


@dataclass(frozen=True, eq=False)
class Block:
    """The links of one material and where their internal variables are."""

    links: np.ndarray      # network link indices, increasing
    material: Material
    taus: np.ndarray       # active arms only
    gammas: np.ndarray
    kernels: LinkKernels
    q0: int                # index of the block's first Q in y
    a: np.ndarray
    b: np.ndarray
    D: np.ndarray          # (dim, n_links of the block), contiguous

    @property
    def N(self) -> int:
        return int(self.taus.size)

    @property
    def n_q(self) -> int:
        return int(self.links.size * self.taus.size)


class BlockKernels:
    """The per-block numpy kernels behind one interface: called with ``(*d, *D, S)``
    over all links (last axis), each block's kernel evaluates its links and the outputs
    come back in link order (as :class:`~kelvinnet.symbolic.expressions.LinkKernels`)."""

    expressions = None  # several laws: no one expression set (the printed loops are per block)

    def __init__(self, blocks: list[Block], n_links: int) -> None:
        self.blocks, self.n_links = blocks, n_links
        self.constant_stiffness = all(b.kernels.constant_stiffness for b in blocks)

    def _call(self, name: str, values) -> list[np.ndarray]:
        shape = np.broadcast(*values).shape
        outs = None
        for blk in self.blocks:
            sub = [v[..., blk.links] if np.ndim(v) and np.shape(v)[-1] == self.n_links
                   else v for v in values]
            res = getattr(blk.kernels, name)(*sub)
            if outs is None:
                outs = [np.empty(shape) for _ in res]
            for o, r in zip(outs, res):
                o[..., blk.links] = r
        return outs

    def residual(self, *values):
        return self._call("residual", values)

    def jacobian(self, *values):
        return self._call("jacobian", values)

    def strain(self, *values):
        return self._call("strain", values)

    def stress(self, *values):
        return self._call("stress", values)


class BlockAssembly(Assembly):
    """:class:`~kelvinnet.assembly.system.Assembly` for links of several laws.

    ``Q`` is a flat vector (``n_q``); :attr:`N`, :attr:`taus` and :attr:`gammas` are
    ``None`` (there is no one arm count); :attr:`blocks` lists the blocks.
    """

    def _set_laws(self, scene: Scene) -> None:
        net, dim = scene.net, scene.dim
        self.N = self.taus = self.gammas = None
        blocks, q0 = [], 0  # q0 relative to the Q part; made absolute below
        for links, mat in scene.materials:
            taus, gammas = mat.arms
            a, b = (np.ascontiguousarray(net.links[links, c]) for c in (0, 1))
            D = np.ascontiguousarray((net.positions[b] - net.positions[a]).T, dtype=float)
            blocks.append(Block(links, mat, taus, gammas,
                                link_kernels(scene.strain, mat.energy, mat.modulus, dim),
                                q0, a, b, D))
            q0 += links.size * taus.size
        self._blocks_rel = blocks
        self.n_q = q0
        self.kernels = BlockKernels(blocks, self.n_links)
        q_link, q_tau, q_gamma, q_mod = [], [], [], []
        for blk in blocks:
            q_link.append(np.repeat(blk.links, blk.N))
            q_tau.append(np.tile(blk.taus, blk.links.size))
            q_gamma.append(np.tile(blk.gammas, blk.links.size))
            q_mod.append(np.full(blk.n_q, blk.material.modulus))
        #: network link of each internal variable; its tau_n, gamma_n and the modulus
        self.q_link = np.concatenate(q_link).astype(np.int64)
        self.q_tau, self.q_gamma, self.q_modulus = (np.concatenate(v) for v in
                                                    (q_tau, q_gamma, q_mod))
        #: arms per link
        self.link_arms = np.bincount(self.q_link, minlength=self.n_links)

    @cached_property
    def blocks(self) -> list[Block]:
        """The blocks, each with the absolute offset of its ``Q`` in ``y``."""
        from dataclasses import replace
        return [replace(b, q0=self.n_free + b.q0) for b in self._blocks_rel]

    @cached_property
    def shared_arms(self) -> bool:
        """Whether every block has the same relaxation times and weights (then the
        Schur complement's ``beta(cj)`` is one number for all links)."""
        t0, g0 = self.blocks[0].taus, self.blocks[0].gammas
        return all(np.array_equal(b.taus, t0) and np.array_equal(b.gammas, g0)
                   for b in self.blocks)

    # -- internal variables ----------------------------------------------------------
    def q_zeros(self) -> np.ndarray:
        return np.zeros(self.n_q)

    def q_rate(self, sigma: np.ndarray, Q: np.ndarray) -> np.ndarray:
        return (self.q_gamma * sigma[self.q_link] - Q) / self.q_tau

    def q_with_sums(self, S: np.ndarray) -> np.ndarray:
        return S[self.q_link] / np.maximum(self.link_arms, 1)[self.q_link]

    @cached_property
    def _sum_matrix(self) -> CSR:
        """``S = M Q``: the arm sum of each link (``n_links x n_q``)."""
        return CSR.from_triplets(self.q_link, np.arange(self.n_q), np.ones(self.n_q),
                                 (self.n_links, self.n_q))

    def arm_sum(self, Q: np.ndarray) -> np.ndarray:
        """Per-link arm sums of a flat ``Q`` (``n_q``), or of per-link columns
        (``n_links x c``: their row sums, as Newton passes ``S`` itself)."""
        Q = np.asarray(Q, dtype=float)
        if Q.ndim == 2 and Q.shape[0] == self.n_links:
            return Q.sum(axis=1)
        return self._sum_matrix @ Q

    def state_sums(self, Y: np.ndarray) -> np.ndarray:
        Yq = Y[..., self.n_free: self.n_free + self.n_q]
        if Yq.ndim == 1:
            return self._sum_matrix @ Yq
        rows = int(np.prod(Y.shape[:-1]))  # not -1: a scene without arms has n_q = 0
        return (self._sum_matrix @ Yq.reshape(rows, self.n_q).T).T.reshape(
            *Y.shape[:-1], self.n_links)

    def split(self, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return y[: self.n_free], y[self.n_free: self.n_free + self.n_q]

    # -- residual ----------------------------------------------------------------------
    @cached_property
    def _block_loops(self):
        from ..symbolic.loops import residual_kernel
        return [residual_kernel(b.kernels.expressions, self.dim, zero=False) for b in self.blocks]

    def residual(self, y: np.ndarray, yp: np.ndarray, value: float, out: np.ndarray) -> None:
        """:meth:`Assembly.residual`, one printed loop per block (each adds its links'
        forces and fills its own ``Q`` rows)."""
        u = self.displacements(y, value)
        nf = self.n_free
        out[:nf] = 0.0
        for blk, loop in zip(self.blocks, self._block_loops):
            loop(u, y, yp, blk.a, blk.b, blk.D, blk.taus, blk.gammas, self.y_of_dof, blk.q0,
                 out)
        self.subtract_load(out[:nf], value)
        if self.inertia is not None:
            self.inertia.add_residual(y, yp, out)

    def _q_residual(self, sigma: np.ndarray, Q: np.ndarray, Qp: np.ndarray) -> np.ndarray:
        return self.q_tau * Qp + Q - self.q_gamma * sigma[self.q_link]

    def equilibrium_residual(self, x: np.ndarray, Q: np.ndarray, value: float) -> np.ndarray:
        """``R_x`` at internal variables ``Q`` (flat, or per-link columns): only the arm
        sums enter; each block's loop reads its links' sums as one arm."""
        S = self.arm_sum(Q)
        nf = self.n_free
        parts, starts = [x], []
        for blk in self.blocks:
            starts.append(nf + sum(p.size for p in parts[1:]))
            parts.append(S[blk.links])
        y = np.concatenate(parts)
        no_arms = np.zeros(1)  # one "arm" per link holding S; its Q rows are unused
        out = np.empty(y.size)
        u = self.displacements(y, value)
        out[:nf] = 0.0
        for blk, loop, s0 in zip(self.blocks, self._block_loops, starts):
            loop(u, y, y, blk.a, blk.b, blk.D, no_arms, no_arms, self.y_of_dof, s0, out)
        R = out[:nf]
        self.subtract_load(R, value)
        return R

    # -- Jacobian ----------------------------------------------------------------------
    def _arm_entries(self, one_idx: int, cj_idx: int):
        dim, nl = self.dim, self.n_links
        n_stiff = dim * dim
        for blk in self.blocks:
            k, j, N = blk.links, np.arange(blk.links.size), blk.N
            for node_p, sp_ in ((blk.a, -1.0), (blk.b, 1.0)):
                for i in range(dim):
                    row_x = self.y_of_dof[node_p * dim + i]
                    for n in range(N):
                        col_q = blk.q0 + j * N + n
                        yield row_x, col_q, (n_stiff + i) * nl + k, sp_
                        yield col_q, row_x, (n_stiff + dim + i) * nl + k, -blk.gammas[n] * sp_
            for n in range(N):
                q = blk.q0 + j * N + n
                yield q, q, np.full(k.size, one_idx), 1.0
                yield q, q, np.full(k.size, cj_idx), blk.taus[n]

    # -- fields ------------------------------------------------------------------------
    @cached_property
    def _block_fields(self):
        from ..symbolic.loops import fields_kernel
        return [fields_kernel(b.kernels.expressions, self.dim) for b in self.blocks]

    def residual_on(self, links: np.ndarray, *values) -> list[np.ndarray]:
        """:meth:`Assembly.residual_on` block by block."""
        shape = np.broadcast(*values).shape
        outs = None
        for blk in self.blocks:
            pick = np.flatnonzero(np.isin(links, blk.links))
            if pick.size == 0:
                continue
            res = blk.kernels.residual(*[v[..., pick] if np.ndim(v) else v for v in values])
            if outs is None:
                outs = [np.empty(shape) for _ in res]
            for o, r in zip(outs, res):
                o[..., pick] = r
        return outs

    def link_fields_subset(self, links, U, S, a, b, weights, strain, stress, reaction,
                           held_row=None, reactions=None) -> None:
        """:meth:`Assembly.link_fields_subset` block by block (the reactions added in
        the blocks' order, as :meth:`_link_fields` adds them)."""
        n_t = U.shape[0]
        if held_row is None:
            held_row, reactions = no_reactions(U)
        reaction[:] = 0.0
        part = np.empty(n_t)
        for blk, loop in zip(self.blocks, self._block_fields):
            pick = np.flatnonzero(np.isin(links, blk.links))
            if pick.size == 0:
                continue
            e, s = np.empty((n_t, pick.size)), np.empty((n_t, pick.size))
            loop(U, np.ascontiguousarray(S[:, pick]), np.ascontiguousarray(a[pick]),
                 np.ascontiguousarray(b[pick]), np.ascontiguousarray(self._D[:, links[pick]]),
                 np.ascontiguousarray(weights[:, pick]), held_row, e, s, part, reactions,
                 *self._fields_scratch(pick.size, blk.kernels.expressions))
            strain[:, pick] = e
            stress[:, pick] = s
            reaction += part

    def _link_fields(self, U, S, strain, stress, reaction, reactions) -> None:
        n_t = U.shape[0]
        reaction[:] = 0.0
        part = np.empty(n_t)
        for blk, loop in zip(self.blocks, self._block_fields):
            n = blk.links.size
            e, s = np.empty((n_t, n)), np.empty((n_t, n))
            loop(U, np.ascontiguousarray(S[:, blk.links]), blk.a, blk.b, blk.D,
                 np.ascontiguousarray(self._reaction_weights[:, blk.links]), self._held_row,
                 e, s, part, reactions, *self._fields_scratch(n, blk.kernels.expressions))
            strain[:, blk.links] = e
            stress[:, blk.links] = s
            reaction += part
