"""Networks from node and link tables (CSV, JSON, mappings) and from networkx graphs.

Table schema (docs/data.md): the node table has the coordinate columns ``x`` [, ``y``
[, ``z``]], an optional integer ``id`` column, and any number of tag columns (0/1 or
true/false per node) that selectors may name; the link table has the columns ``a`` and
``b`` (node ids, or 0-based node row numbers when there is no ``id`` column).
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from .checks import read_text
from .network import Network, assemble_network
from .select import resolve

__all__ = ["network_from_table", "network_from_networkx", "read_table"]

_TRUE = {"1", "1.0", "true", "yes"}
_FALSE = {"0", "0.0", "false", "no"}
COORDINATES = ("x", "y", "z")


def read_table(table, what: str) -> tuple[dict[str, list], str]:
    """Columns of a CSV/JSON file or a mapping, as lists of raw values, and its label."""
    if isinstance(table, (str, Path)):
        path = Path(table)
        label, text = read_text(path, f"{what} file")
        if not text.strip():
            raise ValueError(f"{what} file {label} is empty")
        if path.suffix.lower() == ".json":
            try:
                data = json.loads(text)
            except json.JSONDecodeError as exc:
                raise ValueError(f"{what} file {label} is not valid JSON: {exc}") from None
            return _columns_of_json(data, f"{what} file {label}"), f"{what} file {label}"
        rows = list(csv.reader(text.splitlines()))
        header = [h.strip() for h in rows[0]]
        body = [r for r in rows[1:] if any(c.strip() for c in r)]
        for line, r in enumerate(body, start=2):
            if len(r) != len(header):
                raise ValueError(f"{what} file {label}, line {line}: {len(r)} fields, "
                                 f"the header has {len(header)}")
        return ({h: [r[i].strip() for r in body] for i, h in enumerate(header)},
                f"{what} file {label}")
    if hasattr(table, "keys"):
        return {str(k): list(np.asarray(table[k]).tolist()) for k in table.keys()}, what
    raise ValueError(f"{what} must be a CSV or JSON file name or a mapping of columns, got "
                     f"{type(table).__name__}")


def _columns_of_json(data, label: str) -> dict[str, list]:
    if isinstance(data, dict):
        return {str(k): list(v) if isinstance(v, list) else [v] for k, v in data.items()}
    if isinstance(data, list) and all(isinstance(r, dict) for r in data):
        keys = list(dict.fromkeys(k for r in data for k in r))
        missing = [i for i, r in enumerate(data) if set(r) != set(keys)]
        if missing:
            raise ValueError(f"{label}: record {missing[0]} lacks some of the keys {keys}")
        return {k: [r[k] for r in data] for k in keys}
    raise ValueError(f"{label}: expected a list of records or an object of columns")


def _numbers(values: list, column: str, label: str, integer: bool = False) -> np.ndarray:
    out = np.empty(len(values), dtype=np.int64 if integer else float)
    for i, v in enumerate(values):
        try:
            f = float(v)
        except (TypeError, ValueError):
            raise ValueError(f"{label}: column {column!r}, row {i + 1}: {v!r} is not a "
                             "number") from None
        if not np.isfinite(f) or (integer and f != int(f)):
            raise ValueError(f"{label}: column {column!r}, row {i + 1}: {v!r} is not "
                             f"{'an integer' if integer else 'a finite number'}")
        out[i] = int(f) if integer else f
    return out


def _flags(values: list, column: str, label: str) -> np.ndarray:
    out = np.empty(len(values), dtype=bool)
    for i, v in enumerate(values):
        s = str(v).strip().lower()
        if s not in _TRUE | _FALSE:
            raise ValueError(f"{label}: tag column {column!r}, row {i + 1}: {v!r} is not "
                             "0/1 or true/false")
        out[i] = s in _TRUE
    return out


def network_from_table(nodes, links, fixed, loaded, direction=None, *, fixed_axes=None,
                       name: str | None = None) -> Network:
    """See :meth:`Network.from_table`."""
    cols, nlabel = read_table(nodes, "nodes")
    coords = [c for c in COORDINATES if c in cols]
    if not coords or coords != list(COORDINATES[: len(coords)]):
        raise ValueError(f"{nlabel}: needs the coordinate columns x [, y [, z]], has "
                         f"{sorted(cols)}")
    X = np.column_stack([_numbers(cols[c], c, nlabel) for c in coords])
    if X.shape[0] == 0:
        raise ValueError(f"{nlabel} has no rows")
    ids = _numbers(cols["id"], "id", nlabel, integer=True) if "id" in cols else None
    if ids is not None and np.unique(ids).size != ids.size:
        raise ValueError(f"{nlabel}: the id column has duplicates")
    lcols, llabel = read_table(links, "links")
    if "a" not in lcols or "b" not in lcols:
        raise ValueError(f"{llabel}: needs the columns a and b, has {sorted(lcols)}")
    ends = np.column_stack([_numbers(lcols[c], c, llabel, integer=True) for c in "ab"])
    if ends.shape[0] == 0:
        raise ValueError(f"{llabel} has no rows: a network needs at least one link")
    if ids is not None:
        index = {int(k): i for i, k in enumerate(ids)}
        unknown = sorted({int(k) for k in ends.ravel()} - set(index))
        if unknown:
            raise ValueError(f"{llabel}: node ids {unknown[:5]} are not in {nlabel}")
        ends = np.vectorize(index.__getitem__, otypes=[np.int64])(ends)
    elif ends.min() < 0 or ends.max() >= X.shape[0]:
        raise ValueError(f"{llabel}: node rows must lie in 0..{X.shape[0] - 1} (the node "
                         "table has no id column)")

    def tag(label: str) -> np.ndarray:
        if label in COORDINATES[: len(coords)] or label == "id" or label not in cols:
            tags = sorted(set(cols) - set(coords) - {"id"})
            raise ValueError(f"{nlabel} has no tag column {label!r}; tag columns: "
                             f"{tags or 'none'}")
        return _flags(cols[label], label, nlabel)

    sel = dict(ids=ids, tag=tag, source=nlabel)
    fixed_nodes = resolve(fixed, X, what="fixed", **sel)
    loaded_nodes = resolve(loaded, X, what="loaded", **sel)
    label = name or (Path(nodes).stem if isinstance(nodes, (str, Path)) else "table")
    return assemble_network(X, ends, fixed_nodes, loaded_nodes, direction,
                            fixed_axes=fixed_axes, name=label, source=nlabel)


def network_from_networkx(graph, fixed, loaded, direction=None, *, pos="pos",
                          fixed_axes=None, name: str | None = None) -> Network:
    """See :meth:`Network.from_networkx`."""
    try:
        import networkx  # noqa: F401  (the graph came from it; say so if it is missing)
    except ImportError:
        raise ImportError("graphs need networkx: pip install 'kelvinnet[graph]'") from None
    if not hasattr(graph, "nodes") or not hasattr(graph, "edges"):
        raise ValueError(f"graph must be a networkx graph, got {type(graph).__name__}")
    labels = list(graph.nodes)
    if not labels:
        raise ValueError("graph has no nodes")
    if isinstance(pos, str):
        missing = [n for n in labels if pos not in graph.nodes[n]]
        if missing:
            raise ValueError(f"graph: nodes {missing[:5]} have no {pos!r} attribute (give "
                             "pos= a mapping node -> position, e.g. a networkx layout)")
        coords = [graph.nodes[n][pos] for n in labels]
    else:
        missing = [n for n in labels if n not in pos]
        if missing:
            raise ValueError(f"pos has no position for the nodes {missing[:5]}")
        coords = [pos[n] for n in labels]
    try:
        X = np.array([np.atleast_1d(np.asarray(c, dtype=float)) for c in coords])
    except ValueError:
        raise ValueError("graph: every position must have the same number of coordinates") \
            from None
    if X.ndim != 2 or not np.all(np.isfinite(X)):
        raise ValueError("graph: positions must be finite vectors of one length")
    index = {n: i for i, n in enumerate(labels)}
    edges = np.array([(index[u], index[v]) for u, v in graph.edges()], dtype=np.int64)
    if edges.size == 0:
        raise ValueError("graph has no edges: a network needs at least one link")
    if np.any(edges[:, 0] == edges[:, 1]):
        raise ValueError("graph has a self-loop: a link must join two different nodes")
    ids = np.empty(len(labels), dtype=object)
    ids[:] = labels

    def tag(label: str) -> np.ndarray:
        return np.array([bool(graph.nodes[n].get(label, False)) for n in labels])

    sel = dict(ids=ids, tag=tag, source="graph")
    fixed_nodes = resolve(fixed, X, what="fixed", **sel)
    loaded_nodes = resolve(loaded, X, what="loaded", **sel)
    return assemble_network(X, edges, fixed_nodes, loaded_nodes, direction,
                            fixed_axes=fixed_axes, name=name or "graph", source="graph")
