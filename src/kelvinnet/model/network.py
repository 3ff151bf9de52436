"""Networks of modified Kelvin devices: nodes, links, supports and loaded nodes."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .arrays import unique_sorted
from .checks import check_finite_array

__all__ = ["Network", "device", "chain", "lattice", "lattice3d", "connected_components"]


def _frozen(a: np.ndarray) -> np.ndarray:
    # A copy: freezing the caller's own array would make their later writes fail.
    a = np.array(a, order="C", copy=True)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class Network:
    """An immutable network: every link is one modified Kelvin device.

    Parameters
    ----------
    positions : array_like, shape (n_nodes, dim)
        Reference positions ``X`` (``dim`` is 1, 2 or 3).
    links : array_like of int, shape (n_links, 2)
        Node pairs ``(a, b)``; the reference length is ``|X_b - X_a|``.
    fixed : array_like of bool, shape (n_nodes, dim)
        Clamped degrees of freedom (zero displacement).
    loaded : array_like of int
        Nodes that carry the load (the same force, or displacement, on each).
    direction : array_like, shape (dim,)
        Unit direction of the load.
    name : str
        Label for summaries.
    """

    positions: np.ndarray
    links: np.ndarray
    fixed: np.ndarray
    loaded: np.ndarray
    direction: np.ndarray
    name: str = "network"

    def __post_init__(self) -> None:
        X = check_finite_array("positions", self.positions)
        if X.ndim == 1:
            X = X[:, None]
        if X.ndim != 2 or X.shape[1] not in (1, 2, 3):
            raise ValueError(f"positions must have shape (n_nodes, 1, 2 or 3), got {X.shape}")
        n, dim = X.shape
        links = np.asarray(self.links)
        if links.ndim != 2 or links.shape[1] != 2 or links.shape[0] == 0:
            raise ValueError(f"links must have shape (n_links, 2) with n_links >= 1, got {links.shape}")
        if not np.issubdtype(links.dtype, np.integer):
            raise ValueError("links must hold integer node indices")
        # Validation is linear in the size and copies nothing it need not: a network of
        # millions of links must be cheap to build, so that a solve too big for the
        # machine is refused at once (kelvinnet.assembly.estimate), not after minutes.
        links = np.ascontiguousarray(links, dtype=np.int64)
        if links.min() < 0 or links.max() >= n:
            raise ValueError(f"links refer to nodes outside 0..{n - 1}")
        a, b = links[:, 0], links[:, 1]
        if np.any(a == b):
            raise ValueError("links must join two different nodes")
        length2 = np.zeros(a.size)
        for c in range(dim):  # by component: gathers from a contiguous column are fastest
            column = np.ascontiguousarray(X[:, c])
            length2 += (column.take(b) - column.take(a)) ** 2
        if not np.all(length2 > 0):
            raise ValueError("links must have positive reference length (coincident nodes)")
        fixed = np.asarray(self.fixed, dtype=bool)
        if fixed.shape != (n, dim):
            raise ValueError(f"fixed must have shape {(n, dim)}, got {fixed.shape}")
        linked = np.zeros(n, dtype=bool)
        linked[a] = True
        linked[b] = True
        if not linked.all():
            raise ValueError(f"nodes with no link: {np.flatnonzero(~linked).tolist()}")
        if not fixed.any():
            raise ValueError("the network has no clamped node: rigid-body motion is unconstrained")
        loaded = np.atleast_1d(np.asarray(self.loaded))
        if loaded.size and not np.issubdtype(loaded.dtype, np.integer):
            raise ValueError(f"loaded must hold integer node indices, got {self.loaded!r}")
        loaded = unique_sorted(loaded.astype(np.int64))
        if loaded.size == 0 or loaded.min() < 0 or loaded.max() >= n:
            raise ValueError("loaded must list at least one node index of the network")
        direction = check_finite_array("direction", self.direction).reshape(-1)
        if direction.shape != (dim,) or not np.isclose(np.linalg.norm(direction), 1.0):
            raise ValueError(f"direction must be a unit vector of length {dim}")
        if np.any(fixed[loaded] & (direction != 0)):
            raise ValueError("a loaded node is clamped along the load direction")
        for field, value in (("positions", X), ("links", links), ("fixed", fixed),
                             ("loaded", loaded), ("direction", direction)):
            object.__setattr__(self, field, _frozen(value))

    def components(self) -> np.ndarray:
        """Label of each node's connected part (through links), ``0 .. n_parts - 1``."""
        return connected_components(self.n_nodes, self.links)

    def floating_nodes(self, constrained: np.ndarray, label: np.ndarray | None = None) -> np.ndarray:
        """Nodes with no path through links to a node in ``constrained`` (a boolean
        mask over nodes): the parts of the network that could move as a rigid body.
        ``label`` is :meth:`components`, if already computed."""
        label = self.components() if label is None else label
        anchored = np.zeros(label.max() + 1, dtype=bool)
        anchored[label[constrained]] = True
        return np.flatnonzero(~anchored[label])

    def free_rigid_modes(self, constrained: np.ndarray, label: np.ndarray | None = None) -> list[str]:
        """The infinitesimal rigid-body motions of a connected part that move no
        constrained degree of freedom, named: ``"translation along x"``,
        ``"rotation about an axis parallel to z at x = 0, y = 0"`` (3-D),
        ``"rotation in the plane about the point (1, 1)"`` (2-D), or a rotation or
        screw motion about an oblique axis given by its direction and a point on it.
        An empty list when every part is held.

        Parameters
        ----------
        constrained : array of bool, shape (n_nodes, dim)
            Clamped or prescribed degrees of freedom.
        label : array of int, optional
            :meth:`components`, if already computed.

        Notes
        -----
        Such a motion leaves every link's linear strain at zero, so the tangent at the
        reference state is singular whatever the strain measure.  A mechanism that is
        not a rigid motion (a network that is not rigid) is not detected here.
        """
        X, dim = self.positions, self.dim
        constrained = np.asarray(constrained, dtype=bool).reshape(X.shape)
        label = self.components() if label is None else label
        n_parts = int(label.max()) + 1
        count = np.bincount(label, minlength=n_parts).astype(float)
        centre = np.stack([np.bincount(label, X[:, c], n_parts) for c in range(dim)], axis=1)
        centre /= count[:, None]
        # Rotations about the part's centroid, scaled by its size so that translations
        # and rotations are comparable columns.
        rel = X - centre[label]
        extent = np.abs(rel).max(axis=1)
        if n_parts == 1:  # the common case; ufunc.at is slow on a million nodes
            size = np.array([extent.max()])
        else:
            size = np.zeros(n_parts)
            np.maximum.at(size, label, extent)
        size[size == 0] = 1.0
        rel /= size[label][:, None]
        n_rot = {1: 0, 2: 1, 3: 3}[dim]
        axes_rot = (2,) if dim == 2 else tuple(range(n_rot))
        # rows[j, m]: rigid mode m (translations, then rotations) at constrained dof j;
        # built for the constrained dofs only (a million-node network stays cheap)
        node, axis = np.nonzero(constrained)
        rows = np.zeros((node.size, dim + n_rot))
        rows[np.arange(node.size), axis] = 1.0
        r3 = np.zeros((node.size, 3))
        r3[:, :dim] = rel[node]
        for m, c in enumerate(axes_rot):
            rows[:, dim + m] = np.cross(np.eye(3)[c], r3)[np.arange(node.size), axis]
        gram = np.zeros((n_parts, dim + n_rot, dim + n_rot))
        np.add.at(gram, label[node], rows[:, :, None] * rows[:, None, :])
        names = []
        for part in range(n_parts):
            value, vector = np.linalg.eigh(gram[part])
            null = vector[:, value <= 1e-10 * max(value.max(), 1.0)]
            if null.shape[1] == 0:
                continue
            where = "" if n_parts == 1 else f" (the part holding node {int(np.argmax(label == part))})"
            found = self._name_modes(null, dim, axes_rot, centre[part], size[part])
            names += [f"{name}{where}" for name in found]
        return names

    @staticmethod
    def _name_modes(null: np.ndarray, dim: int, axes_rot: tuple, centre, size) -> list[str]:
        """Names for a basis of free rigid modes (columns of ``null``: translation
        coefficients, then scaled rotation coefficients)."""
        letters = "xyz"
        names, spanned = [], np.zeros((null.shape[0], 0))
        projector = null @ null.T
        for a in range(dim):
            e = np.eye(null.shape[0])[a]
            if np.linalg.norm(e - projector @ e) < 1e-8:
                names.append(f"translation along {letters[a]}")
                spanned = np.column_stack([spanned, e])
        n_t = dim
        for m, c in enumerate(axes_rot):
            # A pure rotation about an axis parallel to e_c: rotation part e_c only.
            target = np.zeros(len(axes_rot))
            target[m] = 1.0
            y, *_ = np.linalg.lstsq(null[n_t:], target, rcond=None)
            v = null @ y
            if np.linalg.norm(v[n_t:] - target) > 1e-8:
                continue
            t = np.zeros(3)
            t[:dim] = v[:n_t]
            w = np.eye(3)[c]
            if abs(t @ w) > 1e-8 and f"translation along {letters[c]}" not in names:
                continue  # a screw motion, named below
            point = np.zeros(3)
            point[:dim] = centre
            point += size * np.cross(w, t - (t @ w) * w)  # u = w x (X - p) with t = w x (c - p)
            point[np.abs(point) < 1e-9 * size] = 0.0  # no -4e-16 in a message
            if dim == 2:
                names.append(f"rotation in the plane about the point ({point[0]:.6g}, {point[1]:.6g})")
            else:
                at = ", ".join(f"{letters[a]} = {point[a]:.6g}" for a in range(3) if a != c)
                names.append(f"rotation about an axis parallel to {letters[c]} at {at}")
            spanned = np.column_stack([spanned, v])
        # What the named modes leave over (3-D only: in 2-D the one rotation is named
        # above): rotations about oblique axes, or screws.  Each is u = t + w x (X - c)
        # with w = s / size, about the axis through c + w x t / |w|^2 along w.
        rest = null
        if spanned.size:
            basis = np.linalg.qr(spanned)[0]
            rest = null - basis @ (basis.T @ null)
        u, sv, _ = np.linalg.svd(rest, full_matrices=False)
        for v in u[:, sv > 1e-6].T:
            t, w = v[:n_t], v[n_t:] / size
            axis = w / np.linalg.norm(w)
            axis *= np.sign(axis[np.flatnonzero(np.abs(axis) > 1e-9)[0]])  # first non-zero > 0
            point = centre + np.cross(w, t) / (w @ w)
            point[np.abs(point) < 1e-9 * size] = 0.0
            axis[np.abs(axis) < 1e-9] = 0.0
            kind = "screw motion" if abs(t @ axis) > 1e-8 * np.linalg.norm(v) else "rotation"
            names.append(f"{kind} about the axis along ({', '.join(f'{a:.6g}' for a in axis)}) "
                         f"through ({', '.join(f'{p:.6g}' for p in point)})")
        return names

    @property
    def dim(self) -> int:
        return int(self.positions.shape[1])

    @property
    def n_nodes(self) -> int:
        return int(self.positions.shape[0])

    @property
    def n_links(self) -> int:
        return int(self.links.shape[0])

    @property
    def lengths(self) -> np.ndarray:
        """Reference link lengths ``L_k``."""
        return np.linalg.norm(self.positions[self.links[:, 1]] - self.positions[self.links[:, 0]], axis=1)

    def __repr__(self) -> str:
        return f"Network({self.name}: {self.n_nodes} nodes, {self.n_links} links, dim {self.dim})"

    # -- from the user's own data (docs/data.md) ------------------------------------
    @classmethod
    def from_mesh(cls, mesh, fixed, loaded, direction=None, *, fixed_axes=None,
                  dim: int | None = None, name: str | None = None) -> "Network":
        """A network whose links are the unique edges of a mesh's cells (needs meshio).

        Parameters
        ----------
        mesh : str, Path or meshio.Mesh
            Any file meshio reads (``.msh``, ``.vtu``, ``.inp``, ``.med``, ...), or a mesh.
            Triangles, quads, tetrahedra, hexahedra, wedges and pyramids give their
            edges; ``line`` cells are links as they are.  Points on no cell are dropped.
        fixed, loaded : selector
            Clamped nodes and loaded nodes (:mod:`kelvinnet.model.select`): mesh point
            indices, a boolean mask over the points, a callable of the positions
            (``kn.select.box``, ``kn.select.plane``), or the name of a point set, a cell
            set or a gmsh physical group.
        direction : array_like, shape (dim,), optional
            Load direction (scaled to unit length); default ``+e_dim`` (+y in 2-D, +z in 3-D).
        fixed_axes : sequence of int, optional
            The axes clamped at the fixed nodes; default all of them.
        dim : {1, 2, 3}, optional
            Default: 3 with volume cells, else the coordinates that vary over the points.
        name : str, optional

        Raises
        ------
        ValueError
            Naming the file: it is missing, empty or unreadable, has no edges or cell
            types without edges kelvinnet knows, or a selector picks no node.
        ImportError
            meshio is not installed (``pip install 'kelvinnet[mesh]'``).

        Notes
        -----
        Quad and hexahedral meshes give the cells' sides only, which is not a rigid
        network (each cell can shear); triangulate them for a rigid one.
        """
        from .mesh import network_from_mesh
        return network_from_mesh(mesh, fixed, loaded, direction, fixed_axes=fixed_axes,
                                 dim=dim, name=name)

    @classmethod
    def from_table(cls, nodes, links, fixed, loaded, direction=None, *, fixed_axes=None,
                   name: str | None = None) -> "Network":
        """A network from a node table and a link table (CSV or JSON files, or mappings).

        Parameters
        ----------
        nodes : str, Path or mapping
            Columns ``x`` [, ``y`` [, ``z``]] (the coordinates present set ``dim``), an
            optional integer ``id`` column, and any other columns (a column of 0/1 or
            true/false is a tag a selector can name).  A ``.json`` file holds a list of
            records or an object of columns.  A mapping (``dict``, pandas DataFrame)
            maps column names to values.
        links : str, Path or mapping
            Columns ``a`` and ``b``: node ids (the ``id`` column) or, without one,
            0-based row numbers of the node table.
        fixed, loaded : selector
            As in :meth:`from_mesh`; node identifiers are the ``id`` column (or row
            numbers), tags are boolean columns of the node table.
        direction, fixed_axes, name
            As in :meth:`from_mesh`.
        """
        from .table import network_from_table
        return network_from_table(nodes, links, fixed, loaded, direction,
                                  fixed_axes=fixed_axes, name=name)

    @classmethod
    def from_networkx(cls, graph, fixed, loaded, direction=None, *, pos="pos",
                      fixed_axes=None, name: str | None = None) -> "Network":
        """A network from a networkx graph whose nodes have positions (needs networkx).

        Parameters
        ----------
        graph : networkx.Graph
            Every edge is a link; every node needs a position.
        fixed, loaded : selector
            Node labels of the graph, a mask over ``graph.nodes`` (in their order), a
            callable of the positions, or the name of a boolean node attribute.
        pos : str or mapping, default "pos"
            The node attribute holding each position, or a mapping node -> position
            (what ``networkx`` layouts return).
        direction, fixed_axes, name
            As in :meth:`from_mesh`.
        """
        from .table import network_from_networkx
        return network_from_networkx(graph, fixed, loaded, direction, pos=pos,
                                     fixed_axes=fixed_axes, name=name)


def connected_components(n_nodes: int, links: np.ndarray) -> np.ndarray:
    """Label of each of ``n_nodes`` nodes' connected part through ``links`` (pairs of
    node indices), numbered ``0 ..`` in the order of each part's lowest node (the
    labels of scipy's ``connected_components``, without importing scipy.sparse on
    the way to a first solve).

    Hooking and pointer jumping, vectorized: every tree's root is its lowest node;
    each round hooks the larger root of every link onto the smaller one, then points
    every node at its root.  Each round at least halves the number of trees of every
    part that is not yet one tree, so there are at most ``log2(n_nodes) + 1`` rounds.
    """
    parent = np.arange(n_nodes)
    links = np.asarray(links, dtype=np.intp).reshape(-1, 2)
    a, b = links[:, 0], links[:, 1]
    while True:
        ra, rb = parent[a], parent[b]
        hook = ra != rb
        if not hook.any():
            break
        lo, hi = np.minimum(ra[hook], rb[hook]), np.maximum(ra[hook], rb[hook])
        np.minimum.at(parent, hi, lo)  # roots only: a root's parent stays below it
        while True:  # point every node at its root
            grand = parent[parent]
            if np.array_equal(grand, parent):
                break
            parent = grand
    roots, label = np.unique(parent, return_inverse=True)
    return label.reshape(-1)


def assemble_network(X: np.ndarray, links: np.ndarray, fixed_nodes: np.ndarray,
                     loaded_nodes: np.ndarray, direction, *, fixed_axes=None, name: str,
                     source: str) -> Network:
    """A :class:`Network` from resolved node indices; errors name ``source``."""
    dim = X.shape[1]
    if direction is None:
        direction = np.eye(dim)[dim - 1]
    try:
        d = check_finite_array("direction", direction).reshape(-1)
    except ValueError as exc:
        raise ValueError(f"{source}: {exc}") from None
    if d.shape != (dim,) or not np.linalg.norm(d) > 0:
        raise ValueError(f"{source}: direction must be a non-zero vector of length {dim}, "
                         f"got {direction!r}")
    axes = range(dim) if fixed_axes is None else fixed_axes
    try:
        axes = np.unique(np.asarray(list(axes), dtype=np.int64))
    except (TypeError, ValueError):
        raise ValueError(f"{source}: fixed_axes must be axis indices, got {fixed_axes!r}") from None
    if axes.size == 0 or axes.min() < 0 or axes.max() >= dim:
        raise ValueError(f"{source}: fixed_axes must be axes in 0..{dim - 1}, got {fixed_axes!r}")
    fixed = np.zeros((X.shape[0], dim), dtype=bool)
    fixed[np.ix_(fixed_nodes, axes)] = True
    try:
        return Network(X, links, fixed, loaded_nodes, d / np.linalg.norm(d), name=name)
    except ValueError as exc:
        raise ValueError(f"{source}: {exc}") from None


def device() -> Network:
    """One modified Kelvin device in 1-D: node 0 clamped, node 1 loaded, ``L = 1``."""
    return chain(1, name="device")


def chain(n: int, name: str | None = None) -> Network:
    """``n`` devices in series along x, unit length each; node 0 clamped, node n loaded."""
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"n must be an integer >= 1, got {n!r}")
    X = np.arange(n + 1, dtype=float)[:, None]
    links = np.column_stack([np.arange(n), np.arange(1, n + 1)])
    fixed = np.zeros((n + 1, 1), dtype=bool)
    fixed[0] = True
    return Network(X, links, fixed, [n], [1.0], name=name or f"chain({n})")


def _check_sizes(**sizes) -> None:
    for label, v in sizes.items():
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 2:
            raise ValueError(f"{label} must be an integer >= 2, got {v!r}")


def lattice(nx: int, ny: int) -> Network:
    """The paper's ``nx * ny`` lattice with six neighbours per node.

    Node ``i = ix + nx*iy`` sits at ``(ix, iy)`` and links to ``i+1``, ``i+nx`` and
    ``i+nx+1`` (so each cell has one diagonal of length ``sqrt(2)``).  The bottom row is
    clamped in x and y; the top row is loaded along +y, the same force on each node.
    """
    _check_sizes(nx=nx, ny=ny)
    n = nx * ny
    X = np.empty((n, 2))
    X.reshape(ny, nx, 2)[:, :, 0] = np.arange(nx)
    X.reshape(ny, nx, 2)[:, :, 1] = np.arange(ny)[:, None]
    grid = np.arange(n, dtype=np.int64).reshape(ny, nx)
    starts = (grid[:, :-1], grid[:-1, :], grid[:-1, :-1])  # right, up, diagonal neighbours
    offsets = (1, nx, nx + 1)
    links = np.empty((sum(s.size for s in starts), 2), dtype=np.int64)
    k = 0
    for start, offset in zip(starts, offsets):
        links[k: k + start.size, 0] = start.ravel()
        links[k: k + start.size, 1] = start.ravel() + offset
        k += start.size
    fixed = np.zeros((n, 2), dtype=bool)
    fixed[:nx] = True
    loaded = grid[-1]
    return Network(X, links, fixed, loaded, [0.0, 1.0], name=f"lattice({nx}x{ny})")


# The forward neighbours of a node in the 3-D lattice: every non-empty sum of distinct unit
# vectors.  These are the edges of the Kuhn triangulation of each unit cube (six tetrahedra
# (0, e_a, e_a + e_b, e_x + e_y + e_z) around the body diagonal), so the network is rigid.
_FORWARD_3D = ((1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 0), (0, 1, 1), (1, 0, 1), (1, 1, 1))


def lattice3d(nx: int, ny: int, nz: int) -> Network:
    """A cubic lattice of ``nx * ny * nz`` nodes, each unit cube split into six tetrahedra.

    Node ``i = ix + nx*(iy + ny*iz)`` sits at ``(ix, iy, iz)`` and links to its forward
    neighbours along ``e_x, e_y, e_z, e_x+e_y, e_y+e_z, e_x+e_z, e_x+e_y+e_z`` where
    they exist (the Kuhn triangulation: six tetrahedra around each cube's body
    diagonal).  Each face of the block carries the stencil of :func:`lattice` (one
    diagonal per square, from its lower corner).  The face ``iz = 0`` is clamped in x, y
    and z; the face ``iz = nz-1`` is loaded along +z, the same force on each node.

    Parameters
    ----------
    nx, ny, nz : int
        Nodes along x, y and z (each at least 2).

    Returns
    -------
    Network
        ``dim == 3``, with ``sum over the 7 offsets (dx, dy, dz) of
        (nx-dx)(ny-dy)(nz-dz)`` links.
    """
    _check_sizes(nx=nx, ny=ny, nz=nz)
    n = nx * ny * nz
    X = np.empty((nz, ny, nx, 3))
    X[..., 0] = np.arange(nx)
    X[..., 1] = np.arange(ny)[:, None]
    X[..., 2] = np.arange(nz)[:, None, None]
    grid = np.arange(n, dtype=np.int64).reshape(nz, ny, nx)
    blocks = []
    for dx, dy, dz in _FORWARD_3D:
        start = grid[: nz - dz, : ny - dy, : nx - dx].ravel()
        blocks.append(np.column_stack([start, start + (dx + nx * (dy + ny * dz))]))
    fixed = np.zeros((n, 3), dtype=bool)
    fixed[: nx * ny] = True
    return Network(X.reshape(n, 3), np.concatenate(blocks), fixed, grid[-1].ravel(),
                   [0.0, 0.0, 1.0], name=f"lattice3d({nx}x{ny}x{nz})")
