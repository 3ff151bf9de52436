"""Networks from meshes (through meshio): every unique edge of the cells is a link.

Triangles, quads, tetrahedra, hexahedra, wedges and pyramids contribute their edges;
``line`` cells are links as they are; ``vertex`` cells carry no link (only tags).
An edge shared by several cells is one link.  Points that no cell uses are dropped
(the rest keep their order).  The network's dimension is 3 when the mesh has
volume cells, else the number of leading coordinates that are not constant over the
points (a planar mesh written with ``z = 0`` is 2-D), unless ``dim`` is given.
"""

from __future__ import annotations

import contextlib
import io
from pathlib import Path

import numpy as np

from .network import Network, assemble_network
from .select import resolve

__all__ = ["network_from_mesh", "CELL_EDGES"]

#: Local edges of each linear cell type (VTK / meshio node order).
CELL_EDGES: dict[str, tuple[tuple[int, int], ...]] = {
    "line": ((0, 1),),
    "triangle": ((0, 1), (1, 2), (2, 0)),
    "quad": ((0, 1), (1, 2), (2, 3), (3, 0)),
    "tetra": ((0, 1), (1, 2), (2, 0), (0, 3), (1, 3), (2, 3)),
    "pyramid": ((0, 1), (1, 2), (2, 3), (3, 0), (0, 4), (1, 4), (2, 4), (3, 4)),
    "wedge": ((0, 1), (1, 2), (2, 0), (3, 4), (4, 5), (5, 3), (0, 3), (1, 4), (2, 5)),
    "hexahedron": ((0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4),
                   (0, 4), (1, 5), (2, 6), (3, 7)),
}
_CELL_DIM = {"vertex": 0, "line": 1, "triangle": 2, "quad": 2, "tetra": 3, "pyramid": 3,
             "wedge": 3, "hexahedron": 3}


def _meshio():
    try:
        import meshio
    except ImportError:
        raise ImportError("reading meshes needs meshio: pip install 'kelvinnet[mesh]'") from None
    return meshio


def _read(mesh_or_path) -> tuple[object, str]:
    meshio = _meshio()
    if isinstance(mesh_or_path, meshio.Mesh):
        return mesh_or_path, "the mesh given"
    if not isinstance(mesh_or_path, (str, Path)):
        raise ValueError(f"mesh must be a file name or a meshio.Mesh, got "
                         f"{type(mesh_or_path).__name__}")
    path = Path(mesh_or_path)
    if not path.is_file():
        raise ValueError(f"mesh file {str(path)!r} does not exist")
    if path.stat().st_size == 0:
        raise ValueError(f"mesh file {str(path)!r} is empty")
    # meshio prints its reader errors on stdout and then calls sys.exit(1) when no
    # reader takes the file: keep both from reaching the user's process.
    said = io.StringIO()
    try:
        with contextlib.redirect_stdout(said), contextlib.redirect_stderr(said):
            mesh = meshio.read(path)
    except (Exception, SystemExit) as exc:  # ReadError, KeyError, ValueError, exit...
        detail = " ".join(said.getvalue().split()) or f"{type(exc).__name__}: {exc}"
        raise ValueError(f"mesh file {str(path)!r} cannot be read by meshio ({detail})") from None
    return mesh, repr(str(path))


def network_from_mesh(mesh_or_path, fixed, loaded, direction=None, *, fixed_axes=None,
                      dim: int | None = None, name: str | None = None) -> Network:
    """Build a :class:`Network` from a mesh file or a ``meshio.Mesh``.

    See :meth:`Network.from_mesh` for the parameters.
    """
    mesh, source = _read(mesh_or_path)
    points = np.asarray(mesh.points, dtype=float)
    if points.ndim != 2 or points.shape[0] == 0:
        raise ValueError(f"mesh {source} has no points")
    if not np.all(np.isfinite(points)):
        raise ValueError(f"mesh {source} has non-finite point coordinates")
    blocks = [(b.type, np.asarray(b.data, dtype=np.int64)) for b in mesh.cells]
    unknown = sorted({t for t, _ in blocks if t not in CELL_EDGES and t != "vertex"})
    if unknown:
        raise ValueError(f"mesh {source} has cells of type {unknown}; kelvinnet takes the "
                         f"edges of {sorted(CELL_EDGES)} (higher-order cells: convert "
                         "them to linear ones first)")
    pairs = [data[:, list(edge)] for kind, data in blocks if kind in CELL_EDGES and data.size
             for edge in CELL_EDGES[kind]]
    if not pairs:
        raise ValueError(f"mesh {source} has no edges: it holds no line, surface or volume "
                         f"cell (cell types: {sorted({t for t, _ in blocks}) or 'none'})")
    edges = np.sort(np.concatenate(pairs), axis=1)
    if np.any(edges[:, 0] == edges[:, 1]):
        raise ValueError(f"mesh {source} has a degenerate cell (an edge from a point to itself)")
    if edges.min() < 0 or edges.max() >= points.shape[0]:
        raise ValueError(f"mesh {source} has cells that refer to points outside "
                         f"0..{points.shape[0] - 1}")
    edges = np.unique(edges, axis=0)

    if dim is None:
        if any(_CELL_DIM.get(t, 0) == 3 for t, _ in blocks):
            dim = 3
        else:
            varying = np.flatnonzero(np.ptp(points, axis=0) > 0)
            dim = int(varying.max()) + 1 if varying.size else 1
    if dim not in (1, 2, 3) or dim > points.shape[1]:
        raise ValueError(f"dim must be 1, 2 or 3 (at most the mesh's {points.shape[1]} "
                         f"coordinates), got {dim!r}")
    X = points[:, :dim]

    def tag(label: str) -> np.ndarray:
        return _tag_mask(mesh, blocks, label, source)

    fixed_nodes = resolve(fixed, X, what="fixed", source=f"mesh {source}", tag=tag)
    loaded_nodes = resolve(loaded, X, what="loaded", source=f"mesh {source}", tag=tag)

    # Drop points no cell uses, renumbering the rest in order.
    used = np.zeros(points.shape[0], dtype=bool)
    used[edges.ravel()] = True
    new = np.cumsum(used) - 1
    for what, nodes in (("fixed", fixed_nodes), ("loaded", loaded_nodes)):
        if not used[nodes].any():
            raise ValueError(f"{what} (in mesh {source}): every node it selects lies on no "
                             "cell of the mesh")
    fixed_nodes = new[fixed_nodes[used[fixed_nodes]]]
    loaded_nodes = new[loaded_nodes[used[loaded_nodes]]]
    dropped = int((~used).sum())
    label = name or (Path(mesh_or_path).name if isinstance(mesh_or_path, (str, Path)) else "mesh")
    if dropped:
        label += f" ({dropped} unused points dropped)"
    return assemble_network(X[used], new[edges], fixed_nodes, loaded_nodes, direction,
                            fixed_axes=fixed_axes, name=label, source=f"mesh {source}")


def _tag_mask(mesh, blocks, label: str, source: str) -> np.ndarray:
    """Points of a point set, of the cells of a cell set, or of a gmsh physical group."""
    n = len(mesh.points)
    mask = np.zeros(n, dtype=bool)
    if label in (mesh.point_sets or {}):
        mask[np.asarray(mesh.point_sets[label], dtype=np.int64)] = True
        return mask
    if label in (mesh.cell_sets or {}):
        for (_, data), cells in zip(blocks, mesh.cell_sets[label]):
            if cells is not None and len(cells):
                mask[data[np.asarray(cells, dtype=np.int64)].ravel()] = True
        return mask
    field = (mesh.field_data or {}).get(label)
    physical = (mesh.cell_data or {}).get("gmsh:physical")
    if field is not None and physical is not None:
        number, group_dim = int(field[0]), int(field[1]) if len(field) > 1 else None
        for (kind, data), tags in zip(blocks, physical):
            if group_dim is not None and _CELL_DIM.get(kind) != group_dim:
                continue
            mask[data[np.asarray(tags) == number].ravel()] = True
        return mask
    names = sorted(set(mesh.point_sets or {}) | set(mesh.cell_sets or {})
                   | (set(mesh.field_data or {}) if physical is not None else set()))
    raise ValueError(f"mesh {source} has no point set, cell set or physical group called "
                     f"{label!r}; it has {names or 'no tags'}")
