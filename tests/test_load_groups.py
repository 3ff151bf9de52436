"""Loads per node (load groups, mixed control, reactions) against an independent
linear assembly, the Jacobian against central differences, today's single-load scene
unchanged, and bad input refused before any work.

The reference below uses numpy/scipy only: the lattice geometry, strains, stiffness and
the internal-variable system are assembled here from DESIGN.md's documented model, and
the piecewise-affine group histories are written out here as formulas, then
integrated exactly by the matrix exponential of an augmented system on each piece
between the union of every group's breakpoints.
"""

import numpy as np
import pytest
import scipy.linalg as sla

import kelvinnet as kn
from kelvinnet.assembly import Assembly

from references import (assert_jacobian_matches_fd, group_layout, lattice_geometry,
                        strain_gradient)

TAUS, GAMMA0, GAMMAS, KT = np.array([0.5, 3.0]), 0.3, np.array([0.4, 0.3]), 1.5
SPEC = kn.Prony(TAUS, gamma0=GAMMA0, gammas=GAMMAS, modulus=KT)
T_END = 6.0
NX = NY = 5


# -- the scene: two force groups (different histories and directions) and two
#    displacement groups (one along +y, one along -x with a vector of length 2) -------
def _right_middle(X):
    return (X[:, 0] == NX - 1) & (X[:, 1] > 0) & (X[:, 1] < NY - 1)


def groups():
    return [
        kn.LoadGroup([20, 21, 22], kn.OnOff(0.08, 0.0, 4.0), direction=(0.0, 1.0)),
        kn.LoadGroup(_right_middle, kn.Table([0.5, 2.0, 3.5], [0.02, 0.05, -0.01]),
                     direction=(1.0, -0.5)),
        kn.LoadGroup([24], kn.Table([0.0, 1.0, 5.0], [0.0, 0.02, 0.01]), direction=(0, 1),
                     control="displacement"),
        kn.LoadGroup([10], kn.Step(0.005, t_on=2.5), vectors=[[-2.0, 0.0]],
                     control="displacement"),
    ]


#: The same histories, written out: (start, value at start, slope) per affine piece
#: (every piece until the next start), one list per group.
HISTORIES = [
    [(0.0, 0.08, 0.0), (4.0, 0.0, 0.0)],
    [(0.0, 0.0, 0.0), (0.5, 0.02, 0.02), (2.0, 0.05, -0.04), (3.5, -0.01, 0.0)],
    [(0.0, 0.0, 0.02), (1.0, 0.02, -0.0025), (5.0, 0.01, 0.0)],
    [(0.0, 0.0, 0.0), (2.5, 0.005, 0.0)],
]
S2 = 1 / np.sqrt(1.25)
#: per group: nodes, vector per node (rows), control
LAYOUT = [
    (np.array([20, 21, 22]), np.tile([0.0, 1.0], (3, 1)), "force"),
    (np.array([9, 14, 19]), np.tile([S2, -0.5 * S2], (3, 1)), "force"),
    (np.array([24]), np.array([[0.0, 1.0]]), "displacement"),
    (np.array([10]), np.array([[-2.0, 0.0]]), "displacement"),
]


def _affine_at(hist, t):
    """Value and slope of a written-out history at t (right-continuous)."""
    start, v0, slope = [p for p in hist if p[0] <= t][-1]
    return v0 + slope * (t - start), slope


def reference(t_eval):
    """Full displacements (n_t, n_dofs), held dofs (ascending) and the internal force
    there (n_t, n_held), and the applied nodal forces (n_t, n_dofs), by the matrix
    exponential per piece."""
    pos, links, fixed, _, _ = lattice_geometry(NX, NY)
    n_nodes, dim = pos.shape
    n_dofs, n_g = n_nodes * dim, len(LAYOUT)
    Fm, Pm_full, prescribed = group_layout(LAYOUT, n_nodes, dim)
    free = ~fixed & ~prescribed
    fidx = -np.ones((n_nodes, dim), dtype=int)
    fidx[free] = np.arange(int(free.sum()))
    pidx = -np.ones((n_nodes, dim), dtype=int)
    pidx[prescribed] = np.arange(int(prescribed.sum()))
    Gf = strain_gradient(pos, links, fidx, int(free.sum()))
    Gp = strain_gradient(pos, links, pidx, int(prescribed.sum()))
    allidx = np.arange(n_dofs).reshape(n_nodes, dim)
    G = strain_gradient(pos, links, allidx, n_dofs)
    free_dofs = allidx[free]
    Pm = Pm_full[allidx[prescribed]]
    nl, N = len(links), TAUS.size
    K = KT * Gf.T @ Gf
    E = np.kron(np.ones((1, N)), np.eye(nl))  # S = E Q, Q arm-major here
    # x = K^-1 (Ff w + Gf^T S - Kt Gf^T Gp Pm w);  e = Gf x + Gp Pm w
    x_Q = np.linalg.solve(K, Gf.T @ E)
    x_w = np.linalg.solve(K, Fm[free_dofs] - KT * Gf.T @ Gp @ Pm)
    e_Q, e_w = Gf @ x_Q, Gf @ x_w + Gp @ Pm
    A = -np.diag(np.repeat(1.0 / TAUS, nl)) + np.vstack(
        [(g / tau) * KT * e_Q for g, tau in zip(GAMMAS, TAUS)])
    B = np.vstack([(g / tau) * KT * e_w for g, tau in zip(GAMMAS, TAUS)])
    nq = A.shape[0]
    # [Q, w, w']' = [[A, B, 0], [0, 0, I], [0, 0, 0]] [Q, w, w'] on an affine piece
    M = np.zeros((nq + 2 * n_g, nq + 2 * n_g))
    M[:nq, :nq], M[:nq, nq:nq + n_g] = A, B
    M[nq:nq + n_g, nq + n_g:] = np.eye(n_g)
    starts = sorted({p[0] for h in HISTORIES for p in h})
    held = fixed | prescribed
    held_dofs = allidx[held]
    U = np.zeros((t_eval.size, n_dofs))
    R = np.zeros((t_eval.size, held_dofs.size))
    F = np.zeros((t_eval.size, n_dofs))
    Q = np.zeros(nq)
    for k, s in enumerate(starts):
        stop = starts[k + 1] if k + 1 < len(starts) else np.inf
        w0, wp = (np.array(a) for a in zip(*(_affine_at(h, s) for h in HISTORIES)))
        z0 = np.concatenate([Q, w0, wp])
        for i in np.flatnonzero((t_eval >= s) & (t_eval < stop)):
            z = sla.expm(M * (t_eval[i] - s)) @ z0
            Qi, wi = z[:nq], z[nq:nq + n_g]
            u = np.zeros(n_dofs)
            u[free_dofs] = x_Q @ Qi + x_w @ wi
            u[allidx[prescribed]] = Pm @ wi
            stress = KT * (G @ u) - E @ Qi
            U[i], R[i], F[i] = u, (G.T @ stress)[held_dofs], Fm @ wi
        if np.isfinite(stop):
            Q = (sla.expm(M * (stop - s)) @ z0)[:nq]
    return U, held_dofs, R, F


@pytest.fixture(scope="module")
def ref():
    t = np.linspace(0.0, T_END, 61)
    return t, reference(t)


def _scene(**kw):
    return kn.Scene(kn.lattice(NX, NY), SPEC, groups(), t_end=T_END, **kw)


def _check_against_reference(sol, ref, tol):
    t, (U, held_dofs, R, F) = ref
    u = sol.displacement.reshape(t.size, -1)
    u_scale = np.max(np.abs(U))
    assert np.max(np.abs(u - U)) <= tol * u_scale
    dim = 2
    assert np.array_equal(sol.reaction_dofs[:, 0] * dim + sol.reaction_dofs[:, 1], held_dofs)
    assert np.max(np.abs(sol.reactions - R)) <= tol * np.max(np.abs(R))
    # responses: group 0 mean displacement along +y, group 2 total reaction along +y,
    # group 3 total reaction along -x (its unit vector)
    assert np.max(np.abs(sol.response - U[:, [41, 43, 45]].mean(axis=1))) <= tol * u_scale
    col = {d: j for j, d in enumerate(held_dofs)}
    assert np.max(np.abs(sol.responses[:, 2] - R[:, col[49]])) <= tol * np.max(np.abs(R))
    assert np.max(np.abs(sol.responses[:, 3] + R[:, col[20]])) <= tol * np.max(np.abs(R))


@pytest.mark.parametrize("linsolver", ["sparse", "schur"])
def test_mixed_groups_match_independent_linear_reference_ida(ref, linsolver):
    sol = kn.solve(_scene(), method="ida", rtol=1e-11, t_eval=ref[0], linsolver=linsolver)
    assert sol.stats.method == f"ida/{linsolver}"
    assert sol.load.shape == (ref[0].size, 4)
    _check_against_reference(sol, ref, 1e-8)


def test_mixed_groups_match_independent_linear_reference_volterra(ref):
    """The trapezoid rule is second order: Richardson on dt and dt/2 (panels split at
    every group's breakpoints, so each piece is smooth) leaves a higher-order error."""
    t = ref[0]
    coarse = kn.solve(_scene(), method="volterra", dt=0.02, t_eval=t)
    fine = kn.solve(_scene(), method="volterra", dt=0.01, t_eval=t)
    (U, held_dofs, R, F) = ref[1]
    u_c, u_f = (s.displacement.reshape(t.size, -1) for s in (coarse, fine))
    err_c = np.max(np.abs(u_c - U))
    err_f = np.max(np.abs(u_f - U))
    assert 3.0 < err_c / err_f < 5.0  # second order
    rich_u = (4 * u_f - u_c) / 3
    rich_r = (4 * fine.reactions - coarse.reactions) / 3
    assert np.max(np.abs(rich_u - U)) <= 1e-8 * np.max(np.abs(U))
    assert np.max(np.abs(rich_r - R)) <= 1e-8 * np.max(np.abs(R))
    _check_against_reference(fine, ref, 1e-4)


def test_reactions_balance_the_applied_forces(ref):
    """Every link force acts with opposite signs on its two nodes, so the reactions at
    the held dofs plus the applied forces sum to zero per axis at every time (the
    model is overdamped: at every instant, not only at equilibrium), up to the free
    dofs' equilibrium residual, which IDA holds to its tolerance."""
    t, (U, held_dofs, R, F) = ref
    sol = kn.solve(_scene(), method="ida", rtol=1e-10, t_eval=t, linsolver="schur")
    for axis in range(2):
        on_axis = sol.reaction_dofs[:, 1] == axis
        total = sol.reactions[:, on_axis].sum(axis=1) + F[:, axis::2].sum(axis=1)
        assert np.max(np.abs(total)) <= 1e-8 * np.max(np.abs(F))
    # the applied forces are not trivially zero: the check can fail
    assert np.max(np.abs(F[:, 1::2].sum(axis=1))) > 0.1


def test_reactions_of_todays_scene_give_its_response():
    """Under displacement control today's response is the total reaction along the
    direction; the per-dof reactions summed over the loaded nodes give it again, and
    the clamped bottom row carries the rest."""
    net = kn.lattice(4, 4)
    sc = kn.Scene(net, SPEC, kn.OnOff(0.02, 0.0, 2.0), control="displacement", t_end=4.0)
    sol = kn.solve(sc, method="ida", rtol=1e-9, linsolver="sparse")
    loaded = np.isin(sol.reaction_dofs[:, 0], net.loaded) & (sol.reaction_dofs[:, 1] == 1)
    assert np.allclose(sol.reactions[:, loaded].sum(axis=1), sol.response, rtol=0,
                       atol=1e-12 * np.max(np.abs(sol.response)))
    # the y reactions sum to minus the free dofs' equilibrium residual (no applied force
    # here), which IDA holds to its tolerance
    on_y = sol.reaction_dofs[:, 1] == 1
    assert np.max(np.abs(sol.reactions[:, on_y].sum(axis=1))) <= 1e-8 * np.max(np.abs(sol.response))
    assert sol.responses.shape == (sol.t.size, 1)


@pytest.mark.parametrize("method, options", [
    ("ida", dict(rtol=1e-8, linsolver="sparse")), ("ida", dict(rtol=1e-8)),
    ("volterra", dict(dt=0.25)), ("recursion", dict(dt=0.1)), ("reduced", dict(rtol=1e-7)),
])
@pytest.mark.parametrize("control", ["force", "displacement"])
def test_one_group_is_todays_scene_bit_for_bit(method, options, control):
    """One group with a direction is today's scene on its nodes and direction: the
    same code path (the embedded driver included) and the same numbers."""
    net = kn.lattice(4, 4)
    load = kn.OnOff(0.05 if control == "force" else 0.01, 0.0, 2.0)
    today = kn.Scene(net, SPEC, load, control=control, strain="green", t_end=4.0)
    group = kn.LoadGroup(net.loaded, load, direction=net.direction, control=control)
    grouped = kn.Scene(net, SPEC, [group], strain="green", t_end=4.0)
    assert grouped.groups is None and grouped.control == control
    a, b = kn.solve(today, method=method, **options), kn.solve(grouped, method=method, **options)
    assert a.stats.method == b.stats.method
    for field in ("response", "displacement", "strain", "stress", "reactions", "load"):
        assert np.array_equal(getattr(a, field), getattr(b, field)), field


def test_auto_runs_load_groups_on_the_embedded_driver():
    sol = kn.solve(_scene(), method="ida", rtol=1e-6)
    assert sol.stats.method == "ida/embedded"
    assert "embedded_unavailable" not in sol.stats.extra


def test_static_scene_with_groups(ref):
    """No arms: equilibrium at each output, against the same reference with the
    arms' weights moved into the long-time modulus (gamma0 = 1)."""
    elastic = kn.Prony([], gamma0=1.0, modulus=KT)
    sc = kn.Scene(kn.lattice(NX, NY), elastic, groups(), t_end=T_END)
    t = ref[0]
    sol = kn.solve(sc, method="ida", t_eval=t)
    assert sol.stats.method == "ida/static"
    # at t = 0 (no memory yet) the viscoelastic reference is the elastic response
    U0 = ref[1][0][0]
    assert np.max(np.abs(sol.displacement[0].reshape(-1) - U0)) <= 1e-12 * np.max(np.abs(U0))


# -- the Jacobian with load groups (mixed control), every strain x energy, 2-D and 3-D
def _mixed_groups(net):
    X = net.positions
    top = np.flatnonzero(X[:, -1] == X[:, -1].max())
    side = np.flatnonzero((X[:, 0] == X[:, 0].max()) & (X[:, -1] > 0) & (X[:, -1] < X[:, -1].max()))
    dim = net.dim
    across = np.zeros(dim)
    across[0] = 1.0
    slanted = np.ones(dim) / np.sqrt(dim)
    return [kn.LoadGroup(top[:-1], kn.Step(0.05), direction=slanted),
            kn.LoadGroup(top[-1:], kn.Step(0.02), control="displacement"),
            kn.LoadGroup(side, kn.Step(-0.03), direction=across, control="displacement")]


ENERGIES = {"quadratic": "quadratic", "fung": kn.Fung(b=6.0)}


@pytest.mark.parametrize("net", ["lattice", "lattice3d"])
@pytest.mark.parametrize("energy", sorted(ENERGIES))
@pytest.mark.parametrize("strain", ["linear", "green", "stretch"])
def test_jacobian_with_mixed_groups_matches_finite_differences(net, energy, strain):
    network = kn.lattice(4, 3) if net == "lattice" else kn.lattice3d(3, 3, 3)
    spec = kn.Prony([0.7, 9.0], gamma0=0.3, gammas=[0.4, 0.3], modulus=1.7)
    scene = kn.Scene(network, spec, _mixed_groups(network), strain=strain,
                     energy=ENERGIES[energy], t_end=1.0)
    asm = Assembly(scene)
    assert asm.groups is not None and asm.prescribed_dofs.size > 0
    rng = np.random.default_rng(abs(hash((net, energy, strain))) % 2**32)
    for _ in range(2):
        y = np.concatenate([0.05 * rng.standard_normal(asm.n_free),
                            0.02 * rng.standard_normal(asm.n_y - asm.n_free)])
        yp = rng.standard_normal(asm.n_y)
        cj, value = 10 ** rng.uniform(-2, 3), 0.03 * rng.standard_normal(3)
        assert_jacobian_matches_fd(asm, y, yp, cj, value)


# -- bad input ------------------------------------------------------------------------
def test_bad_input_names_the_parameter():
    net = kn.lattice(4, 4)
    step = kn.Step(0.1)
    bad = [
        ([kn.LoadGroup([12, 13], step), kn.LoadGroup([13], step)], r"load\[1\].*node 13.*load\[0\]"),
        ([kn.LoadGroup([12], step), kn.LoadGroup([99], step)], r"load\[1\]\.nodes.*outside"),
        ([kn.LoadGroup([12, 13], step, vectors=[[1.0, 0.0]])], r"load\[0\]\.vectors.*shape"),
        ([kn.LoadGroup([1], step)], r"load\[0\].*clamped"),
        ([kn.LoadGroup([], step)], r"load\[0\]\.nodes.*selects no node"),
        ([kn.LoadGroup(np.zeros(16, bool), step)], r"(?s)load\[0\]\.nodes.*selects no node"),
        ([kn.LoadGroup([12], step), kn.LoadGroup([13], step, direction=(1, 1),
                                                 control="displacement")],
         r"load\[1\].*one coordinate axis"),
        ([kn.LoadGroup([12], step, vectors=[[0.0, 0.0]])], r"load\[0\]\.vectors.*zero"),
        ([kn.LoadGroup([12], step, direction=(1, 0, 0))], r"load\[0\]\.direction"),
        ([], "load"),
        ([kn.LoadGroup([12], step), "x"], r"load\[1\] must be a LoadGroup"),
    ]
    for groups_, match in bad:
        with pytest.raises(ValueError, match=match):
            kn.Scene(net, SPEC, groups_)
    with pytest.raises(ValueError, match="direction must be non-zero"):
        kn.LoadGroup([12], step, direction=(0.0, 0.0))
    with pytest.raises(ValueError, match="history must be a Load"):
        kn.LoadGroup([12], lambda t: t)
    with pytest.raises(ValueError, match="control"):
        kn.LoadGroup([12], step, control="velocity")
    with pytest.raises(ValueError, match="control"):
        kn.Scene(net, SPEC, [kn.LoadGroup([12], step)], control="force")
    # the same node along two different axes in two groups is allowed
    kn.Scene(net, SPEC, [kn.LoadGroup([13], step, direction=(1, 0)),
                         kn.LoadGroup([13], step, direction=(0, 1), control="displacement")])


def test_rigid_body_checks_count_every_displacement_group():
    """A network held only by prescribed dofs of several groups: anchored when the
    groups together stop every rigid motion, refused (naming the mode) otherwise."""
    pos = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    links = np.array([[0, 1], [0, 2], [1, 3], [2, 3], [0, 3]])
    fixed = np.zeros((4, 2), dtype=bool)
    fixed[0, 0] = True  # x of node 0 only: y translation and rotation are free
    net = kn.Network(pos, links, fixed, loaded=[3], direction=[0.0, 1.0])
    spec = kn.Prony([1.0], gamma0=0.5)
    with pytest.raises(ValueError, match="translation along y"):
        kn.Scene(net, spec, [kn.LoadGroup([3], kn.Step(0.1)),
                             kn.LoadGroup([2], kn.Step(0.1), direction=(1, 0))])
    with pytest.raises(ValueError, match="rotation"):
        kn.Scene(net, spec, [kn.LoadGroup([3], kn.Step(0.1)),
                             kn.LoadGroup([0], kn.Step(0.0), direction=(0, 1),
                                          control="displacement")])
    ok = kn.Scene(net, spec, [kn.LoadGroup([3], kn.Step(0.1)),
                              kn.LoadGroup([0], kn.Step(0.0), direction=(0, 1),
                                           control="displacement"),
                              kn.LoadGroup([1], kn.Step(0.01), direction=(0, 1),
                                           control="displacement")])
    sol = kn.solve(ok, method="ida", rtol=1e-8)
    assert np.all(np.isfinite(sol.reactions))


def test_exports_carry_groups_and_reactions(tmp_path):
    pd = pytest.importorskip("pandas")
    t = np.linspace(0.0, T_END, 7)
    sol = kn.solve(_scene(), method="ida", rtol=1e-8, t_eval=t)
    assert sol.controls == ("force", "force", "displacement", "displacement")
    npz, _ = sol.save(tmp_path / "run", fields=True)
    data = kn.Solution.load_npz(npz)
    for key in ("reactions", "reaction_dofs", "responses", "load"):
        np.testing.assert_array_equal(data[key], getattr(sol, key))
    assert data["controls"].tolist() == list(sol.controls)
    frames = {p.name: pd.read_csv(p) for p in tmp_path.glob("*.csv")}
    series, per_group = frames["run.csv"], frames["run.groups.csv"]
    np.testing.assert_array_equal(series.load, sol.load[:, 0])
    np.testing.assert_array_equal(per_group.response.to_numpy().reshape(t.size, 4), sol.responses)
    react = frames["run.reactions.csv"]
    assert list(react.columns) == ["t", "node", "axis", "reaction"]
    k = 3
    at = react[react.t == t[k]]
    np.testing.assert_array_equal(at[["node", "axis"]].to_numpy(), sol.reaction_dofs)
    np.testing.assert_array_equal(at.reaction, sol.reactions[k])
    table = frames["run.columns.csv"]
    for name in ("run.csv", "run.groups.csv", "run.reactions.csv"):
        assert table[table.file == name].column.tolist() == list(frames[name].columns)


def test_paraview_series_carries_the_reactions(tmp_path):
    meshio = pytest.importorskip("meshio")
    t = np.linspace(0.0, T_END, 3)
    sol = kn.solve(_scene(), method="ida", rtol=1e-8, t_eval=t)
    sol.save_vtk(tmp_path, name="g")
    mesh = meshio.read(tmp_path / "g_0002.vtu")
    r = mesh.point_data["reaction"]
    node, axis = sol.reaction_dofs.T
    np.testing.assert_array_equal(r[node, axis], sol.reactions[2])
    held = np.zeros(r.shape, dtype=bool)
    held[node, axis] = True
    assert np.all(r[~held] == 0) and np.any(r[held] != 0)


_GROUPS_TOML = """
scene = "custom"
t_end = 6.0
[network]
type = "lattice"
nx = 5
ny = 5
[spectrum]
taus = [0.5, 3.0]
gamma0 = 0.3
gammas = [0.4, 0.3]
modulus = 1.5
[[load_group]]
nodes = [20, 21, 22]
direction = [0.0, 1.0]
[load_group.history]
type = "onoff"
amplitude = 0.08
t_on = 0.0
t_off = 4.0
[[load_group]]
nodes = {box_min = [4.0, 0.5], box_max = [4.0, 3.5]}
direction = [1.0, -0.5]
[load_group.history]
type = "table"
csv = "g1.csv"
[[load_group]]
nodes = [24]
control = "displacement"
[load_group.history]
type = "table"
csv = "g2.csv"
[[load_group]]
nodes = [10]
vectors = [[-2.0, 0.0]]
control = "displacement"
[load_group.history]
type = "step"
amplitude = 0.005
t_on = 2.5
"""


def test_scene_file_load_groups_build_the_same_scene(tmp_path):
    from kelvinnet.app.scenes import read_scene_file
    (tmp_path / "g1.csv").write_text("t,f\n0.5,0.02\n2,0.05\n3.5,-0.01\n")
    (tmp_path / "g2.csv").write_text("t,f\n0,0\n1,0.02\n5,0.01\n")
    (tmp_path / "s.toml").write_text(_GROUPS_TOML)
    scene = read_scene_file(tmp_path / "s.toml").custom.scene
    t = np.linspace(0.0, T_END, 13)
    a = kn.solve(scene, method="ida", rtol=1e-9, t_eval=t, linsolver="sparse")
    b = kn.solve(_scene(), method="ida", rtol=1e-9, t_eval=t, linsolver="sparse")
    np.testing.assert_array_equal(a.displacement, b.displacement)
    np.testing.assert_array_equal(a.reactions, b.reactions)


@pytest.mark.parametrize("change, match", [
    (('type = "step"\namplitude = 0.005', 'type = "ramp"\namplitude = 0.005'),
     r"load_group\[3\]\.history\.type"),
    (("nodes = [24]", "nodes = [24]\ncolour = 1"), r"load_group\[2\]\.colour"),
    (("nodes = [24]", "nodes = [99]"), r"load_group\[2\].*outside"),
    (("t_end = 6.0", 't_end = 6.0\ncontrol = "force"'), r"'control'"),
    (("t_end = 6.0", 't_end = 6.0\n[load]\ntype = "step"\namplitude = 1.0'), r"not both"),
])
def test_scene_file_load_group_errors_name_the_key(tmp_path, change, match):
    from kelvinnet.app.scenes import SceneFileError, read_scene_file
    (tmp_path / "g1.csv").write_text("t,f\n0.5,0.02\n2,0.05\n3.5,-0.01\n")
    (tmp_path / "g2.csv").write_text("t,f\n0,0\n1,0.02\n5,0.01\n")
    text = _GROUPS_TOML.replace(*change)
    assert text != _GROUPS_TOML
    (tmp_path / "s.toml").write_text(text)
    with pytest.raises(SceneFileError, match=match):
        read_scene_file(tmp_path / "s.toml")
