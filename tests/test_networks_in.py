"""Networks from the user's own data: meshes (meshio), tables, networkx graphs.

The references here are independent of the package: the unique edges are collected
from the cells with Python sets, the linear elastic stiffness is assembled densely
from the link formula ``K~ D D^T / L^4``, and the creep response of a shared linear
spectrum is that elastic solution times ``K~ J(t)`` (J: the exact creep compliance).
"""

import itertools
import re
import sys
import json

import numpy as np
import pytest

import kelvinnet as kn
from kelvinnet.assembly import Assembly

from references import fd_jacobian

meshio = pytest.importorskip("meshio")


def triangle_mesh(nx=5, ny=4, seed=0):
    """A perturbed grid of nx x ny points, each cell split into two triangles."""
    rng = np.random.default_rng(seed)
    ix, iy = np.meshgrid(np.arange(nx), np.arange(ny), indexing="xy")
    P = np.column_stack([ix.ravel(), iy.ravel()]).astype(float)
    inner = (P[:, 0] > 0) & (P[:, 0] < nx - 1) & (P[:, 1] > 0) & (P[:, 1] < ny - 1)
    P[inner] += 0.2 * rng.uniform(-1, 1, (inner.sum(), 2))
    node = lambda i, j: i + nx * j  # noqa: E731
    tris = []
    for i, j in itertools.product(range(nx - 1), range(ny - 1)):
        a, b, c, d = node(i, j), node(i + 1, j), node(i + 1, j + 1), node(i, j + 1)
        tris += [[a, b, c], [a, c, d]] if (i + j) % 2 else [[a, b, d], [b, c, d]]
    return np.column_stack([P, np.zeros(len(P))]), np.array(tris)


def tetra_mesh(n=3, seed=1):
    """n^3 perturbed points, each cube split into six tetrahedra (Kuhn)."""
    rng = np.random.default_rng(seed)
    g = np.stack(np.meshgrid(*[np.arange(n)] * 3, indexing="ij"), -1).reshape(-1, 3)
    P = g.astype(float)
    inner = np.all((g > 0) & (g < n - 1), axis=1)
    P[inner] += 0.15 * rng.uniform(-1, 1, (inner.sum(), 3))
    node = lambda i, j, k: (i * n + j) * n + k  # noqa: E731
    tets = []
    for i, j, k in itertools.product(range(n - 1), repeat=3):
        for perm in itertools.permutations(range(3)):
            path = [np.array([i, j, k])]
            for axis in perm:
                step = path[-1].copy()
                step[axis] += 1
                path.append(step)
            tets.append([node(*p) for p in path])
    return P, np.array(tets)


def unique_edges(cells):
    """The reference: every pair of vertices of a simplex, as a set of frozensets."""
    return {frozenset(pair) for cell in cells.tolist()
            for pair in itertools.combinations(cell, 2)}


def linear_stiffness(net, modulus):
    """Dense linear elastic stiffness of ``W = K~ e^2/2``, ``e = D.d / L^2``."""
    dim, n = net.dim, net.n_nodes
    K = np.zeros((n * dim, n * dim))
    for a, b in net.links:
        D = net.positions[b] - net.positions[a]
        k = modulus * np.outer(D, D) / (D @ D) ** 2
        ia, ib = slice(a * dim, a * dim + dim), slice(b * dim, b * dim + dim)
        K[ia, ia] += k
        K[ib, ib] += k
        K[ia, ib] -= k
        K[ib, ia] -= k
    return K


def elastic_solution(net, modulus, force):
    """Displacements (n_nodes, dim) under ``force`` per loaded node along the direction."""
    K = linear_stiffness(net, modulus)
    f = np.zeros(net.n_nodes * net.dim)
    for node in net.loaded:
        f[node * net.dim: node * net.dim + net.dim] += force * net.direction
    free = ~net.fixed.reshape(-1)
    u = np.zeros_like(f)
    u[free] = np.linalg.solve(K[np.ix_(free, free)], f[free])
    return u.reshape(net.n_nodes, net.dim)


@pytest.fixture
def tri_file(tmp_path):
    P, tris = triangle_mesh()
    path = tmp_path / "plate.vtu"
    meshio.Mesh(P, [("triangle", tris)]).write(path)
    return path, P, tris


@pytest.fixture
def tet_file(tmp_path):
    P, tets = tetra_mesh()
    path = tmp_path / "cube.vtu"
    meshio.Mesh(P, [("tetra", tets)]).write(path)
    return path, P, tets


def _check_linear_solutions(net, tol):
    """Static (elastic spectrum) and creep (shared spectrum) against the dense assembly."""
    modulus, force = 2.5, 0.01
    ref = elastic_solution(net, modulus, force)
    assert np.max(np.abs(ref)) > 1e-3  # the load does deform the network
    elastic = kn.Scene(net, kn.Prony([], gamma0=1.0, modulus=modulus), kn.Step(force),
                       t_end=1.0)
    sol = kn.solve(elastic, t_eval=[0.5, 1.0])
    assert np.max(np.abs(sol.displacement - ref)) <= tol * np.max(np.abs(ref))
    spec = kn.Prony([0.5, 4.0, 30.0], gamma0=0.3, gammas=[0.2, 0.3, 0.2], modulus=modulus)
    t = np.linspace(0.0, 40.0, 9)
    creep = kn.solve(kn.Scene(net, spec, kn.Step(force), t_end=40.0), rtol=1e-10, t_eval=t)
    exact = modulus * spec.creep_compliance(t)[:, None, None] * ref
    assert np.max(np.abs(creep.displacement - exact)) <= 1e-7 * np.max(np.abs(exact))


def test_triangle_mesh_links_are_its_unique_edges_and_solve_as_assembled(tri_file):
    path, P, tris = tri_file
    net = kn.Network.from_mesh(path, fixed=kn.select.plane(1, 0.0),
                               loaded=kn.select.plane(1, P[:, 1].max()))
    assert net.dim == 2 and net.n_nodes == len(P)
    assert {frozenset(l) for l in net.links.tolist()} == unique_edges(tris)
    assert net.n_links == len(unique_edges(tris))
    np.testing.assert_array_equal(net.positions, P[:, :2])
    assert net.fixed.all(axis=1).sum() == 5 and net.loaded.size == 5
    _check_linear_solutions(net, 1e-10)


def test_tetra_mesh_is_a_3d_network_that_solves_as_assembled(tet_file):
    path, P, tets = tet_file
    net = kn.Network.from_mesh(path, fixed=kn.select.plane(2, 0.0),
                               loaded=kn.select.plane(2, 2.0), direction=[0.0, 0.0, 2.0])
    assert net.dim == 3 and net.n_nodes == len(P)
    assert {frozenset(l) for l in net.links.tolist()} == unique_edges(tets)
    np.testing.assert_array_equal(net.direction, [0.0, 0.0, 1.0])
    _check_linear_solutions(net, 1e-10)


@pytest.mark.parametrize("strain", ["green", "stretch"])
def test_3d_nonlinear_strain_jacobian_matches_finite_differences(tet_file, strain):
    """The generated 3-D tangent (geometric stiffness included) against central
    differences of the residual."""
    path, P, _ = tet_file
    net = kn.Network.from_mesh(path, fixed=kn.select.plane(2, 0.0), loaded=kn.select.plane(2, 2.0))
    spec = kn.Prony([0.7, 9.0], gamma0=0.4, gammas=[0.3, 0.3], modulus=1.3)
    asm = Assembly(kn.Scene(net, spec, kn.Step(0.05), strain=strain, energy=kn.Fung(b=4.0)))
    rng = np.random.default_rng(7)
    y = np.concatenate([0.05 * rng.standard_normal(asm.n_free),
                        0.02 * rng.standard_normal(asm.n_links * asm.N)])
    yp = rng.standard_normal(asm.n_y)
    cj, value, h = 3.7, 0.02, 1e-6
    J = asm.jacobian(y, cj, value).toarray()
    J_fd = fd_jacobian(asm, y, yp, cj, value, h)
    assert np.max(np.abs(J - J_fd)) <= 1e-7 * np.max(np.abs(J_fd))


def test_3d_green_strain_ida_agrees_with_volterra(tet_file):
    """Nonlinear 3-D creep: IDA and the independent Volterra reference (second order in
    dt, so halving dt must shrink the gap about fourfold)."""
    path, _, _ = tet_file
    net = kn.Network.from_mesh(path, fixed=kn.select.plane(2, 0.0), loaded=kn.select.plane(2, 2.0))
    scene = kn.Scene(net, kn.Prony([1.0, 10.0], gamma0=0.4, gammas=[0.3, 0.3]),
                     kn.OnOff(0.05, 0.0, 5.0), strain="green", t_end=10.0)
    t = np.linspace(0.0, 10.0, 11)
    ref = kn.solve(scene, rtol=1e-10, t_eval=t).response
    gaps = [np.max(np.abs(kn.solve(scene, method="volterra", dt=dt, t_eval=t).response - ref))
            for dt in (0.1, 0.05)]
    assert gaps[1] < 1e-4 * np.max(np.abs(ref))
    assert 3.0 < gaps[0] / gaps[1] < 5.0


def test_mesh_tags_select_nodes(tmp_path):
    """gmsh physical groups (from a .msh file), point sets and cell sets."""
    P, tris = triangle_mesh(3, 3)
    bottom = np.array([[0, 1], [1, 2]])
    top = np.array([[6, 7], [7, 8]])
    mesh = meshio.Mesh(P, [("line", np.vstack([bottom, top])), ("triangle", tris)],
                       cell_data={"gmsh:physical": [np.array([1, 1, 2, 2]), np.full(len(tris), 3)],
                                  "gmsh:geometrical": [np.array([1, 1, 2, 2]), np.ones(len(tris))]},
                       field_data={"bottom": np.array([1, 1]), "top": np.array([2, 1]),
                                   "body": np.array([3, 2])})
    path = tmp_path / "plate.msh"
    mesh.write(path, file_format="gmsh22", binary=False)
    net = kn.Network.from_mesh(path, fixed="bottom", loaded="top")
    assert np.flatnonzero(net.fixed.all(axis=1)).tolist() == [0, 1, 2]
    assert net.loaded.tolist() == [6, 7, 8]
    # line cells duplicate triangle edges: still one link each
    assert net.n_links == len(unique_edges(tris))
    sets = meshio.Mesh(P, [("triangle", tris)], point_sets={"clamp": np.array([0, 1, 2])},
                       cell_sets={"lid": [np.array([len(tris) - 1])]})
    net = kn.Network.from_mesh(sets, fixed="clamp", loaded="lid", fixed_axes=[1],
                               direction=[1.0, 1.0])
    assert set(net.loaded.tolist()) == set(tris[-1].tolist())
    assert net.fixed[:3].tolist() == [[False, True]] * 3 and not net.fixed[3:].any()


def test_points_on_no_cell_are_dropped(tmp_path):
    P, tris = triangle_mesh(3, 3)
    P = np.vstack([P, [[9.0, 9.0, 0.0]]])
    net = kn.Network.from_mesh(meshio.Mesh(P, [("triangle", tris)]), fixed=[0, 1, 2],
                               loaded=[6, 7, 8])
    assert net.n_nodes == 9 and "1 unused points dropped" in net.name


def test_bad_meshes_name_the_file_and_the_fault(tmp_path):
    empty = tmp_path / "empty.msh"
    empty.write_text("")
    garbage = tmp_path / "garbage.vtu"
    garbage.write_text("this is not a mesh")
    points_only = tmp_path / "points.vtu"
    meshio.Mesh(np.eye(3), [("vertex", np.array([[0], [1], [2]]))]).write(points_only)
    cases = [(empty, "is empty"), (garbage, "cannot be read"), (points_only, "no edges"),
             (tmp_path / "missing.vtu", "does not exist")]
    for path, fault in cases:
        with pytest.raises(ValueError, match=fault) as info:
            kn.Network.from_mesh(path, fixed=[0], loaded=[1])
        assert str(path) in str(info.value)


def test_a_selector_that_selects_nothing_names_itself(tri_file):
    path, _, _ = tri_file
    with pytest.raises(ValueError, match=r"fixed.*plate\.vtu.*selects no node"):
        kn.Network.from_mesh(path, fixed=kn.select.box([10, 10], [11, 11]), loaded=[0])
    with pytest.raises(ValueError, match=r"loaded.*plate\.vtu.*selects no node"):
        kn.Network.from_mesh(path, fixed=[0, 1], loaded=kn.select.plane(0, -3.0))
    with pytest.raises(ValueError, match="no point set, cell set or physical group called 'top'"):
        kn.Network.from_mesh(path, fixed=[0, 1], loaded="top")
    with pytest.raises(ValueError, match="outside"):
        kn.Network.from_mesh(path, fixed=[0, 1], loaded=[999])


def test_unsupported_cells_are_refused(tmp_path):
    P = np.array([[0, 0, 0], [2, 0, 0], [0, 2, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    with pytest.raises(ValueError, match="triangle6"):
        kn.Network.from_mesh(meshio.Mesh(P, [("triangle6", np.array([[0, 1, 2, 3, 4, 5]]))]),
                             fixed=[0], loaded=[1])


def test_table_csv_and_json_give_the_same_network(tmp_path):
    P, tris = triangle_mesh(3, 3)
    edges = sorted(tuple(sorted(e)) for e in unique_edges(tris))
    ids = np.arange(100, 100 + len(P))
    rows = ["id,x,y,clamped"] + [f"{i},{x:.17g},{y:.17g},{int(y == 0)}" for i, (x, y, _) in zip(ids, P)]
    (tmp_path / "nodes.csv").write_text("\n".join(rows) + "\n")
    (tmp_path / "links.csv").write_text("a,b\n" + "".join(f"{ids[a]},{ids[b]}\n" for a, b in edges))
    net = kn.Network.from_table(tmp_path / "nodes.csv", tmp_path / "links.csv",
                                fixed="clamped", loaded=[106, 107, 108])
    assert net.links.tolist() == [list(e) for e in edges]
    np.testing.assert_array_equal(net.positions, P[:, :2])
    assert np.flatnonzero(net.fixed.all(axis=1)).tolist() == [0, 1, 2]
    assert net.loaded.tolist() == [6, 7, 8]
    nodes = [{"id": int(i), "x": float(x), "y": float(y)} for i, (x, y, _) in zip(ids, P)]
    (tmp_path / "nodes.json").write_text(json.dumps(nodes))
    (tmp_path / "links.json").write_text(json.dumps({"a": [int(ids[a]) for a, _ in edges],
                                                     "b": [int(ids[b]) for _, b in edges]}))
    again = kn.Network.from_table(tmp_path / "nodes.json", tmp_path / "links.json",
                                  fixed=kn.select.plane(1, 0.0), loaded=[106, 107, 108])
    np.testing.assert_array_equal(again.links, net.links)
    np.testing.assert_array_equal(again.fixed, net.fixed)


def test_bad_tables_name_the_file_line_and_column(tmp_path):
    (tmp_path / "nodes.csv").write_text("x,y\n0,0\n1,zero\n")
    (tmp_path / "links.csv").write_text("a,b\n0,1\n")
    with pytest.raises(ValueError, match=r"nodes\.csv.*column 'y', row 2.*'zero'"):
        kn.Network.from_table(tmp_path / "nodes.csv", tmp_path / "links.csv", [0], [1])
    (tmp_path / "nodes.csv").write_text("x,y\n0,0\n1,0\n")
    (tmp_path / "links.csv").write_text("a,b\n0,5\n")
    with pytest.raises(ValueError, match=r"links\.csv.*0\.\.1"):
        kn.Network.from_table(tmp_path / "nodes.csv", tmp_path / "links.csv", [0], [1])
    (tmp_path / "links.csv").write_text("a,b\n0,1,2\n")
    with pytest.raises(ValueError, match=r"links\.csv', line 2: 3 fields"):
        kn.Network.from_table(tmp_path / "nodes.csv", tmp_path / "links.csv", [0], [1])


def test_networkx_graph_with_positions():
    nx = pytest.importorskip("networkx")
    G = nx.grid_2d_graph(3, 3)
    for (i, j) in G.nodes:
        G.nodes[i, j]["pos"] = (float(i), float(j))
        if i < 2 and j < 2:
            G.add_edge((i, j), (i + 1, j + 1))
    net = kn.Network.from_networkx(G, fixed=[(0, 0), (1, 0), (2, 0)],
                                   loaded=kn.select.plane(1, 2.0), direction=[0, 1])
    assert net.n_links == G.number_of_edges() and net.n_nodes == 9
    labels = list(G.nodes)
    got = {frozenset((labels[a], labels[b])) for a, b in net.links}
    assert got == {frozenset(e) for e in G.edges}
    # a rigid triangulated square: the linear solve matches the dense assembly
    _check_linear_solutions(net, 1e-10)
    with pytest.raises(ValueError, match="no 'xy' attribute"):
        kn.Network.from_networkx(G, fixed=[(0, 0)], loaded=[(2, 2)], pos="xy")


@pytest.mark.parametrize("kind", ["quad", "hexahedron"])
def test_quad_and_hex_edges_are_the_unit_distance_pairs(kind):
    """On a grid of unit cells the cells' edges are exactly the point pairs at distance 1
    (a geometric reference, independent of the local edge tables)."""
    dim = 2 if kind == "quad" else 3
    n = 3
    g = np.stack(np.meshgrid(*[np.arange(n)] * dim, indexing="ij"), -1).reshape(-1, dim)
    index = {tuple(p): i for i, p in enumerate(g.tolist())}
    corners = ([(0, 0), (1, 0), (1, 1), (0, 1)] if dim == 2 else
               [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0),
                (0, 0, 1), (1, 0, 1), (1, 1, 1), (0, 1, 1)])
    cells = np.array([[index[tuple(np.add(base, c))] for c in corners]
                      for base in itertools.product(range(n - 1), repeat=dim)])
    P = np.column_stack([g, np.zeros((len(g), 3 - dim))]).astype(float)
    net = kn.Network.from_mesh(meshio.Mesh(P, [(kind, cells)]), fixed=[0], loaded=[len(g) - 1])
    dist = np.linalg.norm(g[:, None] - g[None], axis=-1)
    ref = {frozenset(p) for p in zip(*np.nonzero(np.triu(dist == 1)))}
    assert {frozenset(l) for l in net.links.tolist()} == ref and net.dim == dim


@pytest.mark.parametrize("module,call,extra", [
    ("meshio", lambda: kn.Network.from_mesh("x.msh", [0], [1]), "kelvinnet[mesh]"),
    ("networkx", lambda: kn.Network.from_networkx(object(), [0], [1]), "kelvinnet[graph]"),
])
def test_a_missing_extra_is_named(monkeypatch, module, call, extra):
    monkeypatch.setitem(sys.modules, module, None)
    with pytest.raises(ImportError, match=re.escape(extra)):
        call()


@pytest.mark.parametrize("method,options", [("ida", {"linsolver": "embedded"}),
                                            ("ida", {"linsolver": "schur"}),
                                            ("ida", {"linsolver": "sparse"}),
                                            ("reduced", {"integrator": "Radau"})],
                         ids=["embedded", "schur", "sparse", "reduced"])
def test_3d_creep_on_every_path(tet_file, method, options):
    """Each IDA linear-solver path (and the reduced-ODE peer) in 3-D: the creep of a
    tetrahedral network equals K~ J(t) times the dense elastic solution."""
    path, _, _ = tet_file
    net = kn.Network.from_mesh(path, fixed=kn.select.plane(2, 0.0), loaded=kn.select.plane(2, 2.0))
    spec = kn.Prony([0.5, 4.0, 30.0], gamma0=0.3, gammas=[0.2, 0.3, 0.2], modulus=2.5)
    t = np.linspace(0.0, 40.0, 9)
    sol = kn.solve(kn.Scene(net, spec, kn.Step(0.01), t_end=40.0), method=method, rtol=1e-10,
                   t_eval=t, **options)
    exact = 2.5 * spec.creep_compliance(t)[:, None, None] * elastic_solution(net, 2.5, 0.01)
    assert np.max(np.abs(sol.displacement - exact)) <= 1e-7 * np.max(np.abs(exact))
