"""Loads per node: load groups, each with its own nodes, direction, history and control.

A :class:`LoadGroup` is what a user writes; :class:`GroupedLoad` is what a
:class:`~kelvinnet.model.scene.Scene` keeps once the groups are resolved against the
network: every group's nodes as indices, one vector per node, and the degrees of
freedom each group drives.  Its load value is a 1-D array, one entry per group, and
its pieces are those between the union of every group's breakpoints
(:class:`GroupPiece`), so a solver still restarts at every jump or kink of every group
and evaluates each group's own formula on each piece.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from .checks import check_choice, check_finite_array
from .loads import Load, Piece
from .select import resolve

__all__ = ["LoadGroup", "GroupedLoad", "GroupPiece", "ResolvedGroup", "CONTROLS"]

CONTROLS = ("force", "displacement")


@dataclass(frozen=True, eq=False)
class LoadGroup:
    """A set of nodes driven by one load history.

    Parameters
    ----------
    nodes : selector
        Node indices, a boolean mask with one entry per node, or a callable of the
        reference positions returning such a mask (:mod:`kelvinnet.select`).
    history : Load
        ``Step``, ``OnOff``, ``Cosine``, ``Triangle`` or ``Table``.
    direction : array_like, shape (dim,), optional
        Direction of the load at every node of the group, scaled to unit length;
        default the network's load direction.
    vectors : array_like, shape (n_group_nodes, dim), optional
        One vector per node instead of ``direction`` (not scaled): the load at node
        ``i`` is ``history(t) * vectors[i]``.  Rows follow ``nodes`` as given when
        ``nodes`` is a list of indices, else ascending node index.
    control : {"force", "displacement"}
        ``"force"``: the history is the force per node along the direction (or
        ``history(t) * vectors[i]``).  ``"displacement"``: the history prescribes the
        displacement component along the direction (the node's displacement is
        ``history(t) * vectors[i]``); each node's direction or vector must lie along
        one coordinate axis (a prescribed direction off the axes would need a change
        of coordinates, which is not done).

    Raises
    ------
    ValueError
        Naming the parameter: ``history`` not a Load, ``direction`` zero or not finite,
        both ``direction`` and ``vectors``, an unknown ``control``.  Node ranges, the
        shape of ``vectors`` and overlaps are checked by the Scene.
    """

    nodes: object
    history: Load
    direction: object = None
    vectors: object = None
    control: str = "force"

    def __post_init__(self) -> None:
        if not isinstance(self.history, Load) or isinstance(self.history, GroupedLoad):
            raise ValueError(f"history must be a Load (Step, OnOff, Cosine, Triangle, Table), "
                             f"got {self.history!r}")
        check_choice("control", self.control, CONTROLS)
        if self.nodes is None:
            raise ValueError("nodes must select at least one node, got None")
        if self.direction is not None and self.vectors is not None:
            raise ValueError("give direction or vectors, not both")
        if self.direction is not None:
            d = check_finite_array("direction", self.direction).reshape(-1)
            norm = float(np.linalg.norm(d))
            if norm == 0.0:
                raise ValueError(f"direction must be non-zero, got {self.direction!r}")
            d = d / norm
            d.setflags(write=False)
            object.__setattr__(self, "direction", d)
        if self.vectors is not None:
            v = check_finite_array("vectors", self.vectors)
            v.setflags(write=False)
            object.__setattr__(self, "vectors", v)


@dataclass(frozen=True, eq=False)
class ResolvedGroup:
    """A :class:`LoadGroup` resolved against a network.

    ``nodes`` (int, shape (n,)), ``vectors`` (shape (n, dim)), ``dof_node`` and
    ``dof_axis`` (the degrees of freedom the group drives: every non-zero vector
    component), ``dof_coef`` (that component), ``unit`` (the vectors scaled to unit
    length) and ``dof_unit`` (its component at each driven dof, for the response).
    """

    nodes: np.ndarray
    vectors: np.ndarray
    unit: np.ndarray
    history: Load
    control: str
    dof_node: np.ndarray
    dof_axis: np.ndarray
    dof_coef: np.ndarray
    dof_unit: np.ndarray


def _resolve_nodes(group: LoadGroup, X: np.ndarray, what: str) -> np.ndarray:
    sel = group.nodes
    arr = None if callable(sel) or isinstance(sel, str) else np.asarray(sel)
    if arr is not None and arr.dtype != bool and group.vectors is not None:
        # vectors follow the order given: keep it (and refuse repeats, which a mask hides)
        resolve(sel, X, what=what, source="the network")  # range and emptiness checks
        order = np.atleast_1d(arr).astype(np.int64)
        if np.unique(order).size != order.size:
            raise ValueError(f"{what}: a node is listed twice: {order.tolist()}")
        return order
    return resolve(sel, X, what=what, source="the network")


def resolve_groups(groups, net) -> tuple[ResolvedGroup, ...]:
    """Resolve and check ``groups`` against ``net`` (every error names ``load[i]``)."""
    if isinstance(groups, LoadGroup):
        groups = [groups]
    groups = list(groups)
    if not groups:
        raise ValueError("load must be a Load or a non-empty list of LoadGroup")
    X, dim, fixed = net.positions, net.dim, net.fixed
    owner = np.full((net.n_nodes, dim), -1, dtype=np.int64)
    out = []
    for g, group in enumerate(groups):
        what = f"load[{g}]"
        if not isinstance(group, LoadGroup):
            raise ValueError(f"{what} must be a LoadGroup, got {group!r}")
        nodes = _resolve_nodes(group, X, f"{what}.nodes")
        if group.vectors is not None:
            vectors = np.asarray(group.vectors, dtype=float)
            if vectors.shape != (nodes.size, dim):
                raise ValueError(f"{what}.vectors must have shape ({nodes.size}, {dim}) "
                                 f"(one per selected node), got {vectors.shape}")
            norms = np.linalg.norm(vectors, axis=1)
            if np.any(norms == 0):
                raise ValueError(f"{what}.vectors: the vector of node "
                                 f"{int(nodes[np.argmax(norms == 0)])} is zero")
        else:
            d = net.direction if group.direction is None else group.direction
            if d.shape != (dim,):
                raise ValueError(f"{what}.direction must have {dim} components, got {d.size}")
            vectors = np.tile(d, (nodes.size, 1))
            norms = np.ones(nodes.size)
        on = vectors != 0
        if group.control == "displacement" and np.any(on.sum(axis=1) != 1):
            i = int(nodes[np.argmax(on.sum(axis=1) != 1)])
            raise ValueError(f"{what}: control='displacement' needs each node's direction "
                             f"along one coordinate axis (node {i} has "
                             f"{vectors[np.argmax(on.sum(axis=1) != 1)].tolist()}); a "
                             "prescribed direction off the axes is not supported")
        row, axis = np.nonzero(on)
        dof_node = nodes[row]
        held = fixed[dof_node, axis]
        if np.any(held):
            k = int(np.argmax(held))
            raise ValueError(f"{what}: node {int(dof_node[k])} is clamped along axis "
                             f"{int(axis[k])}, which the group drives")
        prev = owner[dof_node, axis]
        if np.any(prev >= 0):
            k = int(np.argmax(prev >= 0))
            raise ValueError(f"{what}: node {int(dof_node[k])} along axis {int(axis[k])} "
                             f"already belongs to load[{int(prev[k])}] (a degree of "
                             "freedom belongs to at most one group)")
        owner[dof_node, axis] = g
        for a in (nodes, vectors, dof_node, axis):
            a.setflags(write=False)
        unit = vectors / norms[:, None]
        unit.setflags(write=False)
        coef, coef_unit = vectors[row, axis], unit[row, axis]
        coef.setflags(write=False)
        coef_unit.setflags(write=False)
        out.append(ResolvedGroup(nodes, vectors, unit, group.history, group.control,
                                 dof_node, axis, coef, coef_unit))
    return tuple(out)


@dataclass(frozen=True)
class GroupPiece(Piece):
    """A piece of a :class:`GroupedLoad`: on ``[start, stop)`` every group is on one of
    its own pieces.  ``value(t)`` and ``rate(t)`` have shape ``t.shape + (n_groups,)``;
    ``time_scale`` is the fastest group's."""

    @property
    def affine(self):
        """``(value(start), slope)`` as arrays when every group's piece is affine (each
        group's value at this piece's start, which a group's own piece may precede)."""
        parts = getattr(self.value, "parts", None)
        if parts is None or any(p.affine is None for p in parts):
            return None
        return (np.array([float(p.value(self.start)) for p in parts]),
                np.array([p.affine[1] for p in parts]))


class _Stacked:
    """``t -> [f_g(t) for g]`` stacked on a last axis."""

    def __init__(self, parts: list[Piece], which: str) -> None:
        self.parts = parts
        self._fs: list[Callable] = [getattr(p, which) for p in parts]

    def __call__(self, t):
        t = np.asarray(t, dtype=float)
        return np.stack([np.broadcast_to(np.asarray(f(t), dtype=float), t.shape)
                         for f in self._fs], axis=-1)


class GroupedLoad(Load):
    """The load of a scene with several :class:`LoadGroup`: its value is one number per
    group (force per node, or prescribed displacement, by each group's control)."""

    def __init__(self, groups: tuple[ResolvedGroup, ...]) -> None:
        self.groups = tuple(groups)

    @property
    def n_groups(self) -> int:
        return len(self.groups)

    @property
    def controls(self) -> tuple[str, ...]:
        return tuple(g.control for g in self.groups)

    @property
    def amplitude(self) -> float:
        return float(max(g.history.peak for g in self.groups))

    @property
    def peak(self) -> np.ndarray:
        """Each group's ``|history|`` bound (shape ``(n_groups,)``)."""
        return np.array([g.history.peak for g in self.groups], dtype=float)

    @property
    def time_scale(self) -> float:
        return min(g.history.time_scale for g in self.groups)

    def _combine(self, start: float, stop: float, parts: list[Piece]) -> GroupPiece:
        return GroupPiece(start, stop, _Stacked(parts, "value"), _Stacked(parts, "rate"),
                          min(p.time_scale for p in parts))

    def pieces(self, t_end: float) -> list[Piece]:
        per = [g.history.pieces(t_end) for g in self.groups]
        starts = sorted({p.start for ps in per for p in ps})
        out = []
        for i, s in enumerate(starts):
            stop = starts[i + 1] if i + 1 < len(starts) else float(t_end)
            parts = [next(p for p in reversed(ps) if p.start <= s) for ps in per]
            out.append(self._combine(s, stop, parts))
        return out

    def closing_piece(self, t_end: float) -> Piece | None:
        closing = [g.history.closing_piece(t_end) for g in self.groups]
        if all(c is None for c in closing):
            return None
        last = [g.history.pieces(t_end)[-1] for g in self.groups]
        parts = [c if c is not None else p for c, p in zip(closing, last)]
        t_end = float(t_end)
        return self._combine(t_end, t_end, parts)

    def __call__(self, t) -> np.ndarray:
        """Every group's value at ``t``: shape ``t.shape + (n_groups,)``."""
        t = np.asarray(t, dtype=float)
        return np.stack([g.history(t) for g in self.groups], axis=-1)

    def __repr__(self) -> str:
        return f"GroupedLoad({self.n_groups} groups: {', '.join(self.controls)})"
