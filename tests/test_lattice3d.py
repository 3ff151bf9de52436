"""The 3-D lattice (DESIGN.md 9.1) and the rigid-body-mode check of a scene's constraints.

References are built here from the documented geometry with plain loops and numpy/scipy:
the node numbering, the seven forward neighbours, the six Kuhn tetrahedra of each cube,
the linear-strain stiffness from ``D D^T / L^4`` per link, and the internal-variable
linear system of a linear lattice under a force history, solved by matrix exponentials.
"""

import itertools

import numpy as np
import pytest
import scipy.linalg as sla

import kelvinnet as kn
from kelvinnet.assembly import Assembly

from references import (assert_jacobian_matches_fd, lti_piecewise_constant,
                        network_displacement_system, onoff_segments)

FORWARD = [(1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 0), (0, 1, 1), (1, 0, 1), (1, 1, 1)]


def geometry(nx, ny, nz):
    """Positions and links of the documented lattice, by loops."""
    node = lambda ix, iy, iz: ix + nx * (iy + ny * iz)
    pos = np.array([(ix, iy, iz) for iz in range(nz) for iy in range(ny) for ix in range(nx)],
                   dtype=float)
    links = [(node(ix, iy, iz), node(ix + dx, iy + dy, iz + dz))
             for iz in range(nz) for iy in range(ny) for ix in range(nx)
             for dx, dy, dz in FORWARD
             if ix + dx < nx and iy + dy < ny and iz + dz < nz]
    return pos, links


def stiffness(pos, links, free):
    """Linear-strain stiffness ``sum_k D D^T / L^4`` (unit modulus) over the free dofs
    (``free``: boolean mask of shape (n_nodes, 3))."""
    n, dim = pos.shape
    K = np.zeros((n * dim, n * dim))
    for a, b in links:
        D = pos[b] - pos[a]
        k = np.outer(D, D) / (D @ D) ** 2
        ia, ib = slice(a * dim, a * dim + dim), slice(b * dim, b * dim + dim)
        K[ia, ia] += k
        K[ib, ib] += k
        K[ia, ib] -= k
        K[ib, ia] -= k
    f = free.reshape(-1)
    return K[np.ix_(f, f)]


@pytest.mark.parametrize("shape", [(2, 2, 2), (3, 2, 4), (4, 3, 2), (5, 5, 5)])
def test_nodes_links_supports_and_load_are_as_documented(shape):
    nx, ny, nz = shape
    net = kn.lattice3d(nx, ny, nz)
    pos, links = geometry(nx, ny, nz)
    assert net.dim == 3 and net.n_nodes == nx * ny * nz
    np.testing.assert_array_equal(net.positions, pos)
    count = sum((nx - dx) * (ny - dy) * (nz - dz) for dx, dy, dz in FORWARD)
    assert net.n_links == count == len(links)
    as_sets = [frozenset(l) for l in net.links.tolist()]
    assert len(set(as_sets)) == net.n_links  # no link twice, in either orientation
    assert set(as_sets) == {frozenset(l) for l in links}
    lengths2 = np.sort(np.unique(np.round(net.lengths ** 2, 12)))
    np.testing.assert_array_equal(lengths2, [1.0, 2.0, 3.0])
    bottom, top = pos[:, 2] == 0, pos[:, 2] == nz - 1
    np.testing.assert_array_equal(net.fixed, np.repeat(bottom[:, None], 3, axis=1))
    np.testing.assert_array_equal(net.loaded, np.flatnonzero(top))
    np.testing.assert_array_equal(net.direction, [0.0, 0.0, 1.0])


def test_large_lattice_link_count():
    net = kn.lattice3d(20, 21, 22)
    assert net.n_links == sum((20 - dx) * (21 - dy) * (22 - dz) for dx, dy, dz in FORWARD)
    assert net.links.max() == 20 * 21 * 22 - 1 and np.all(net.lengths <= np.sqrt(3) + 1e-12)


@pytest.mark.parametrize("shape", [(3, 4, 5), (2, 3, 2)])
def test_every_face_carries_the_paper_stencil(shape):
    """The links inside each of the six faces, drawn in the face's own coordinates, are
    exactly ``kn.lattice`` of the face's size (one diagonal per square, up-right)."""
    nx, ny, nz = shape
    net = kn.lattice3d(nx, ny, nz)
    X = net.positions
    size = (nx, ny, nz)
    for normal in range(3):
        u, v = [a for a in range(3) if a != normal]
        flat = kn.lattice(size[u], size[v])
        expected = {tuple(sorted(map(tuple, flat.positions[list(l)].tolist())))
                    for l in flat.links.tolist()}
        for level in (0, size[normal] - 1):
            on = X[:, normal] == level
            inside = on[net.links[:, 0]] & on[net.links[:, 1]]
            got = {tuple(sorted(map(tuple, X[list(l)][:, [u, v]].tolist())))
                   for l in net.links[inside].tolist()}
            assert got == expected, (normal, level)


def test_every_cube_is_six_tetrahedra_around_its_body_diagonal():
    """Each unit cube holds exactly the 19 links that are the edges of its six Kuhn
    tetrahedra ``(0, e_a, e_a + e_b, e_x + e_y + e_z)``, which fill it (volumes 1/6)."""
    nx, ny, nz = 3, 4, 3
    net = kn.lattice3d(nx, ny, nz)
    links = {frozenset(l) for l in net.links.tolist()}
    node = lambda p: int(p[0] + nx * (p[1] + ny * p[2]))
    for corner in itertools.product(range(nx - 1), range(ny - 1), range(nz - 1)):
        c = np.array(corner)
        corners = {node(c + np.array(o)) for o in itertools.product((0, 1), repeat=3)}
        inside = {l for l in links if l <= corners}
        edges, volume = set(), 0.0
        for perm in itertools.permutations(range(3)):
            e = np.eye(3, dtype=int)
            verts = [c, c + e[perm[0]], c + e[perm[0]] + e[perm[1]], c + 1]
            volume += abs(np.linalg.det(np.array(verts[1:]) - verts[0])) / 6
            edges |= {frozenset((node(p), node(q))) for p, q in itertools.combinations(verts, 2)}
        assert inside == edges and len(inside) == 19
        assert np.isclose(volume, 1.0)


@pytest.mark.parametrize("shape", [(2, 2, 2), (3, 3, 3), (2, 3, 4)])
def test_clamped_lattice_is_rigid(shape):
    """The linear-strain stiffness of the free dofs, assembled here, is positive
    definite; the same lattice without its diagonals (a plain cubic grid) is not."""
    net = kn.lattice3d(*shape)
    pos, links = geometry(*shape)
    free = ~net.fixed
    eig = np.linalg.eigvalsh(stiffness(pos, links, free))
    assert eig[0] > 1e-6 * eig[-1]
    cubic = [l for l in links if np.sum(np.abs(pos[l[1]] - pos[l[0]])) == 1]
    eig_cubic = np.linalg.eigvalsh(stiffness(pos, cubic, free))
    assert eig_cubic[0] < 1e-12 * eig_cubic[-1]


@pytest.mark.parametrize("bad,name", [((1, 2, 2), "nx"), ((2, 2.0, 2), "ny"),
                                      ((2, 2, True), "nz"), ((2, 2, -3), "nz")])
def test_bad_sizes_name_the_parameter(bad, name):
    with pytest.raises(ValueError, match=rf"^{name} must be an integer >= 2"):
        kn.lattice3d(*bad)


# -- a linear lattice under a force history, against matrix exponentials -----------------
TAUS, GAMMA0, GAMMAS, MODULUS = np.array([0.5, 4.0, 30.0]), 0.3, np.array([0.2, 0.3, 0.2]), 2.5


def linear_creep_reference(nx, ny, nz, segments, t_eval):
    """Displacements (n_t, n_nodes, 3) of the linear-strain lattice, force per top node
    along +z piecewise constant.  Free dofs x: Gm^T s = F f with s = Kt Gm x - sum_n Q_n,
    so x = K^-1 (F f + Gm^T S); tau_n Q_n' + Q_n = gamma_n Kt Gm x.  The linear system
    for Q is advanced exactly by the augmented matrix exponential on each segment."""
    pos, links = geometry(nx, ny, nz)
    n = len(pos)
    free = np.ones((n, 3), dtype=bool)
    free[pos[:, 2] == 0] = False
    index = -np.ones((n, 3), dtype=int)
    index[free] = np.arange(int(free.sum()))
    nf, nl, N = int(free.sum()), len(links), TAUS.size
    Gm = np.zeros((nl, nf))
    for k, (a, b) in enumerate(links):
        D = pos[b] - pos[a]
        for j in range(3):
            if index[b, j] >= 0:
                Gm[k, index[b, j]] += D[j] / (D @ D)
            if index[a, j] >= 0:
                Gm[k, index[a, j]] -= D[j] / (D @ D)
    f = np.zeros(nf)
    f[index[pos[:, 2] == nz - 1, 2]] = 1.0
    K = MODULUS * Gm.T @ Gm
    x_F = np.linalg.solve(K, f)
    x_S = np.linalg.solve(K, Gm.T)
    E = np.kron(np.ones((1, N)), np.eye(nl))
    rate = np.repeat(GAMMAS / TAUS, nl)[:, None] * MODULUS
    A = -np.diag(np.repeat(1.0 / TAUS, nl)) + rate * np.tile(Gm @ x_S @ E, (N, 1))
    B = rate[:, 0] * np.tile(Gm @ x_F, N)
    M = np.zeros((N * nl + 1, N * nl + 1))
    M[:-1, :-1], M[:-1, -1] = A, B
    out = np.zeros((len(t_eval), n, 3))
    Q = np.zeros(N * nl)
    for k, (t0, F) in enumerate(segments):
        t1 = segments[k + 1][0] if k + 1 < len(segments) else np.inf
        for i in np.flatnonzero((t_eval >= t0) & (t_eval < t1)):
            Qi = (sla.expm(M * (t_eval[i] - t0)) @ np.append(Q, F))[:-1]
            u = np.zeros((n, 3))
            u[free] = F * x_F + x_S @ (E @ Qi)
            out[i] = u
        if np.isfinite(t1):
            Q = (sla.expm(M * (t1 - t0)) @ np.append(Q, F))[:-1]
    return out


@pytest.fixture(scope="module")
def creep_reference():
    t = np.array([0.0, 0.3, 1.0, 2.5, 4.0, 6.0, 6.2, 9.0, 15.0, 25.0])
    return t, linear_creep_reference(3, 3, 3, onoff_segments(0.02, 0.0, 6.0), t)


@pytest.mark.parametrize("linsolver", ["embedded", "schur", "sparse"])
def test_linear_lattice_creep_recovery_against_expm(creep_reference, linsolver):
    t, ref = creep_reference
    scene = kn.Scene(kn.lattice3d(3, 3, 3), kn.Prony(TAUS, gamma0=GAMMA0, gammas=GAMMAS,
                                                    modulus=MODULUS),
                     kn.OnOff(0.02, 0.0, 6.0), t_end=25.0)
    sol = kn.solve(scene, rtol=1e-10, t_eval=t, linsolver=linsolver)
    scale = np.max(np.abs(ref))
    assert scale > 1e-3  # the load does deform the lattice
    assert np.max(np.abs(sol.displacement - ref)) <= 1e-7 * scale
    top = ref[:, scene.net.loaded, 2].mean(axis=1)
    assert np.max(np.abs(sol.response - top)) <= 1e-7 * np.max(np.abs(top))


@pytest.mark.parametrize("linsolver", ["embedded", "schur", "sparse"])
def test_linear_lattice_relaxation_under_prescribed_top_against_expm(linsolver):
    """Displacement control: the top face's z displacement prescribed (on, then off),
    its x and y free; the total reaction against the internal-variable system assembled
    in tests/references.py from this file's own geometry."""
    pos, links = geometry(3, 2, 3)
    fixed = np.zeros((len(pos), 3), dtype=bool)
    fixed[pos[:, 2] == 0] = True
    top = np.flatnonzero(pos[:, 2] == 2)
    system = network_displacement_system(pos, np.array(links), fixed, top, np.array([0.0, 0.0, 1.0]),
                                         TAUS, GAMMA0, GAMMAS, MODULUS)
    t = np.array([0.0, 0.5, 2.0, 5.0, 8.0, 8.5, 12.0, 30.0])
    ref = lti_piecewise_constant(*system, onoff_segments(0.01, 0.0, 8.0), t)
    scene = kn.Scene(kn.lattice3d(3, 2, 3), kn.Prony(TAUS, gamma0=GAMMA0, gammas=GAMMAS,
                                                    modulus=MODULUS),
                     kn.OnOff(0.01, 0.0, 8.0), control="displacement", t_end=30.0)
    sol = kn.solve(scene, rtol=1e-10, t_eval=t, linsolver=linsolver)
    assert np.max(np.abs(ref)) > 1e-3
    assert np.max(np.abs(sol.response - ref)) <= 1e-7 * np.max(np.abs(ref))


# -- nonlinear strain: the tangent and the Volterra reference ------------------------------
@pytest.mark.parametrize("strain", ["green", "stretch"])
@pytest.mark.parametrize("control", ["force", "displacement"])
def test_3d_lattice_jacobian_matches_finite_differences(strain, control):
    spec = kn.Prony([0.7, 9.0], gamma0=0.4, gammas=[0.3, 0.3], modulus=1.3)
    asm = Assembly(kn.Scene(kn.lattice3d(2, 2, 3), spec, kn.Step(0.05), strain=strain,
                            energy=kn.Fung(b=4.0), control=control))
    rng = np.random.default_rng(11)
    y = np.concatenate([0.05 * rng.standard_normal(asm.n_free),
                        0.02 * rng.standard_normal(asm.n_links * asm.N)])
    yp = rng.standard_normal(asm.n_y)
    cj, value, h = 3.7, 0.02, 1e-6
    assert_jacobian_matches_fd(asm, y, yp, cj, value, h)


def test_3d_green_lattice_ida_agrees_with_richardson_volterra():
    """Creep-recovery of a 3 x 3 x 3 green-strain lattice: IDA against the Richardson
    extrapolation of Volterra runs at dt, dt/2, dt/4, which converge at second order."""
    scene = kn.Scene(kn.lattice3d(3, 3, 3), kn.Prony([1.0, 10.0], gamma0=0.4, gammas=[0.3, 0.3]),
                     kn.OnOff(0.3, 0.0, 5.0), strain="green", t_end=10.0)
    t = np.linspace(0.0, 10.0, 11)
    report = kn.crosscheck(scene, dts=(0.2, 0.1, 0.05), rtol=1e-11, t_eval=t)
    assert abs(report.observed_order - 2.0) <= 0.2
    assert report.max_rel_diff < 1e-7  # measured 2.5e-9; the finest run alone is 9e-6 off
    # the scene is far from linear: the geometric terms are what is being compared
    linear = kn.solve(kn.Scene(scene.net, scene.spec, scene.load, t_end=10.0), t_eval=t)
    ida = kn.solve(scene, rtol=1e-11, t_eval=t)
    assert np.max(np.abs(linear.response - ida.response)) > 0.1 * np.max(np.abs(ida.response))


# -- rigid-body modes left free by the constraints ------------------------------------------
SPEC = kn.Prony([1.0], gamma0=0.5, gammas=[0.5])


def with_fixed(net, fixed):
    return kn.Network(net.positions, net.links, fixed.copy(), net.loaded, net.direction)


def scene_error(net, control="force"):
    with pytest.raises(ValueError, match=r"^net: .*rigid-body modes free") as info:
        kn.Scene(net, SPEC, kn.Step(0.01), control=control)
    return str(info.value)


def test_3d_rigid_modes_are_named():
    net = kn.lattice3d(3, 3, 3)
    bottom = np.flatnonzero(net.positions[:, 2] == 0)
    fixed = np.zeros((27, 3), dtype=bool)
    fixed[bottom, 2] = True  # a frictionless floor: slides and spins on it
    message = scene_error(with_fixed(net, fixed))
    assert ("translation along x; translation along y; "
            "rotation about an axis parallel to z at x = 1, y = 1") in message
    assert "translation along z" not in message
    one = np.zeros((27, 3), dtype=bool)
    one[0] = True  # a ball joint at the origin
    message = scene_error(with_fixed(net, one))
    for axis, at in (("x", "y = 0, z = 0"), ("y", "x = 0, z = 0"), ("z", "x = 0, y = 0")):
        assert f"rotation about an axis parallel to {axis} at {at}" in message
    assert "translation" not in message
    hinge = one.copy()
    hinge[2] = True  # nodes 0 and 2 lie on the x axis: a hinge about it
    message = scene_error(with_fixed(net, hinge))
    assert message.endswith("free: rotation about an axis parallel to x at y = 0, z = 0")
    floor = fixed.copy()
    floor[0] = floor[2] = True  # the floor plus two pinned corners hold it
    kn.Scene(with_fixed(net, floor), SPEC, kn.Step(0.01))
    tri = fixed.copy()
    tri[[0, 2, 6]] = True  # three non-collinear point supports
    kn.Scene(with_fixed(net, tri), SPEC, kn.Step(0.01))


@pytest.mark.parametrize("pinned,axis,point", [
    ([0, 4], "0.707107, 0.707107, 0", "1, 1, 0"),      # (0,0,0) and (1,1,0)
    ([1, 5], "0.707107, 0.707107, 0", "1.5, 0.5, 0"),  # (1,0,0) and (2,1,0)
    ([0, 13], "0.57735, 0.57735, 0.57735", "1, 1, 1")])  # (0,0,0) and (1,1,1)
def test_rotation_about_an_oblique_axis_is_named(pinned, axis, point):
    """Two pinned nodes leave the rotation about the line through them; the point named
    is the foot on that line of the centroid (1, 1, 1)."""
    net = kn.lattice3d(3, 3, 3)
    fixed = np.zeros((27, 3), dtype=bool)
    fixed[pinned] = True
    message = scene_error(with_fixed(net, fixed))
    assert message.endswith(f"free: rotation about the axis along ({axis}) through ({point})")


def test_2d_rigid_modes_are_named():
    net = kn.lattice(4, 4)
    roller = np.zeros((16, 2), dtype=bool)
    roller[:4, 1] = True
    assert scene_error(with_fixed(net, roller)).endswith("free: translation along x")
    pin = np.zeros((16, 2), dtype=bool)
    pin[5] = True  # node 5 at (1, 1)
    assert scene_error(with_fixed(net, pin)).endswith(
        "free: rotation in the plane about the point (1, 1)")
    roller[0, 0] = True
    kn.Scene(with_fixed(net, roller), SPEC, kn.Step(0.01))


def test_prescribed_dofs_count_as_constraints():
    """Under displacement control the prescribed top row along y holds the rotation
    that a single pin leaves free under force control."""
    net = kn.lattice(3, 3)
    pin = np.zeros((9, 2), dtype=bool)
    pin[0] = True
    pinned = with_fixed(net, pin)
    assert "rotation in the plane about the point (0, 0)" in scene_error(pinned)
    kn.Scene(pinned, SPEC, kn.Step(0.01), control="displacement")
    net3 = kn.lattice3d(2, 2, 2)
    ball = np.zeros((8, 3), dtype=bool)
    ball[0] = True  # the prescribed top face along z holds rotations about x and y
    message = scene_error(with_fixed(net3, ball), control="displacement")
    assert message.endswith("free: rotation about an axis parallel to z at x = 0, y = 0")


def test_each_part_is_checked_and_named():
    """Two separate triangles, each pinned at one node: both spin, each is named."""
    X = np.array([[0, 0], [1, 0], [0, 1], [5, 0], [6, 0], [5, 1]], dtype=float)
    links = [(0, 1), (1, 2), (0, 2), (3, 4), (4, 5), (3, 5)]
    fixed = np.zeros((6, 2), dtype=bool)
    fixed[[0, 3]] = True
    message = scene_error(kn.Network(X, links, fixed, [2, 5], [0.0, 1.0]))
    assert "about the point (0, 0) (the part holding node 0)" in message
    assert "about the point (5, 0) (the part holding node 3)" in message


@pytest.mark.parametrize("make", [kn.device, lambda: kn.chain(4), lambda: kn.lattice(5, 4),
                                  lambda: kn.lattice3d(3, 2, 4), lambda: kn.lattice3d(20, 20, 20)],
                         ids=["device", "chain", "lattice", "lattice3d", "lattice3d-20"])
@pytest.mark.parametrize("control", ["force", "displacement"])
def test_the_builders_scenes_still_construct(make, control):
    scene = kn.Scene(make(), SPEC, kn.Step(0.01), control=control)
    assert scene.net.free_rigid_modes(scene.net.fixed) == []


def test_a_mechanism_with_no_free_rigid_mode_is_left_to_the_solver():
    """The plain cubic grid on the clamped floor is held against every rigid motion but
    shears: the scene is built, and the solve stops with SINGULAR at t = 0."""
    net = kn.lattice3d(3, 3, 3)
    D = net.positions[net.links[:, 1]] - net.positions[net.links[:, 0]]
    cubic = kn.Network(net.positions, net.links[np.abs(D).sum(axis=1) == 1], net.fixed.copy(),
                       net.loaded, net.direction)
    scene = kn.Scene(cubic, SPEC, kn.Step(0.01), t_end=1.0)
    with pytest.raises(kn.SolverError, match="mechanism") as info:
        kn.solve(scene)
    assert info.value.reason == kn.FailureReason.SINGULAR and info.value.t == 0.0
