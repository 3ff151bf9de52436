"""Nodal mass and damping (DESIGN.md 9.3): exact references, Jacobian, energy balance,
the overdamped path unchanged, and bad input.

Every reference is assembled here from the documented model with numpy/scipy
(``references.py``); none comes from the package.
"""
import numpy as np
import pytest

import kelvinnet as kn
from kelvinnet.assembly import Assembly

from references import (assert_jacobian_matches_fd, lattice_geometry,
                        lti_piecewise_constant, onoff_segments, rel_err, strain_gradient)

TAUS, GAMMA0 = np.array([0.7, 4.0]), 0.4
GAMMAS = np.array([0.35, 0.25])
MODULUS = 2.0


def _spec():
    return kn.Prony(TAUS, gamma0=GAMMA0, gammas=GAMMAS, modulus=MODULUS)


def device_system(m, c):
    """Device (L = 1, linear strain, quadratic energy): state [x, v, Q_1..Q_N] with
    m x'' + c x' + Kt x - sum Q = F and tau_n Q_n' = gamma_n Kt x - Q_n; a massless
    damped device is the first-order state [x, Q]."""
    N = TAUS.size
    if m == 0:
        A = np.zeros((1 + N, 1 + N))
        A[0, 0], A[0, 1:] = -MODULUS / c, 1.0 / c
        A[1:, 0] = GAMMAS * MODULUS / TAUS
        A[1:, 1:] = -np.diag(1.0 / TAUS)
        B = np.zeros(1 + N)
        B[0] = 1.0 / c
        return A, B, np.eye(1 + N)[0]
    A = np.zeros((2 + N, 2 + N))
    A[0, 1] = 1.0
    A[1, 0], A[1, 1], A[1, 2:] = -MODULUS / m, -c / m, 1.0 / m
    A[2:, 0] = GAMMAS * MODULUS / TAUS
    A[2:, 2:] = -np.diag(1.0 / TAUS)
    B = np.zeros(2 + N)
    B[1] = 1.0 / m
    return A, B, np.eye(2 + N)[0]


def _lti(A, B, out, segments, t):
    return lti_piecewise_constant(A, B, out, 0.0, segments, t)


# Underdamped (c^2 < 4 m k), overdamped (c^2 > 4 m k), and massless with damping.
DEVICES = {"underdamped": (1.0, 0.3), "overdamped": (0.05, 3.0), "massless-damped": (0.0, 0.8)}


@pytest.mark.parametrize("linsolver", ["sparse", "schur", "embedded"])
@pytest.mark.parametrize("case", DEVICES)
def test_device_with_mass_matches_the_matrix_exponential(case, linsolver):
    m, c = DEVICES[case]
    if m:
        k = MODULUS  # instantaneous stiffness; the regime holds for it and for K0
        assert (c * c < 4 * m * k * GAMMA0) if case == "underdamped" else (c * c > 4 * m * k)
    load = kn.OnOff(1.5, 0.0, 6.0)
    scene = kn.Scene(kn.device(), _spec(), load, t_end=12.0, mass=m, damping=c)
    t = np.linspace(0, 12.0, 241)
    sol = kn.solve(scene, rtol=1e-11, t_eval=t, linsolver=linsolver)
    A, B, out = device_system(m, c)
    segs = onoff_segments(1.5, 0.0, 6.0)
    ref = _lti(A, B, out, segs, t)
    assert rel_err(sol.response, ref) < 1e-8
    assert sol.stats.method == f"ida/{linsolver}"
    if m:
        v_ref = _lti(A, B, np.eye(A.shape[0])[1], segs, t)
        assert rel_err(sol.velocity[:, 1, 0], v_ref) < 1e-8
        assert np.all(sol.velocity[:, 0, 0] == 0.0)  # the clamped node
    else:
        assert sol.velocity is None  # no velocity unknown at all


def test_error_decreases_with_the_tolerance():
    m, c = DEVICES["underdamped"]
    scene = kn.Scene(kn.device(), _spec(), kn.OnOff(1.0, 0.0, 5.0), t_end=10.0,
                     mass=m, damping=c)
    t = np.linspace(0, 10.0, 201)
    A, B, out = device_system(m, c)
    ref = _lti(A, B, out, onoff_segments(1.0, 0.0, 5.0), t)
    errs = [rel_err(kn.solve(scene, rtol=r, t_eval=t, linsolver="sparse").response, ref)
            for r in (1e-5, 1e-7, 1e-9, 1e-11)]
    assert all(b < a / 5 for a, b in zip(errs, errs[1:])), errs
    assert errs[0] < 1e-3 and errs[-1] < 1e-8, errs


def lattice_system(nx, ny, mass, damping):
    """Linear-strain lattice, force control, per-node mass (zero allowed: those dofs in
    equilibrium) and damping on the massed nodes, assembled from the documented geometry:
    state [x_m, v_m, Q] after eliminating the massless dofs x_a by
    K_aa x_a = f_a F - K_am x_m + G_a^T S."""
    pos, links, fixed, loaded, direction = lattice_geometry(nx, ny)
    n_nodes, dim = pos.shape
    free = ~fixed
    dof_index = -np.ones((n_nodes, dim), dtype=int)
    dof_index[free] = np.arange(int(free.sum()))
    nf, nl, N = int(free.sum()), len(links), TAUS.size
    G = strain_gradient(pos, links, dof_index, nf)
    K = MODULUS * G.T @ G
    f, r = np.zeros(nf), np.zeros(nf)
    node_of = np.empty(nf, dtype=int)
    for node in range(n_nodes):
        for j in range(dim):
            if dof_index[node, j] >= 0:
                node_of[dof_index[node, j]] = node
    for node in loaded:
        for j in range(dim):
            f[dof_index[node, j]] += direction[j]
            r[dof_index[node, j]] += direction[j] / len(loaded)
    md, cd = mass[node_of], damping[node_of]
    mi, ai = np.flatnonzero(md > 0), np.flatnonzero(md == 0)
    E = np.kron(np.ones((1, N)), np.eye(nl))  # S = E Q
    # x_a = X_m x_m + X_F F + X_Q Q
    Kaa_inv = np.linalg.inv(K[np.ix_(ai, ai)]) if ai.size else np.zeros((0, 0))
    X_m = -Kaa_inv @ K[np.ix_(ai, mi)]
    X_F = Kaa_inv @ f[ai]
    X_Q = Kaa_inv @ G[:, ai].T @ E
    nm, nq = mi.size, N * nl
    n = 2 * nm + nq
    A, B = np.zeros((n, n)), np.zeros(n)
    M_inv = 1.0 / md[mi]
    A[:nm, nm:2 * nm] = np.eye(nm)
    # M v' = f_m F - C v - K_mm x_m - K_ma x_a + G_m^T S
    Kmm, Kma = K[np.ix_(mi, mi)], K[np.ix_(mi, ai)]
    A[nm:2 * nm, :nm] = M_inv[:, None] * (-Kmm - Kma @ X_m)
    A[nm:2 * nm, nm:2 * nm] = -np.diag(M_inv * cd[mi])
    A[nm:2 * nm, 2 * nm:] = M_inv[:, None] * (G[:, mi].T @ E - Kma @ X_Q)
    B[nm:2 * nm] = M_inv * (f[mi] - Kma @ X_F)
    # tau_n Q_n' = gamma_n Kt (G_m x_m + G_a x_a) - Q_n
    for k, (g, tau) in enumerate(zip(GAMMAS, TAUS)):
        rows = slice(2 * nm + k * nl, 2 * nm + (k + 1) * nl)
        A[rows, :nm] = g * MODULUS / tau * (G[:, mi] + G[:, ai] @ X_m)
        A[rows, 2 * nm:] = g * MODULUS / tau * (G[:, ai] @ X_Q)
        A[rows, rows] -= np.eye(nl) / tau
        B[rows] = g * MODULUS / tau * (G[:, ai] @ X_F)
    out = np.zeros(n)
    out[:nm] = r[mi]
    out[2 * nm:] = r[ai] @ X_Q
    return A, B, out, float(r[ai] @ X_F)


@pytest.mark.parametrize("linsolver", ["sparse", "schur", "embedded"])
@pytest.mark.parametrize("massless", [False, True])
def test_lattice_with_nodal_masses_matches_the_matrix_exponential(linsolver, massless):
    nx, ny = 3, 3
    rng = np.random.default_rng(7)
    mass = rng.uniform(0.2, 1.0, nx * ny)
    if massless:
        mass[4] = 0.0  # the middle node stays in equilibrium (algebraic)
    damping = np.where(mass > 0, rng.uniform(0.0, 0.4, nx * ny), 0.0)
    load = kn.OnOff(0.8, 0.0, 4.0)
    scene = kn.Scene(kn.lattice(nx, ny), _spec(), load, t_end=8.0, mass=mass, damping=damping)
    t = np.linspace(0, 8.0, 161)
    sol = kn.solve(scene, rtol=1e-11, t_eval=t, linsolver=linsolver)
    A, B, out, d = lattice_system(nx, ny, mass, damping)
    ref = lti_piecewise_constant(A, B, out, d, onoff_segments(0.8, 0.0, 4.0), t)
    assert rel_err(sol.response, ref) < 1e-8
    assert np.isnan(sol.velocity[0, 4]).all() == massless


@pytest.mark.parametrize("linsolver", ["sparse", "schur", "embedded"])
def test_prescribed_displacement_next_to_a_mass_matches_the_matrix_exponential(linsolver):
    """chain(2) under displacement control: node 2 prescribed (no mass), node 1 massed
    and damped.  Linear strain, L = 1: e_1 = x, e_2 = u_p - x, s_k = Kt e_k - S_k,
    m x'' + c x' + s_1 - s_2 = 0; the response is the reaction s_2.  At the jumps of
    u_p the massed x and v are continuous (no impulse through a finite spring)."""
    m, c, N = 0.5, 0.2, TAUS.size
    n = 2 + 2 * N  # [x, v, Q_1 (link 1), Q_2 (link 2)]
    A, B = np.zeros((n, n)), np.zeros(n)
    A[0, 1] = 1.0
    A[1, 0], A[1, 1] = -2 * MODULUS / m, -c / m
    A[1, 2:2 + N], A[1, 2 + N:] = 1.0 / m, -1.0 / m
    B[1] = MODULUS / m
    for k in range(N):
        A[2 + k, 0] = GAMMAS[k] * MODULUS / TAUS[k]
        A[2 + N + k, 0] = -GAMMAS[k] * MODULUS / TAUS[k]
        B[2 + N + k] = GAMMAS[k] * MODULUS / TAUS[k]
        A[2 + k, 2 + k] = A[2 + N + k, 2 + N + k] = -1.0 / TAUS[k]
    out = np.zeros(n)
    out[0], out[2 + N:] = -MODULUS, -1.0
    t = np.linspace(0.0, 10.0, 201)
    scene = kn.Scene(kn.chain(2), _spec(), kn.OnOff(0.3, 1.0, 5.0), control="displacement",
                     t_end=10.0, mass=[0.0, m, 7.0], damping=[0.0, c, 1.0])  # node 2: ignored
    sol = kn.solve(scene, rtol=1e-11, t_eval=t, linsolver=linsolver)
    ref = lti_piecewise_constant(A, B, out, MODULUS, onoff_segments(0.3, 1.0, 5.0), t)
    assert rel_err(sol.response, ref) < 1e-8
    assert np.isnan(sol.velocity[:, 2, 0]).all()  # prescribed: no velocity unknown


STRAINS = ["linear", "green", "stretch"]
ENERGIES = ["quadratic", "fung"]


def _dynamic_scene(net, strain, energy, rng, control="force"):
    spec = kn.Prony.paper()
    energy = kn.Fung(b=4.0) if energy == "fung" else energy
    mass = rng.uniform(0.5, 2.0, net.n_nodes)
    damping = rng.uniform(0.1, 1.0, net.n_nodes)
    mass[net.n_nodes // 2] = 0.0  # massless, damped (first-order row)
    mass[net.n_nodes - 1] = damping[net.n_nodes - 1] = 0.0  # algebraic
    return kn.Scene(net, spec, kn.Step(0.2), strain=strain, energy=energy, control=control,
                    mass=mass, damping=damping)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("energy", ENERGIES)
@pytest.mark.parametrize("strain", STRAINS)
def test_jacobian_with_mass_and_damping_matches_finite_differences(strain, energy, dim):
    rng = np.random.default_rng(3)
    net = kn.lattice(3, 3) if dim == 2 else kn.lattice3d(3, 3, 3)
    asm = Assembly(_dynamic_scene(net, strain, energy, rng))
    inr = asm.inertia
    assert inr.n_v > 0 and inr.damped.size > 0 and inr.algebraic.size > 0
    y = 0.05 * rng.standard_normal(asm.n_y)
    yp = 0.05 * rng.standard_normal(asm.n_y)
    assert_jacobian_matches_fd(asm, y, yp, 3.7, 0.2)
    # the compiled residual against the numpy reference, inertia rows included
    r1, r2 = np.empty(asm.n_y), np.empty(asm.n_y)
    asm.residual(y, yp, 0.2, r1)
    asm.residual_numpy(y, yp, 0.2, r2)
    assert np.max(np.abs(r1 - r2)) < 1e-13


@pytest.mark.parametrize("strain", ["linear", "green"])
def test_schur_preconditioner_inverts_the_newton_matrix_with_mass(strain):
    from kelvinnet.solvers.schur import SchurPreconditioner
    rng = np.random.default_rng(5)
    asm = Assembly(_dynamic_scene(kn.lattice(4, 3), strain, "quadratic", rng))
    y = 0.02 * rng.standard_normal(asm.n_y)
    cj = 2.3
    pre = SchurPreconditioner(asm)
    assert not pre.exact_for_any_cj
    pre.setup(y, cj, 0.2)
    r = rng.standard_normal(asm.n_y)
    z = np.empty(asm.n_y)
    pre.solve(r, z)
    J = asm.jacobian(y, cj, 0.2)
    assert np.max(np.abs(J @ z - r)) < 1e-10 * np.max(np.abs(r))


def _stored_energy(strain_hist, Q_hist, gammas, modulus, gamma0):
    """DESIGN 9.3: Psi = sum_k Kt [gamma0 e^2 + sum_n gamma_n (e - alpha_n)^2] / 2,
    Q_n = gamma_n Kt alpha_n."""
    alpha = Q_hist / (gammas * modulus)
    e = strain_hist[..., None]
    return 0.5 * modulus * (gamma0 * strain_hist ** 2
                            + np.sum(gammas * (e - alpha) ** 2, axis=-1)).sum(axis=-1)


def test_energy_balance_of_a_nonlinear_scene_with_mass():
    """Green strain, quadratic energy, mass, no damping, a load switched off: the work of
    the load equals stored + kinetic + dissipated energy, to the integrator's tolerance,
    the mismatch shrinking with rtol.  Q and the arms' dissipation rate come from the
    output stresses: with S = sum_n Q_n known, each Q_n is integrated here exactly from
    its linear ODE tau Q' + Q = gamma sigma_e(e) on the fine output grid (the solver's
    Q is not an output), and the work from F . v by the trapezoid rule on that grid,
    both second order in the output spacing, far finer than the tolerance studied."""
    net = kn.chain(3)
    spec = kn.Prony([0.5, 3.0], gamma0=0.5, modulus=1.0)
    taus, gammas, g0, K = spec.taus, spec.gammas, spec.gamma0, spec.modulus
    mass = np.array([0.0, 0.6, 0.9, 0.4])
    load = kn.OnOff(0.3, 0.0, 3.0)
    scene = kn.Scene(net, spec, load, strain="green", t_end=6.0, mass=mass)
    loaded = np.asarray(net.loaded)
    t = np.linspace(0.0, 6.0, 60001)
    mismatch = []
    rtols = (1e-6, 1e-8, 1e-10)
    for rtol in rtols:
        sol = kn.solve(scene, rtol=rtol, t_eval=t, linsolver="sparse")
        e = sol.strain                                    # (n_t, n_links)
        sigma_e = K * e                                   # quadratic energy
        # Q_n by the exact exponential integrator of its linear ODE with sigma_e
        # linear between outputs (second order in the spacing).
        Q = np.zeros((t.size, e.shape[1], taus.size))
        dt = np.diff(t)[:, None]
        for n, (tau, g) in enumerate(zip(taus, gammas)):
            a = np.exp(-dt / tau)
            phi1 = tau / dt * (1 - a)  # weights of the piecewise-linear forcing
            w0 = phi1 - a
            w1 = 1 - phi1
            for j in range(1, t.size):
                Q[j, :, n] = (a[j - 1] * Q[j - 1, :, n]
                              + g * (w0[j - 1] * sigma_e[j - 1] + w1[j - 1] * sigma_e[j]))
        # the solver's own stress carries S = sum Q: check we rebuilt the same Q
        assert np.max(np.abs((sigma_e - Q.sum(-1)) - sol.stress)) < 50 * rtol + 1e-9
        alpha_dot = np.gradient(Q, t, axis=0) / (gammas * K)
        diss_rate = np.sum(K * gammas * taus * alpha_dot ** 2, axis=(1, 2))
        dissipated = np.concatenate([[0.0], np.cumsum(0.5 * (diss_rate[1:] + diss_rate[:-1])
                                                      * np.diff(t))])
        v = sol.velocity[:, loaded, 0]
        power = sol.load * v.sum(axis=1)
        # the load jumps at t_off: integrate the work piecewise, F v is continuous on each
        work = np.concatenate([[0.0], np.cumsum(0.5 * (power[1:] + power[:-1]) * np.diff(t))])
        off = np.searchsorted(t, 3.0)
        # the trapezoid across the jump used the right limit F = 0 at t_off: correct it
        work[off:] += 0.5 * (t[off] - t[off - 1]) * 0.3 * v[off].sum()
        kinetic = 0.5 * np.sum(mass[None, 1:] * sol.velocity[:, 1:, 0] ** 2, axis=1)
        psi = _stored_energy(e, Q, gammas, K, g0)
        balance = work - (psi + kinetic + dissipated)
        mismatch.append(float(np.max(np.abs(balance)) / np.max(np.abs(work))))
        assert np.all(np.isfinite(balance))
    # a small multiple of rtol above the floor of the quadratures on the output grid
    # (about 3e-9: the mismatch at rtol 1e-12), shrinking as rtol tightens
    assert all(b < a / 5 for a, b in zip(mismatch, mismatch[1:])), mismatch
    assert all(mm < 50 * r + 5e-9 for mm, r in zip(mismatch, rtols)), mismatch


def test_no_mass_is_todays_path_bit_identical():
    base = dict(strain="green")
    spec, load = kn.Prony.paper(), kn.OnOff(0.05, 0.0, 40.0)
    plain = kn.solve(kn.Scene(kn.lattice(4, 4), spec, load, **base), rtol=1e-7,
                     linsolver="schur")
    zero = kn.solve(kn.Scene(kn.lattice(4, 4), spec, load, mass=0.0, damping=[0.0] * 16,
                             **base), rtol=1e-7, linsolver="schur")
    assert np.array_equal(plain.displacement, zero.displacement)
    assert np.array_equal(plain.stress, zero.stress)
    assert plain.stats.steps == zero.stats.steps
    assert plain.velocity is None and zero.velocity is None
    assert Assembly(kn.Scene(kn.lattice(4, 4), spec, load, mass=0.0)).inertia is None


def test_mass_only_on_clamped_nodes_is_the_overdamped_model():
    net = kn.lattice(3, 3)
    mass = np.zeros(9)
    mass[:3] = 1.0  # the clamped bottom row
    scene = kn.Scene(net, kn.Prony.paper(), kn.Step(0.1), mass=mass)
    assert not scene.dynamic and Assembly(scene).n_v == 0


def test_elastic_scene_with_mass_is_not_static():
    """No arms, with mass: IDA on x and v (a mass on a spring), not the static path."""
    spec = kn.Prony([1.0], gamma0=1.0, gammas=[0.0], modulus=4.0)
    scene = kn.Scene(kn.device(), spec, kn.Step(1.0), t_end=5.0, mass=1.0)
    t = np.linspace(0, 5.0, 101)
    sol = kn.solve(scene, rtol=1e-10, t_eval=t, linsolver="sparse")
    assert sol.stats.method == "ida/sparse"
    # m x'' + k x = F from rest: x = (F/k)(1 - cos(w t)), w = sqrt(k/m)
    assert rel_err(sol.response, 0.25 * (1 - np.cos(2.0 * t))) < 1e-8
    static = kn.solve(kn.Scene(kn.device(), spec, kn.Step(1.0), t_end=5.0), t_eval=t)
    assert static.stats.method == "ida/static"


def test_methods_of_the_overdamped_model_refuse_mass():
    scene = kn.Scene(kn.device(), kn.Prony.paper(), kn.Step(1.0), t_end=10.0, mass=1.0)
    for method, opts in (("volterra", {"dt": 0.1}), ("recursion", {"dt": 0.1}),
                         ("reduced", {})):
        with pytest.raises(ValueError, match=f"{method}.*mass or damping"):
            kn.solve(scene, method=method, **opts)
    sol = kn.solve(scene, rtol=1e-6)  # "auto": IDA's embedded driver runs it
    assert sol.stats.method == "ida/embedded"


@pytest.mark.parametrize("name", ["mass", "damping"])
@pytest.mark.parametrize("bad", [-1.0, np.nan, np.inf, [1.0, 2.0, 3.0], [1.0, -0.5], "heavy",
                                 [[1.0, 1.0]]])
def test_bad_mass_or_damping_names_the_parameter(name, bad):
    with pytest.raises(ValueError, match=name):
        kn.Scene(kn.device(), kn.Prony.paper(), kn.Step(1.0), **{name: bad})


def test_velocity_is_exported(tmp_path):
    scene = kn.Scene(kn.device(), _spec(), kn.Step(1.0), t_end=2.0, mass=1.0, damping=0.5)
    sol = kn.solve(scene, rtol=1e-6, t_eval=np.linspace(0, 2, 5))
    npz, _ = sol.save(tmp_path / "run", fields=True)
    back = kn.Solution.load_npz(npz)
    assert np.array_equal(back["velocity"], sol.velocity)
    header = (tmp_path / "run.nodes.csv").read_text().splitlines()[0].split(",")
    assert "v_x" in header
    assert "v_x" in (tmp_path / "run.columns.csv").read_text()
    pvd = sol.save_vtk(tmp_path / "vtk")
    assert 'Name="velocity"' in (pvd.parent / "solution_0001.vtu").read_text()


def test_scene_file_mass_and_damping_build_the_same_scene(tmp_path):
    """A custom scene file's top-level ``mass`` and ``damping`` (a number, or one per
    node) give the scene the Python API builds, bit for bit; a bad value names the key."""
    from kelvinnet.app.scenes import SceneFileError, read_scene_file
    text = ('scene = "custom"\nt_end = 4.0\nmass = [0.0, 0.0, 0.5, 0.25]\ndamping = 0.1\n'
            '[network]\ntype = "chain"\nn = 3\n[spectrum]\ntaus = [1.0, 10.0]\n'
            '[load]\ntype = "onoff"\namplitude = 0.5\nt_on = 0.0\nt_off = 2.0\n')
    (tmp_path / "m.toml").write_text(text)
    scene = read_scene_file(tmp_path / "m.toml").custom.scene
    ref = kn.Scene(kn.chain(3), kn.Prony([1.0, 10.0]), kn.OnOff(0.5, 0.0, 2.0), t_end=4.0,
                   mass=[0.0, 0.0, 0.5, 0.25], damping=0.1)
    t = np.linspace(0.0, 4.0, 9)
    a = kn.solve(scene, rtol=1e-8, t_eval=t)
    b = kn.solve(ref, rtol=1e-8, t_eval=t)
    np.testing.assert_array_equal(a.displacement, b.displacement)
    np.testing.assert_array_equal(a.velocity, b.velocity)
    (tmp_path / "bad.toml").write_text(text.replace("damping = 0.1", "damping = -1.0"))
    with pytest.raises(SceneFileError, match="damping"):
        read_scene_file(tmp_path / "bad.toml")


def _pchip_device_reference(A, B, out, tk, fk):
    """The device's response at ``tk[1:]`` under scipy's pchip through ``(tk, fk)``:
    on each interval the cubic's ``[F, F', F'', F''']`` joins the state, driven by a
    chain (``F'''`` constant there), and ``exp(M h)`` carries it across."""
    from scipy.interpolate import PchipInterpolator
    from scipy.linalg import expm

    P, n = PchipInterpolator(tk, fk), A.shape[0]
    M = np.zeros((n + 4, n + 4))
    M[:n, :n], M[:n, n] = A, B
    M[n, n + 1] = M[n + 1, n + 2] = M[n + 2, n + 3] = 1.0
    z, rows = np.zeros(n), []
    for t0, t1 in zip(tk[:-1], tk[1:]):
        z = (expm(M * (t1 - t0)) @ np.concatenate([z, [P(t0, d) for d in range(4)]]))[:n]
        rows.append(z)
    return np.array(rows) @ out, np.array(rows)


@pytest.mark.parametrize("case", DEVICES)
def test_pchip_table_with_mass_matches_the_matrix_exponential_in_linear_steps(case,
                                                                              monkeypatch):
    """120 pchip pieces of 1/60 s (the samples of ``(1 - cos(pi t)) / 2``): the
    response and velocity against the matrix exponential of the device with the cubic
    load, falling with rtol, in about the steps of the linear Table through the same
    samples.  Each piece's first step is sized by the load's part of the local error
    (``h^3/6 ||y'''||``), not by ``sqrt(rtol)`` times the piece's time scale, which
    cost twice the steps (1800 against 936 at rtol 1e-6 on the lightly damped
    device).  The bound on the error is the global error of a ringing device
    restarted at every sample: 30-190 rtol measured here on the response.  The
    restart at every sample is what this checks (the embedded driver would otherwise
    carry on across these samples: ``test_solve_join.py``)."""
    from kelvinnet.solvers import ida

    monkeypatch.setattr(ida, "JOIN_CONTINUOUS", False)
    m, c = DEVICES[case]
    tk = np.arange(121) / 60.0
    fk = 0.5 * (1.0 - np.cos(np.pi * tk))
    A, B, out = device_system(m, c)
    ref, states = _pchip_device_reference(A, B, out, tk, fk)
    errors = []
    for rtol in (1e-6, 1e-8):
        steps = {}
        for kind in ("pchip", "linear"):
            scene = kn.Scene(kn.device(), _spec(), kn.Table(tk, fk, kind=kind),
                             t_end=tk[-1], mass=m, damping=c)
            sol = kn.solve(scene, rtol=rtol, t_eval=tk[1:])
            steps[kind] = sol.stats.steps
            if kind == "pchip":
                err = rel_err(sol.response, ref)
                if m:
                    err = max(err, rel_err(sol.velocity[:, 1, 0], states[:, 1]))
        assert err < 300 * rtol, (rtol, err)
        assert steps["pchip"] < 1.25 * steps["linear"], (rtol, steps)
        errors.append(err)
    assert errors[0] > 10 * errors[1], errors
