"""The new model features together (DESIGN.md 9.2-9.4): per-link materials, load groups
(force and displacement control, tabulated histories), nodal mass and damping, in one
scene.  Each feature has its own tests; these check that they compose.

The exact reference is assembled here with numpy/scipy from the documented model
(positions, links, per-link laws, group layouts and histories written out as affine
pieces, per-node masses and dampings), never from the package's assembly: the
massless undamped free dofs are eliminated (equilibrium), the massed dofs carry
``[x, v]``, the massless damped ones ``x`` (first order), every link and active arm
its ``Q``, and the state ``[x_d, v, Q, w, w']`` (``w`` the group values, affine on each
piece between breakpoints) is advanced by the matrix exponential piece by piece.
"""

import numpy as np
import pytest
import scipy.linalg as sla

import kelvinnet as kn
from kelvinnet.assembly import Assembly

from references import (assert_jacobian_matches_fd, group_layout, lattice_geometry,
                        strain_gradient)

NX = NY = 4
T_END = 6.0
SPEC_A = kn.Prony([0.7, 4.0], gamma0=0.4, gammas=[0.35, 0.25])
# three arms, the middle of weight zero: no internal variable for it
SPEC_B = kn.Prony([0.5, 3.0, 20.0], gamma0=0.45, gammas=[0.3, 0.0, 0.25])
MOD_A, MOD_B = 2.0, 1.0
#: plain numbers of the two laws, for the reference: (modulus, taus, gammas)
LAW_A = (MOD_A, [0.7, 4.0], [0.35, 0.25])
LAW_B = (MOD_B, [0.5, 3.0, 20.0], [0.3, 0.0, 0.25])


def left_links(pos, links):
    """Links whose midpoint has x < 1.5 (material A); the others are material B."""
    return pos[links].mean(axis=1)[:, 0] < 1.5


def materials(net, energy="quadratic", b=(None, None)):
    left = left_links(net.positions, net.links)
    return [(np.flatnonzero(left), kn.Material(SPEC_A, modulus=MOD_A, energy=energy, b=b[0])),
            (~left, kn.Material(SPEC_B, modulus=MOD_B, energy=energy, b=b[1]))]


def groups():
    """Force along +y on the top row (on/off), the x displacement of the right column's
    middle nodes (tabulated), the y displacement of node 8 (a step at t = 2.5)."""
    return [kn.LoadGroup([12, 13, 14, 15], kn.OnOff(0.1, 0.0, 3.0), direction=(0.0, 1.0)),
            kn.LoadGroup([7, 11], kn.Table([0.0, 1.0, 4.0], [0.0, 0.02, 0.01]),
                         direction=(1.0, 0.0), control="displacement"),
            kn.LoadGroup([8], kn.Step(-0.004, t_on=2.5), direction=(0.0, 1.0),
                         control="displacement")]


#: the same groups written out: nodes, vector per node, control ...
LAYOUT = [(np.array([12, 13, 14, 15]), np.tile([0.0, 1.0], (4, 1)), "force"),
          (np.array([7, 11]), np.tile([1.0, 0.0], (2, 1)), "displacement"),
          (np.array([8]), np.array([[0.0, 1.0]]), "displacement")]
#: ... and their histories: (start, value at start, slope) per affine piece
HISTORIES = [[(0.0, 0.1, 0.0), (3.0, 0.0, 0.0)],
             [(0.0, 0.0, 0.02), (1.0, 0.02, -0.01 / 3), (4.0, 0.01, 0.0)],
             [(0.0, 0.0, 0.0), (2.5, -0.004, 0.0)]]

# Mass on free nodes (node 7: its y only, x is prescribed; node 8: its x only), damping
# on massed nodes and on massless ones (12: loaded, 9: interior); 4, 11 (y), 15 stay
# algebraic.
MASS = np.zeros(NX * NY)
MASS[[5, 6, 7, 8, 10, 13, 14]] = [0.5, 0.8, 0.6, 0.9, 0.4, 0.7, 0.3]
DAMPING = np.zeros(NX * NY)
DAMPING[[5, 8, 9, 12, 13]] = [0.2, 0.2, 0.3, 0.4, 0.1]


def combined_scene(mass=True, strain="linear", **kw):
    net = kn.lattice(NX, NY)
    inertia = dict(mass=MASS, damping=DAMPING) if mass else {}
    return kn.Scene(net, materials(net), groups(), strain=strain, t_end=T_END, **inertia, **kw)


# -- the independent reference -------------------------------------------------------
def _affine_at(hist, t):
    start, v0, slope = [p for p in hist if p[0] <= t][-1]
    return v0 + slope * (t - start), slope


def reference(t_eval, mass, damping, laws_ab=(LAW_A, LAW_B)):
    """Full displacements ``U`` and velocities ``V`` (``n_t x n_dofs``; ``V`` NaN on
    dofs without a velocity unknown, 0 on clamped ones), the held dofs (ascending) and
    their reactions ``R`` (internal force there), linear strain, quadratic energy,
    ``laws_ab`` the (modulus, taus, gammas) of the left and the right links."""
    pos, links, fixed, _, _ = lattice_geometry(NX, NY)
    n_nodes, dim = pos.shape
    n_dofs, n_g, nl = n_nodes * dim, len(LAYOUT), len(links)
    left = left_links(pos, links)
    laws = [laws_ab[0] if left[k] else laws_ab[1] for k in range(nl)]
    Kt = np.array([law[0] for law in laws])
    var_link, var_tau, var_gamma = [], [], []
    for k, (_, taus, gammas) in enumerate(laws):
        for tau, g in zip(taus, gammas):
            if g > 0:
                var_link.append(k), var_tau.append(tau), var_gamma.append(g)
    var_link, var_tau, var_gamma = (np.array(v, dtype=dt) for v, dt in
                                    ((var_link, int), (var_tau, float), (var_gamma, float)))
    nq = var_link.size
    E = np.zeros((nl, nq))  # S = E Q
    E[var_link, np.arange(nq)] = 1.0

    Fm, Pfull, prescribed = group_layout(LAYOUT, n_nodes, dim)
    free = ~fixed & ~prescribed
    allidx = np.arange(n_dofs).reshape(n_nodes, dim)
    fidx = -np.ones((n_nodes, dim), dtype=int)
    fidx[free] = np.arange(int(free.sum()))
    pidx = -np.ones((n_nodes, dim), dtype=int)
    pidx[prescribed] = np.arange(int(prescribed.sum()))
    nf = int(free.sum())
    Gf = strain_gradient(pos, links, fidx, nf)
    Gp = strain_gradient(pos, links, pidx, int(prescribed.sum()))
    G = strain_gradient(pos, links, allidx, n_dofs)
    free_dofs, pre_dofs = allidx[free], allidx[prescribed]
    Pm = Pfull[pre_dofs]
    # M x'' + C x' + K x = Bw w + BQ Q on the free dofs
    K = Gf.T @ (Kt[:, None] * Gf)
    Bw = Fm[free_dofs] - Gf.T @ (Kt[:, None] * (Gp @ Pm))
    BQ = Gf.T @ E
    m = np.zeros(n_dofs) if mass is None else np.repeat(mass, dim)
    c = np.zeros(n_dofs) if damping is None else np.repeat(damping, dim)
    m, c = m[free_dofs], c[free_dofs]
    mi = np.flatnonzero(m > 0)
    di = np.flatnonzero((m == 0) & (c > 0))
    ai = np.flatnonzero((m == 0) & (c == 0))
    D = np.concatenate([mi, di])
    nD, nm = D.size, mi.size
    # x_a = X_D x_D + X_w w + X_Q Q (equilibrium of the algebraic dofs); x = T (...)
    T_D, T_w, T_Q = np.zeros((nf, nD)), np.zeros((nf, n_g)), np.zeros((nf, nq))
    T_D[D, np.arange(nD)] = 1.0
    if ai.size:
        Kaa = K[np.ix_(ai, ai)]
        T_D[ai] = -np.linalg.solve(Kaa, K[np.ix_(ai, D)])
        T_w[ai] = np.linalg.solve(Kaa, Bw[ai])
        T_Q[ai] = np.linalg.solve(Kaa, BQ[ai])
    # the net force on the differential dofs: Hx x_D + Hw w + HQ Q
    Hx, Hw, HQ = -K[D] @ T_D, Bw[D] - K[D] @ T_w, BQ[D] - K[D] @ T_Q
    # strains e = Gf x + Gp Pm w
    e_D, e_w, e_Q = Gf @ T_D, Gf @ T_w + Gp @ Pm, Gf @ T_Q
    nz = nD + nm + nq
    A = np.zeros((nz + 2 * n_g, nz + 2 * n_g))
    xs, vs, qs = slice(0, nD), slice(nD, nD + nm), slice(nD + nm, nz)
    ws, wps = slice(nz, nz + n_g), slice(nz + n_g, nz + 2 * n_g)
    # massed: x' = v, m v' = force - c v
    A[np.arange(nm), nD + np.arange(nm)] = 1.0
    A[vs, xs], A[vs, qs], A[vs, ws] = (H[:nm] / m[mi, None] for H in (Hx, HQ, Hw))
    A[vs, vs] = -np.diag(c[mi] / m[mi])
    # massless damped: c x' = force
    rows = np.arange(nm, nD)
    A[rows, xs], A[rows, qs], A[rows, ws] = (H[nm:] / c[di, None] for H in (Hx, HQ, Hw))
    # tau Q' = gamma Kt e - Q
    rate = (var_gamma * Kt[var_link] / var_tau)[:, None]
    A[qs, xs], A[qs, ws] = rate * e_D[var_link], rate * e_w[var_link]
    A[qs, qs] = rate * e_Q[var_link] - np.diag(1.0 / var_tau)
    A[ws, wps] = np.eye(n_g)

    held = fixed | prescribed
    held_dofs = allidx[held]
    U = np.zeros((t_eval.size, n_dofs))
    V = np.full((t_eval.size, n_dofs), np.nan)
    V[:, allidx[fixed]] = 0.0
    R = np.zeros((t_eval.size, held_dofs.size))
    starts = sorted({p[0] for h in HISTORIES for p in h})
    z = np.zeros(nz)  # x_D, v and Q are continuous at every breakpoint
    for k, s in enumerate(starts):
        stop = starts[k + 1] if k + 1 < len(starts) else np.inf
        w0, wp = (np.array(a) for a in zip(*(_affine_at(h, s) for h in HISTORIES)))
        z0 = np.concatenate([z, w0, wp])
        for i in np.flatnonzero((t_eval >= s) & (t_eval < stop)):
            zi = sla.expm(A * (t_eval[i] - s)) @ z0
            xD, v, Q, w = zi[xs], zi[vs], zi[qs], zi[ws]
            u = np.zeros(n_dofs)
            u[free_dofs] = T_D @ xD + T_w @ w + T_Q @ Q
            u[pre_dofs] = Pm @ w
            stress = Kt * (G @ u) - E @ Q
            U[i], R[i] = u, (G.T @ stress)[held_dofs]
            V[i, free_dofs[mi]] = v
        if np.isfinite(stop):
            z = (sla.expm(A * (stop - s)) @ z0)[:nz]
    return U, V, held_dofs, R


def _rel(a, b):
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


def check_fields(sol, ref, tol, velocity=True):
    t = sol.t
    U, V, held_dofs, R = ref
    assert _rel(sol.displacement.reshape(t.size, -1), U) <= tol
    assert np.array_equal(sol.reaction_dofs[:, 0] * 2 + sol.reaction_dofs[:, 1], held_dofs)
    assert _rel(sol.reactions, R) <= tol
    # group responses: mean displacement of the top row along +y; total reactions
    col = {d: j for j, d in enumerate(held_dofs)}
    assert _rel(sol.responses[:, 0], U[:, [25, 27, 29, 31]].mean(axis=1)) <= tol
    assert _rel(sol.responses[:, 1], R[:, [col[14], col[22]]].sum(axis=1)) <= tol
    assert _rel(sol.responses[:, 2], R[:, col[17]]) <= tol
    if velocity:
        v = sol.velocity.reshape(t.size, -1)
        assert np.array_equal(np.isnan(v), np.isnan(V))  # which dofs have a velocity
        has = ~np.isnan(V)
        assert _rel(v[has], V[has]) <= tol
    else:
        assert sol.velocity is None


@pytest.fixture(scope="module")
def t_out():
    return np.linspace(0.0, T_END, 61)


@pytest.fixture(scope="module")
def ref_mass(t_out):
    return reference(t_out, MASS, DAMPING)


@pytest.fixture(scope="module")
def ref_massless(t_out):
    return reference(t_out, None, None)


def test_the_reference_is_not_trivial(ref_mass, ref_massless):
    """Every part of the reference moves: the massed dofs oscillate (velocities change
    sign), the prescribed motion and the force both load the network, and mass
    changes the response (the two references differ well above the tolerance)."""
    U, V, _, R = ref_mass
    v = V[:, ~np.isnan(V).all(axis=0)]
    assert np.any(np.diff(np.sign(v[:, np.abs(v).max(axis=0) > 0]), axis=0) != 0)
    assert np.max(np.abs(U)) > 1e-2 and np.max(np.abs(R)) > 1e-2
    assert _rel(ref_massless[0], U) > 1e-2


@pytest.mark.parametrize("linsolver", ["sparse", "schur", "embedded"])
def test_materials_groups_and_mass_match_the_matrix_exponential(t_out, ref_mass, linsolver):
    scene = combined_scene()
    asm = Assembly(scene)
    assert asm.blocks is not None and asm.groups is not None and asm.inertia is not None
    # 7 massed nodes, one free dof each on nodes 7 and 8: 12 velocities
    assert asm.n_v == 12 and asm.inertia.damped.size == 4
    sol = kn.solve(scene, rtol=1e-11, t_eval=t_out, linsolver=linsolver)
    assert sol.stats.method == f"ida/{linsolver}"
    assert sol.load.shape == (t_out.size, 3)
    assert sol.scene_summary.endswith("with mass/damping")
    assert "2 materials" in sol.scene_summary and "(load groups)" in sol.scene_summary
    check_fields(sol, ref_mass, 1e-8)


@pytest.mark.parametrize("linsolver", ["sparse", "schur"])
def test_materials_and_groups_without_mass_match_the_matrix_exponential_ida(
        t_out, ref_massless, linsolver):
    scene = combined_scene(mass=False)
    assert Assembly(scene).inertia is None
    sol = kn.solve(scene, rtol=1e-11, t_eval=t_out, linsolver=linsolver)
    assert sol.stats.method == f"ida/{linsolver}"
    check_fields(sol, ref_massless, 1e-8, velocity=False)


@pytest.mark.parametrize("linsolver", ["sparse", "schur"])
def test_elastic_materials_groups_and_mass_match_the_matrix_exponential(t_out, linsolver):
    """Two elastic materials (no arm: no internal variable at all) with groups and
    mass: the dynamics is the mass-spring-dashpot system alone."""
    net = kn.lattice(NX, NY)
    left = left_links(net.positions, net.links)
    mats = [(left, kn.Material(kn.Prony([], gamma0=1.0), modulus=MOD_A)),
            (~left, kn.Material(kn.Prony([], gamma0=1.0), modulus=MOD_B))]
    scene = kn.Scene(net, mats, groups(), t_end=T_END, mass=MASS, damping=DAMPING)
    assert Assembly(scene).n_q == 0
    sol = kn.solve(scene, rtol=1e-11, t_eval=t_out, linsolver=linsolver)
    assert sol.stats.method == f"ida/{linsolver}"
    check_fields(sol, reference(t_out, MASS, DAMPING, ((MOD_A, [], []), (MOD_B, [], []))),
                 1e-8)


def test_materials_and_groups_without_mass_volterra_converges_to_the_reference(
        t_out, ref_massless):
    """The trapezoid rule at dt and dt/2 (panels split at every group's breakpoints):
    second order, and the Richardson extrapolation far closer than either run."""
    scene = combined_scene(mass=False)
    runs = [kn.solve(scene, method="volterra", dt=dt, t_eval=t_out) for dt in (0.02, 0.01)]
    U, _, _, R = ref_massless
    errs = [_rel(r.displacement.reshape(t_out.size, -1), U) for r in runs]
    assert abs(np.log2(errs[0] / errs[1]) - 2.0) <= 0.05, errs  # measured 2.00001
    rich_u = (4 * runs[1].displacement - runs[0].displacement) / 3
    rich_r = (4 * runs[1].reactions - runs[0].reactions) / 3
    assert _rel(rich_u.reshape(t_out.size, -1), U) <= 1e-2 * errs[1]
    assert _rel(rich_r, R) <= 1e-2 * _rel(runs[1].reactions, R)
    check_fields(runs[1], ref_massless, 1e-4, velocity=False)


# -- the Jacobian: materials + groups + mass, 2-D and 3-D, nonlinear strains and energies
def _jacobian_scene(dim, strain, energy, rng):
    net = kn.lattice(4, 3) if dim == 2 else kn.lattice3d(3, 3, 3)
    X = net.positions
    top = np.flatnonzero(X[:, -1] == X[:, -1].max())
    side = np.flatnonzero((X[:, 0] == X[:, 0].max()) & (X[:, -1] > 0)
                          & (X[:, -1] < X[:, -1].max()))
    across = np.eye(dim)[0]
    grp = [kn.LoadGroup(top[:-1], kn.OnOff(0.05, 0.0, 0.5), direction=np.ones(dim)),
           kn.LoadGroup(top[-1:], kn.Table([0.0, 0.5, 1.0], [0.0, 0.02, 0.01]),
                        control="displacement"),
           kn.LoadGroup(side, kn.Step(-0.03), direction=across, control="displacement")]
    fung = energy == "fung"
    mats = materials(net, energy, b=(4.0, 9.0) if fung else (None, None))
    mass = rng.uniform(0.5, 2.0, net.n_nodes)
    damping = rng.uniform(0.1, 1.0, net.n_nodes)
    interior = np.flatnonzero((X[:, -1] > 0) & (X[:, -1] < X[:, -1].max()))
    mass[interior[0]] = 0.0                         # massless, damped: first order
    mass[interior[-1]] = damping[interior[-1]] = 0.0  # algebraic
    mass[top[-1]] = 0.0   # the prescribed node: its other dofs algebraic
    damping[top[-1]] = 0.0
    return kn.Scene(net, mats, grp, strain=strain, mass=mass, damping=damping, t_end=1.0)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("energy", ["quadratic", "fung"])
@pytest.mark.parametrize("strain", ["green", "stretch"])
def test_jacobian_with_materials_groups_and_mass_matches_finite_differences(strain, energy,
                                                                             dim):
    rng = np.random.default_rng(11 + dim)
    asm = Assembly(_jacobian_scene(dim, strain, energy, rng))
    inr = asm.inertia
    assert asm.blocks is not None and len(asm.blocks) == 2
    assert asm.groups is not None and asm.prescribed_dofs.size > 0
    assert inr.n_v > 0 and inr.damped.size > 0 and inr.algebraic.size > 0
    y = np.concatenate([0.05 * rng.standard_normal(asm.n_free),
                        0.02 * rng.standard_normal(asm.n_q),
                        0.05 * rng.standard_normal(asm.n_v)])
    yp = rng.standard_normal(asm.n_y)
    cj, value = 3.7, np.array([0.04, 0.02, -0.03])
    assert_jacobian_matches_fd(asm, y, yp, cj, value)
    # the printed loops against the numpy kernels, load and inertia rows included
    r1, r2 = np.empty(asm.n_y), np.empty(asm.n_y)
    asm.residual(y, yp, value, r1)
    asm.residual_numpy(y, yp, value, r2)
    assert np.max(np.abs(r1 - r2)) <= 1e-13 * np.max(np.abs(r2))
    # the load enters: the residual at another load value differs on the force rows
    r3 = np.empty(asm.n_y)
    asm.residual(y, yp, value + 0.01, r3)
    assert np.max(np.abs(r3 - r1)) > 1e-3


@pytest.mark.parametrize("strain", ["linear", "green"])
def test_block_schur_inverts_the_newton_matrix_with_groups_and_mass(strain):
    from kelvinnet.solvers.schur import BlockSchurPreconditioner, SchurPreconditioner
    rng = np.random.default_rng(5)
    asm = Assembly(_jacobian_scene(2, strain, "quadratic", rng))
    pre = SchurPreconditioner(asm)
    assert isinstance(pre, BlockSchurPreconditioner) and not pre.exact_for_any_cj
    y = 0.02 * rng.standard_normal(asm.n_y)
    cj, value = 2.3, np.array([0.04, 0.02, -0.03])
    pre.setup(y, cj, value)
    r = rng.standard_normal(asm.n_y)
    z = np.empty(asm.n_y)
    pre.solve(r, z)
    J = asm.jacobian(y, cj, value)
    assert np.max(np.abs(J @ z - r)) <= 1e-10 * np.max(np.abs(r))


# -- the embedded driver runs every combination ---------------------------------------
COMBINATIONS = [("materials", "groups", "mass"), ("materials", "mass"), ("groups", "mass")]


def _feature_scene(features):
    net = kn.lattice(NX, NY)
    spec = materials(net) if "materials" in features else SPEC_A
    load = groups() if "groups" in features else kn.OnOff(0.1, 0.0, 3.0)
    inertia = dict(mass=MASS, damping=DAMPING) if "mass" in features else {}
    return kn.Scene(net, spec, load, t_end=T_END, **inertia)


@pytest.mark.parametrize("features", COMBINATIONS, ids="+".join)
def test_auto_runs_every_combination_with_mass_on_the_embedded_driver(features):
    """Several materials (GMRES on the compiled elimination, whose setup refactorizes
    with a beta(cj) per link), load groups and mass together: "auto" takes the embedded
    driver, which agrees with the "schur" path to the tolerance."""
    scene = _feature_scene(features)
    t = np.linspace(0.0, T_END, 7)
    sol = kn.solve(scene, rtol=1e-8, t_eval=t)
    assert sol.stats.method == "ida/embedded"
    assert "embedded_unavailable" not in sol.stats.extra
    expected = "gmres" if "materials" in features else "lagged"
    assert sol.stats.extra["embedded_linear_solver"] == expected
    ref = kn.solve(scene, rtol=1e-8, t_eval=t, linsolver="schur")
    assert _rel(sol.displacement, ref.displacement) < 1e-5
    has = ~np.isnan(ref.velocity)
    assert np.array_equal(np.isnan(sol.velocity), ~has)
    assert _rel(sol.velocity[has], ref.velocity[has]) < 1e-5


# -- one material, one load, no mass, given in the new forms: today's scene -----------
@pytest.mark.parametrize("control", ["force", "displacement"])
def test_one_material_one_load_massless_in_the_new_forms_is_todays_scene(control):
    net = kn.lattice(5, 4)
    spec = kn.Prony.paper()
    load = kn.OnOff(0.05 if control == "force" else 0.01, 0.0, 6.0)
    common = dict(strain="green", t_end=12.0)
    today = kn.Scene(net, spec, load, control=control, energy="fung", **common)
    new = kn.Scene(net, [(np.arange(net.n_links), kn.Material(spec, energy="fung"))],
                   [kn.LoadGroup(net.loaded, load, direction=net.direction, control=control)],
                   mass=0.0, damping=np.zeros(net.n_nodes), **common)
    assert new.uniform and new.groups is None and not new.dynamic
    assert new.mass is None and new.damping is None and new.control == control
    assert type(Assembly(new)) is Assembly and Assembly(new).n_v == 0
    t = np.linspace(0.0, 12.0, 13)
    for method, options in (("ida", dict(rtol=1e-8)), ("volterra", dict(dt=0.1))):
        a = kn.solve(today, method=method, t_eval=t, **options)
        b = kn.solve(new, method=method, t_eval=t, **options)
        assert a.stats.method == b.stats.method
        assert a.stats.steps == b.stats.steps
        for field in ("response", "responses", "displacement", "strain", "stress",
                      "reactions", "load"):
            assert np.array_equal(getattr(a, field), getattr(b, field)), (method, field)
        assert a.velocity is None and b.velocity is None
    assert b.stats.method == "volterra" and a.stats.method == "volterra"
    ida = kn.solve(new, rtol=1e-8, t_eval=t)
    assert ida.stats.method == "ida/embedded"
    assert "embedded_unavailable" not in ida.stats.extra


def test_green_materials_and_groups_volterra_agrees_with_ida():
    """Nonlinear (green strain): no closed form, so IDA at rtol 1e-11 against the
    Richardson extrapolation of Volterra at dt and dt/2, which converge at second
    order; the extrapolation lands far closer to IDA than either run."""
    scene = combined_scene(mass=False, strain="green")
    t = np.linspace(0.0, T_END, 13)
    ida = kn.solve(scene, rtol=1e-11, t_eval=t)
    runs = [kn.solve(scene, method="volterra", dt=dt, t_eval=t) for dt in (0.02, 0.01)]
    errs = [_rel(r.displacement, ida.displacement) for r in runs]
    assert abs(np.log2(errs[0] / errs[1]) - 2.0) <= 0.05, errs
    rich = (4 * runs[1].displacement - runs[0].displacement) / 3
    assert _rel(rich, ida.displacement) <= 1e-3 * errs[1]
    rich_r = (4 * runs[1].reactions - runs[0].reactions) / 3
    assert _rel(rich_r, ida.reactions) <= 1e-3 * _rel(runs[1].reactions, ida.reactions)
