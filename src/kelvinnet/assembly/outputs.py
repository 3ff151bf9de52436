"""What a solve stores at its output times, and the fields it builds from that.

Every field at an output time is a function of the free displacements ``x`` and the
arm sums ``S = sum_n Q_n`` (:meth:`~kelvinnet.assembly.Assembly.fields_of`).  An
:class:`OutputPlan` stores only the parts of them that the kept fields
(:class:`kelvinnet.model.keep.Kept`) need, in two parts:

- the **response part**, at every output time: under force control the free
  displacements of the loaded degrees of freedom; under displacement control the arm
  sums of the links at the loaded nodes and the free displacements of their ends.
  A scene with load groups, mass or damping also reports every group's response and
  the reactions at every output, whatever is kept: its response part adds the free
  displacements of the nodes those need (the ends of the links at a clamped or
  prescribed dof, the nodes of the force groups) and the arm sums of those links.
- the **field part**, at the kept output times only: the free displacements of the kept
  nodes and of the ends of the kept links, and the arm sums of the kept links; with
  mass, the velocity unknowns of the kept nodes.

With ``keep="all"`` the field part is every free displacement and every arm sum at
every output (as before the choice existed), and the response comes from it.  Each
kept number is computed by the same operations as in the full solve, so a kept field
equals the full solve's bit for bit.  With ``Kept.path`` the field part and the fields
are ``.npy`` files mapped into memory, whose written pages are handed back to the
kernel after each piece of the solve (:meth:`OutputPlan.release`), so memory holds at
most one piece's worth of them.
"""

from __future__ import annotations

import mmap

import numpy as np

from .memory import output_array
from ..model.keep import Kept

__all__ = ["OutputPlan", "FIELD_FILES"]

#: the files a streamed solve leaves in ``Kept.path``
FIELD_FILES = {"displacement": "displacement.npy", "strain": "strain.npy",
               "stress": "stress.npy", "velocity": "velocity.npy"}
_BUFFER_FILES = ("kept_x.npy", "kept_s.npy")
#: rows of fields computed at once when streaming (about this many bytes per chunk)
_CHUNK_BYTES = 64 << 20


def _ends(asm, links: np.ndarray) -> np.ndarray:
    return np.union1d(asm.a[links], asm.b[links])


def _free_columns(asm, nodes: np.ndarray) -> np.ndarray:
    """The state columns (sorted) of the free dofs of ``nodes``."""
    dofs = (nodes[:, None] * asm.dim + np.arange(asm.dim)).reshape(-1)
    cols = asm.y_of_dof[dofs]
    return np.unique(cols[cols >= 0]).astype(np.int64)


class _Compact:
    """Nodal displacements of a node subset from a subset of free-displacement columns:
    ``U[:, j*dim + i]`` is node ``nodes[j]``'s component ``i`` (free from ``X``,
    prescribed from the load value, clamped zero)."""

    def __init__(self, asm, nodes: np.ndarray, cols: np.ndarray) -> None:
        dim = asm.dim
        self.nodes = nodes
        dofs = (nodes[:, None] * dim + np.arange(dim)).reshape(-1)
        y = asm.y_of_dof[dofs]
        self.free_at = np.flatnonzero(y >= 0)
        self.free_from = np.searchsorted(cols, y[self.free_at])
        pre = np.isin(dofs, asm.prescribed_dofs)
        self.pre_at = np.flatnonzero(pre)
        self.pre_from = np.searchsorted(asm.prescribed_dofs, dofs[self.pre_at])
        self.asm = asm
        self.width = dofs.size

    def displacements(self, X: np.ndarray, values: np.ndarray) -> np.ndarray:
        U = np.zeros((X.shape[0], self.width))
        U[:, self.free_at] = X[:, self.free_from]
        if self.pre_at.size:
            asm, values = self.asm, np.asarray(values)
            if asm.groups is None:
                U[:, self.pre_at] = asm.prescribed_sign * values[:, None]
            else:  # one value per group: as Assembly.fields_of, then these dofs of it
                U[:, self.pre_at] = asm.prescribed_values(values)[:, self.pre_from]
        return U


class OutputPlan:
    """The stored outputs of one solve (see the module docstring).

    Parameters
    ----------
    asm : Assembly
    kept : Kept
        What to keep (resolved by :func:`kelvinnet.model.keep.resolve_keep`).
    n_t : int
        The number of output times.

    Attributes
    ----------
    Xr, Sr : ndarray, shape (n_t, ...)
        The response part (no columns with ``keep="all"``).
    rcols, rlinks : ndarray of int64
        Its state columns and links.
    Xf, Sf : ndarray, shape (n_kept_times, ...)
        The field part.
    fcols, flinks : ndarray of int64
        Its state columns and links (every one with ``keep="all"``).
    frow : ndarray of int64, shape (n_t,)
        The row of the field part that output ``i`` fills, or ``-1``.
    """

    def __init__(self, asm, kept: Kept, n_t: int) -> None:
        self.asm, self.kept, self.n_t = asm, kept, int(n_t)
        self.full = kept.full
        nf, nl = asm.n_free, asm.n_links
        empty = np.zeros(0, dtype=np.int64)
        self.frow = np.full(self.n_t, -1, dtype=np.int64)
        self.frow[kept.times] = np.arange(kept.times.size)
        w = asm.response_weights
        self.response_dofs = np.flatnonzero(w)
        force = asm.scene.control == "force"
        if force:
            self.response_links = empty
        else:
            rw = asm._reaction_weights
            self.response_links = np.flatnonzero(np.any(rw != 0.0, axis=0)).astype(np.int64)
        #: the Solution has per-group responses and reactions (load groups, mass, damping)
        self.with_reactions = asm.groups is not None or asm.inertia is not None
        self.vcols = empty  # velocity unknowns kept (into v), with mass
        if self.full:
            self.fcols, self.flinks = np.arange(nf, dtype=np.int64), np.arange(nl, dtype=np.int64)
            self.rcols, self.rlinks = empty, empty
            if asm.n_v:
                self.vcols = np.arange(asm.n_v, dtype=np.int64)
        else:
            self.flinks = kept.links
            self.field_nodes = np.union1d(kept.nodes, _ends(asm, kept.links)).astype(np.int64)
            self.fcols = _free_columns(asm, self.field_nodes)
            if force:
                ycols = asm.y_of_dof[self.response_dofs]
                self.rcols, self.rlinks = np.unique(ycols[ycols >= 0]).astype(np.int64), empty
            else:
                self.rlinks = self.response_links
                self.response_nodes = _ends(asm, self.rlinks).astype(np.int64)
                self.rcols = _free_columns(asm, self.response_nodes)
            if self.with_reactions:
                held_links = asm._held_links
                self.held_nodes = _ends(asm, held_links).astype(np.int64)
                nodes = self.held_nodes
                if asm.groups is not None:
                    self.group_nodes = np.unique(asm.response_rows // asm.dim).astype(np.int64)
                    nodes = np.union1d(nodes, self.group_nodes)
                self.rcols = np.union1d(self.rcols, _free_columns(asm, nodes)).astype(np.int64)
                self.rlinks = np.union1d(self.rlinks, held_links).astype(np.int64)
            if asm.n_v and kept.nodes.size:
                self.vcols = self._velocity_columns(kept.nodes)
        self.path = kept.path
        self._V: np.ndarray | None = None
        self._buffers: tuple | None = None  # allocated on first use (see buffers)

    @property
    def buffers(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(Xr, Sr, Xf, Sf)``, allocated on first use: a method that builds its own
        fields (Volterra) never stores through the plan and never pays for them."""
        if self._buffers is None:
            n_f = self.kept.times.size
            Xr = np.zeros((self.n_t, self.rcols.size))
            Sr = np.zeros((self.n_t, self.rlinks.size))
            if self.path is None:
                # every row is written (the driver keeps every output time it owns)
                Xf = output_array((n_f, self.fcols.size), zero=False)
                Sf = output_array((n_f, self.flinks.size), zero=False)
            else:
                self.path.mkdir(parents=True, exist_ok=True)
                Xf = self._file(_BUFFER_FILES[0], (n_f, self.fcols.size))
                Sf = self._file(_BUFFER_FILES[1], (n_f, self.flinks.size))
            self._buffers = (Xr, Sr, Xf, Sf)
        return self._buffers

    def _velocity_columns(self, nodes: np.ndarray) -> np.ndarray:
        """The velocity unknowns (indices into ``v``) of the massed dofs of ``nodes``."""
        asm = self.asm
        massed_dofs = asm.free_dofs[asm.inertia.massed]
        return np.flatnonzero(np.isin(massed_dofs // asm.dim, nodes)).astype(np.int64)

    @property
    def V(self) -> np.ndarray | None:
        """The kept velocity unknowns, ``(n_kept_times, vcols.size)`` (``None`` without
        mass), allocated on first use."""
        if not self.asm.n_v:
            return None
        if self._V is None:
            self._V = output_array((self.kept.times.size, self.vcols.size))
        return self._V

    def nbytes(self) -> int:
        """Bytes of what the plan stores (its buffers, allocated or not)."""
        n_f = self.kept.times.size
        numbers = (self.n_t * (self.rcols.size + self.rlinks.size)
                   + n_f * (self.fcols.size + self.flinks.size + self.vcols.size))
        return 8 * numbers

    Xr = property(lambda self: self.buffers[0])
    Sr = property(lambda self: self.buffers[1])
    Xf = property(lambda self: self.buffers[2])
    Sf = property(lambda self: self.buffers[3])

    # -- storing ----------------------------------------------------------------------
    def _file(self, name: str, shape: tuple[int, ...]) -> np.ndarray:
        return np.lib.format.open_memmap(self.path / name, mode="w+", dtype=np.float64,
                                         shape=shape)

    def keep(self, rows, x, S) -> None:
        """Store free displacements ``x`` (``n_free`` per row) and arm sums ``S``
        (``n_links`` per row; either may be a scalar) as outputs ``rows``."""
        rows = np.asarray(rows, dtype=np.int64).reshape(-1)
        if rows.size == 0:
            return
        nf, nl = self.asm.n_free, self.asm.n_links
        x = np.asarray(x, dtype=float)
        S = np.asarray(S, dtype=float)
        x = np.broadcast_to(x, (rows.size, nf)) if x.ndim < 2 else x
        S = np.broadcast_to(S, (rows.size, nl)) if S.ndim < 2 else S
        if self.rcols.size:
            self.Xr[rows] = x[:, self.rcols]
        if self.rlinks.size:
            self.Sr[rows] = S[:, self.rlinks]
        fr = self.frow[rows]
        have = fr >= 0
        if not np.any(have):
            return
        if self.full:
            self.Xf[fr[have]] = x[have]
            self.Sf[fr[have]] = S[have]
        else:
            self.Xf[fr[have]] = x[have][:, self.fcols]
            self.Sf[fr[have]] = S[have][:, self.flinks]

    def keep_state(self, rows, Y: np.ndarray) -> None:
        """:meth:`keep` from full states ``Y = [x, Q, ...]`` (one per row, or one), and
        with mass the velocities of the kept nodes at the kept times."""
        asm = self.asm
        self.keep(rows, Y[..., : asm.n_free], asm.state_sums(Y))
        if asm.n_v:
            rows = np.asarray(rows, dtype=np.int64).reshape(-1)
            fr = self.frow[rows]
            have = fr >= 0
            if np.any(have) and self.vcols.size:
                v = Y[..., asm.n_free + asm.n_q:]
                v = np.broadcast_to(v, (rows.size, asm.n_v)) if v.ndim < 2 else v
                self.V[fr[have]] = v[have][:, self.vcols] if not self.full else v[have]

    def release(self) -> None:
        """Streaming: write the stored pages to their files and drop them from memory
        (they are read back from the files when the fields are built)."""
        if self.path is not None and self._buffers is not None:
            for a in self._buffers[2:]:
                _drop(a)

    # -- fields -----------------------------------------------------------------------
    def fields(self, values: np.ndarray) -> dict:
        """The Solution's fields: ``response`` at every output, and ``displacement``,
        ``strain``, ``stress`` at the kept times on the kept nodes and links (``None``
        where nothing of them is kept)."""
        asm = self.asm
        if self.full:
            out = asm.fields_of(self.Xf, self.Sf, values)
            out["kept"] = self.kept
            out["velocity"] = self.velocity()
            return out
        out = {"kept": self.kept, "displacement": None, "strain": None, "stress": None}
        if self.with_reactions:
            out.update(self._reactions_and_responses(values))
            out["velocity"] = self.publish("velocity", self.velocity())
        if asm.groups is None:
            out["response"] = self._response(values)
            if self.with_reactions:
                out["responses"] = out["response"][:, None]
        else:
            out["response"] = np.ascontiguousarray(out["responses"][:, 0])
        kept = self.kept
        if kept.times.size == 0 or (kept.nodes.size == 0 and kept.links.size == 0):
            self._remove_buffers()
            return out
        fvalues = np.asarray(values)[kept.times]
        n_f, dim = kept.times.size, asm.dim
        disp = strain = stress = None
        if kept.nodes.size:
            disp = self._array("displacement", (n_f, kept.nodes.size, dim))
        if kept.links.size:
            strain = self._array("strain", (n_f, kept.links.size))
            stress = self._array("stress", (n_f, kept.links.size))
        nodes_c = _Compact(asm, kept.nodes, self.fcols) if kept.nodes.size else None
        links_c = _Compact(asm, self.field_nodes, self.fcols) if kept.links.size else None
        if links_c is not None:
            a = np.searchsorted(self.field_nodes, asm.a[kept.links]).astype(np.int64)
            b = np.searchsorted(self.field_nodes, asm.b[kept.links]).astype(np.int64)
            zero_w = np.zeros((dim, kept.links.size))
        width = self.fcols.size + 3 * max(kept.links.size, 1) + kept.nodes.size * dim
        step = n_f if self.path is None else max(1, _CHUNK_BYTES // (8 * width))
        for lo in range(0, n_f, step):
            hi = min(n_f, lo + step)
            X = np.asarray(self.Xf[lo:hi])
            if nodes_c is not None:
                disp[lo:hi] = nodes_c.displacements(X, fvalues[lo:hi]).reshape(hi - lo, -1, dim)
            if links_c is not None:
                U = links_c.displacements(X, fvalues[lo:hi])
                st, ss = np.empty((hi - lo, kept.links.size)), np.empty((hi - lo, kept.links.size))
                asm.link_fields_subset(kept.links, U,
                                       np.ascontiguousarray(self.Sf[lo:hi], dtype=float), a, b,
                                       zero_w, st, ss, np.empty(hi - lo))
                strain[lo:hi], stress[lo:hi] = st, ss
            if self.path is not None:
                for arr in (disp, strain, stress, *self.buffers[2:]):
                    if arr is not None:
                        _drop(arr)
        if self.path is not None:
            self._remove_buffers()
            disp, strain, stress = (None if arr is None else self._reopen(name)
                                    for name, arr in (("displacement", disp), ("strain", strain),
                                                      ("stress", stress)))
        out.update(displacement=disp, strain=strain, stress=stress)
        return out

    def _response(self, values: np.ndarray) -> np.ndarray:
        """The response at every output from the response part, by the same
        operations as :meth:`Assembly.fields_of` on the full state."""
        asm = self.asm
        if asm.scene.control == "force":
            c = _Compact(asm, np.unique(self.response_dofs // asm.dim), self.rcols)
            U = c.displacements(self.Xr, values)
            dofs = (c.nodes[:, None] * asm.dim + np.arange(asm.dim)).reshape(-1)
            pick = np.searchsorted(dofs, self.response_dofs)
            return U[:, pick] @ asm.response_weights[self.response_dofs]
        nodes = self.response_nodes
        c = _Compact(asm, nodes, self.rcols)
        U = c.displacements(self.Xr, values)
        links = self.rlinks
        a = np.searchsorted(nodes, asm.a[links]).astype(np.int64)
        b = np.searchsorted(nodes, asm.b[links]).astype(np.int64)
        n_t = self.n_t
        reaction = np.empty(n_t)
        asm.link_fields_subset(links, U, np.ascontiguousarray(self.Sr), a, b,
                               np.ascontiguousarray(asm._reaction_weights[:, links]),
                               np.empty((n_t, links.size)), np.empty((n_t, links.size)),
                               reaction)
        return reaction

    def _reactions_and_responses(self, values: np.ndarray) -> dict:
        """Reactions and every group's response at every output from the response
        part, by the same operations as :meth:`Assembly.fields_of` on the full state."""
        asm, n_t = self.asm, self.n_t
        links = asm._held_links
        nodes = self.held_nodes
        c = _Compact(asm, nodes, self.rcols)
        U = c.displacements(self.Xr, values)
        S = np.ascontiguousarray(self.Sr[:, np.searchsorted(self.rlinks, links)])
        # the fields loop over the held links alone: their forces added in the order
        # the full fields add them (link order), so the reactions are the same numbers
        held_row = asm._held_row[(nodes[:, None] * asm.dim + np.arange(asm.dim)).reshape(-1)]
        reactions = np.zeros((n_t, asm.held_dofs.size))
        asm.link_fields_subset(links, U, S, np.searchsorted(nodes, asm.a[links]).astype(np.int64),
                               np.searchsorted(nodes, asm.b[links]).astype(np.int64),
                               np.zeros((asm.dim, links.size)), np.empty((n_t, links.size)),
                               np.empty((n_t, links.size)), np.empty(n_t), held_row, reactions)
        out = {"reactions": reactions, "reaction_dofs": asm.reaction_dofs}
        if asm.groups is None:  # the one response: the caller's
            return out
        g = _Compact(asm, self.group_nodes, self.rcols)
        U = g.displacements(self.Xr, values)
        dofs = (self.group_nodes[:, None] * asm.dim + np.arange(asm.dim)).reshape(-1)
        pick = np.searchsorted(dofs, asm.response_rows)
        W = asm.response_matrix
        responses = np.where(asm.group_is_force, U[:, pick] @ W[asm.response_rows],
                             reactions @ W[asm.held_dofs])
        out["responses"] = responses
        return out

    def velocity(self) -> np.ndarray | None:
        """The Solution's ``velocity``: ``(n_kept_times, n_kept_nodes, dim)``, ``v`` on
        the massed dofs, ``0`` on clamped ones, NaN on the rest (as
        :meth:`~kelvinnet.assembly.inertia.Inertia.velocity_field`); ``None`` without
        mass or when no node is kept."""
        asm = self.asm
        if not asm.n_v:
            return None
        fixed = self.asm.scene.net.fixed
        if self.full:
            return asm.inertia.velocity_field(self.V, asm.free_dofs, fixed)
        nodes = self.kept.nodes
        if not nodes.size or not self.kept.times.size:
            return None
        dim = asm.dim
        dofs = (nodes[:, None] * dim + np.arange(dim)).reshape(-1)
        out = np.full((self.kept.times.size, dofs.size), np.nan)
        out[:, np.asarray(fixed).reshape(-1)[dofs]] = 0.0
        massed_dofs = asm.free_dofs[asm.inertia.massed][self.vcols]
        out[:, np.searchsorted(dofs, massed_dofs)] = self.V
        return out.reshape(self.kept.times.size, nodes.size, dim)

    def publish(self, name: str, array: np.ndarray | None) -> np.ndarray | None:
        """A field a method built itself, as the Solution holds it: written to its
        file and mapped back when streaming, else as it is."""
        if array is None or self.path is None:
            return array
        self.path.mkdir(parents=True, exist_ok=True)
        np.save(self.path / FIELD_FILES[name], np.ascontiguousarray(array))
        return self._reopen(name)

    def _array(self, name: str, shape: tuple[int, ...]) -> np.ndarray:
        if self.path is None:
            return output_array(shape)
        return self._file(FIELD_FILES[name], shape)

    def _reopen(self, name: str) -> np.ndarray:
        return np.load(self.path / FIELD_FILES[name], mmap_mode="r")

    def _remove_buffers(self) -> None:
        if self.path is None:
            return
        self._buffers = None
        for name in _BUFFER_FILES:
            (self.path / name).unlink(missing_ok=True)


def _drop(a: np.ndarray) -> None:
    """Write a file-mapped array's pages to its file and hand them back to the kernel
    (``MADV_DONTNEED``: the process no longer holds them; the next read faults them in
    from the file)."""
    base = a
    while base is not None and not isinstance(base, np.memmap):
        base = getattr(base, "base", None)
    if base is None:
        return
    base.flush()
    mm = getattr(base, "_mmap", None)
    advice = getattr(mmap, "MADV_DONTNEED", None)
    if mm is not None and advice is not None:
        mm.madvise(advice)
