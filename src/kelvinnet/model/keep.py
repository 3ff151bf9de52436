"""What a solve keeps at its output times: the ``keep=`` argument of :func:`kelvinnet.solve`.

A solve reports the response at every output time.  The fields (nodal displacements,
link strains and stresses) are what fills memory on a large network: at every output,
one number per degree of freedom and two per link.  :class:`Keep` says which of them to
keep, and :func:`resolve_keep` turns that request into index arrays (:class:`Kept`),
checked against the network and the output times before any work starts.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .select import resolve

__all__ = ["Keep", "Kept", "resolve_keep", "KEEP_CHOICES"]

#: the strings ``keep=`` takes besides a :class:`Keep`
KEEP_CHOICES = ("all", "response")


@dataclass(frozen=True)
class Keep:
    """Which fields a solve keeps (``kn.solve(..., keep=kn.Keep(...))``).

    The response and the load are kept at every output time whatever this says; so
    are, on a scene with load groups, mass or damping, every group's response and the
    reactions.  With mass the velocities are kept like the displacements (on
    ``nodes`` at ``times``).

    Parameters
    ----------
    times : array_like, optional
        The output times at which the fields are kept, each one of the solve's
        ``t_eval`` (to within ``1e-9 t_end``); ``None``: every output time.
    nodes : selector or "all", optional
        The nodes whose displacements are kept: node indices, a boolean mask, or a
        callable of the reference positions (:mod:`kelvinnet.select`).
    links : array_like of int, boolean mask or "all", optional
        The links whose strain and stress are kept.  When ``nodes`` and ``links`` are
        both ``None`` every field is kept; when only one is given, the other field is
        not kept at all (``Solution.displacement`` or ``strain``/``stress`` is ``None``).
    path : str or Path, optional
        A directory to stream the kept fields into (created if missing): the solve
        writes them to ``.npy`` files there as it goes, so that memory holds no more
        than one output piece of them, and the Solution's fields are read-only maps
        of those files (``displacement.npy``, ``strain.npy``, ``stress.npy``).
    """

    times: object = None
    nodes: object = None
    links: object = None
    path: str | Path | None = None


@dataclass(frozen=True)
class Kept:
    """A :class:`Keep` resolved against a network and output times (``Solution.kept``).

    Attributes
    ----------
    times : ndarray of int
        Indices into ``Solution.t`` of the output times the fields are kept at.
    nodes : ndarray of int
        The nodes of ``Solution.displacement`` (its second axis), in this order.
    links : ndarray of int
        The links of ``Solution.strain`` and ``stress`` (their second axis).
    path : Path or None
        The directory the fields were streamed to.
    full : bool
        Every field at every output time (``keep="all"``).
    """

    times: np.ndarray
    nodes: np.ndarray
    links: np.ndarray
    path: Path | None = None
    full: bool = False

    def describe(self) -> str:
        """What was kept, in words (for messages about absent fields)."""
        if self.full:
            return "every field at every output time"
        if not self.nodes.size and not self.links.size:
            return "the response only"
        parts = []
        if self.nodes.size:
            parts.append(f"displacements of {self.nodes.size} node(s)")
        if self.links.size:
            parts.append(f"strain and stress of {self.links.size} link(s)")
        where = f" at {self.times.size} output time(s)"
        return " and ".join(parts) + where + (f", streamed to {self.path}" if self.path else "")


def _indices(name: str, value, n: int, what: str) -> np.ndarray:
    if isinstance(value, str):
        if value == "all":
            return np.arange(n)
        raise ValueError(f"keep: {name} must be {what} indices, a boolean mask or 'all', "
                         f"got {value!r}")
    arr = np.asarray(value)
    if arr.dtype == bool:
        if arr.shape != (n,):
            raise ValueError(f"keep: {name} as a boolean mask needs one entry per {what} "
                             f"({n}), got shape {arr.shape}")
        return np.flatnonzero(arr)
    arr = np.atleast_1d(arr)
    if arr.ndim != 1 or not (np.issubdtype(arr.dtype, np.integer) or arr.size == 0):
        raise ValueError(f"keep: {name} must be {what} indices (integers), got {value!r}")
    arr = arr.astype(np.int64)
    bad = arr[(arr < 0) | (arr >= n)]
    if bad.size:
        raise ValueError(f"keep: {name} indices {bad[:5].tolist()} lie outside 0..{n - 1}")
    return np.unique(arr)


def _times(value, t_eval: np.ndarray, t_end: float) -> np.ndarray:
    try:
        t = np.atleast_1d(np.asarray(value, dtype=float))
    except (TypeError, ValueError):
        raise ValueError(f"keep: times must be an array of output times, got {value!r}") from None
    if t.ndim != 1 or not np.all(np.isfinite(t)):
        raise ValueError(f"keep: times must be a one-dimensional array of finite output "
                         f"times, got {value!r}")
    tol = 1e-9 * max(t_end, 1.0)
    idx = np.searchsorted(t_eval, t)
    lo, hi = np.clip(idx - 1, 0, t_eval.size - 1), np.clip(idx, 0, t_eval.size - 1)
    pos = np.where(np.abs(t_eval[lo] - t) <= np.abs(t_eval[hi] - t), lo, hi)
    off = np.abs(t_eval[pos] - t) > tol
    if np.any(off):
        raise ValueError(f"keep: times {t[off][:5].tolist()} are not output times (t_eval)")
    return np.unique(pos).astype(np.int64)


def resolve_keep(keep, net, t_eval: np.ndarray, t_end: float) -> Kept:
    """The :class:`Kept` of ``keep`` (``"all"``, ``"response"`` or a :class:`Keep`) for a
    network and checked output times; a ``ValueError`` naming ``keep`` otherwise."""
    all_times = np.arange(t_eval.size)
    if isinstance(keep, str) or keep is None:
        if keep == "all":
            return Kept(all_times, np.arange(net.n_nodes), np.arange(net.n_links), full=True)
        if keep == "response":
            empty = np.zeros(0, dtype=np.int64)
            return Kept(empty, empty, empty)
        raise ValueError(f"keep must be one of {list(KEEP_CHOICES)} or a kelvinnet.Keep, "
                         f"got {keep!r}")
    if not isinstance(keep, Keep):
        raise ValueError(f"keep must be one of {list(KEEP_CHOICES)} or a kelvinnet.Keep, "
                         f"got {type(keep).__name__}")
    times = all_times if keep.times is None else _times(keep.times, t_eval, t_end)
    if keep.nodes is None and keep.links is None:
        nodes, links = np.arange(net.n_nodes), np.arange(net.n_links)
    else:
        empty = np.zeros(0, dtype=np.int64)
        if keep.nodes is None:
            nodes = empty
        elif isinstance(keep.nodes, str) or not callable(keep.nodes):
            nodes = _indices("nodes", keep.nodes, net.n_nodes, "node")
        else:
            nodes = resolve(keep.nodes, np.asarray(net.positions), what="keep: nodes",
                            source="the network")
        links = empty if keep.links is None else _indices("links", keep.links, net.n_links,
                                                          "link")
    path = None
    if keep.path is not None:
        if not isinstance(keep.path, (str, Path)) or not str(keep.path):
            raise ValueError(f"keep: path must be a directory name, got {keep.path!r}")
        path = Path(keep.path)
        if path.exists() and not path.is_dir():
            raise ValueError(f"keep: path {str(path)!r} exists and is not a directory")
    full = (path is None and times.size == t_eval.size and nodes.size == net.n_nodes
            and links.size == net.n_links)
    return Kept(times.astype(np.int64), nodes.astype(np.int64), links.astype(np.int64),
                path, full)
