"""Per-link materials (DESIGN.md 9.2): links of several laws in one scene.

The exact reference is a linear network assembled here with numpy from the positions
and links (per-link modulus, per-link arms; only arms of positive weight carry an
internal variable), integrated by the matrix exponential of its block system.
"""

import numpy as np
import pytest

import kelvinnet as kn
from kelvinnet.assembly import Assembly

from references import (assert_jacobian_matches_fd, lti_piecewise_constant, onoff_segments,
                        strain_gradient)

PAPER = kn.Prony.paper()
# three arms, the middle one of weight zero: it must carry no internal variable
SOFT = kn.Prony([0.5, 5.0, 50.0], gamma0=0.45, gammas=[0.3, 0.0, 0.25])


def halves(net, axis=0):
    """Boolean mask of the links whose midpoint lies below the network's middle."""
    mid = net.positions[net.links].mean(axis=1)[:, axis]
    return mid < 0.5 * (net.positions[:, axis].min() + net.positions[:, axis].max())


def two_material_scene(net, strain="linear", load=None, t_end=30.0, mat_a=None, mat_b=None,
                       axis=0):
    left = halves(net, axis)
    mat_a = mat_a or kn.Material(PAPER, modulus=1.0)
    mat_b = mat_b or kn.Material(SOFT, modulus=3.0)
    return kn.Scene(net, [(np.flatnonzero(left), mat_a), (~left, mat_b)],
                    load or kn.OnOff(0.02, 0.0, 12.0), strain=strain, t_end=t_end)


# -- the independent reference ---------------------------------------------------------
def heterogeneous_linear_system(pos, links, fixed, loaded, direction, link_laws):
    """Linear-strain network under force control with a law per link, assembled here.

    ``link_laws[k] = (modulus, taus, gammas)``.  Free dofs ``x``; ``K = Gm^T diag(Kt) Gm``;
    one internal variable per link and arm of positive weight, ``S_k = sum_n Q_kn``,
    ``x = K^-1 (F f + Gm^T S)``, ``Q_kn' = (gamma_kn Kt_k e_k - Q_kn) / tau_kn``.
    Output: mean loaded-node displacement along ``direction``.  Returns ``(A, B, c, d)``
    and the number of internal variables.
    """
    n_nodes, dim = pos.shape
    free = ~fixed
    dof_index = -np.ones((n_nodes, dim), dtype=int)
    dof_index[free] = np.arange(int(free.sum()))
    nf = int(free.sum())
    Gm = strain_gradient(pos, links, dof_index, nf)
    Kt = np.array([law[0] for law in link_laws])
    K = Gm.T @ (Kt[:, None] * Gm)
    var_link, var_tau, var_gamma = [], [], []
    for k, (_, taus, gammas) in enumerate(link_laws):
        for tau, g in zip(taus, gammas):
            if g > 0:
                var_link.append(k), var_tau.append(tau), var_gamma.append(g)
    var_link, var_tau, var_gamma = map(np.array, (var_link, var_tau, var_gamma))
    nq = var_link.size
    E = np.zeros((len(links), nq))
    E[var_link, np.arange(nq)] = 1.0
    f, r = np.zeros(nf), np.zeros(nf)
    for node in loaded:
        for j in range(dim):
            if dof_index[node, j] >= 0:
                f[dof_index[node, j]] += direction[j]
                r[dof_index[node, j]] += direction[j] / len(loaded)
    Kinv_f = np.linalg.solve(K, f)
    Kinv_CE = np.linalg.solve(K, Gm.T @ E)
    rate = var_gamma * Kt[var_link] / var_tau
    A = -np.diag(1.0 / var_tau) + rate[:, None] * (Gm @ Kinv_CE)[var_link]
    B = rate * (Gm @ Kinv_f)[var_link]
    return (A, B, r @ Kinv_CE, r @ Kinv_f), nq


def reference_response(scene, amplitude, t_off, t):
    net = scene.net
    laws = [None] * net.n_links
    for links, mat in scene.materials:
        for k in links:
            laws[k] = (mat.modulus, mat.spec.taus, mat.spec.gammas)
    system, nq = heterogeneous_linear_system(net.positions, net.links, net.fixed, net.loaded,
                                             net.direction, laws)
    return lti_piecewise_constant(*system, onoff_segments(amplitude, 0.0, t_off), t), nq


# -- exact references ------------------------------------------------------------------
@pytest.fixture(scope="module")
def lattice_case():
    scene = two_material_scene(kn.lattice(6, 6))
    t = np.linspace(0.0, 30.0, 31)
    ref, nq = reference_response(scene, 0.02, 12.0, t)
    return scene, t, ref, nq


def test_two_materials_carry_internal_variables_only_for_active_arms(lattice_case):
    scene, _, _, nq = lattice_case
    left = halves(scene.net)
    expected = 6 * int(left.sum()) + 2 * int((~left).sum())  # SOFT's zero arm drops
    assert nq == expected == scene.n_q
    asm = Assembly(scene)
    assert asm.n_q == expected and asm.n_y == asm.n_free + expected
    assert len(asm.blocks) == 2 and [b.N for b in asm.blocks] == [6, 2]


@pytest.mark.parametrize("linsolver", ["sparse", "schur"])
def test_two_material_lattice_matches_independent_assembly(lattice_case, linsolver):
    scene, t, ref, nq = lattice_case
    sol = kn.solve(scene, rtol=1e-10, t_eval=t, linsolver=linsolver)
    assert sol.stats.unknowns == Assembly(scene).n_free + nq
    assert sol.stats.extra["linsolver"] == linsolver
    assert np.max(np.abs(ref)) > 1e-2
    assert np.max(np.abs(sol.response - ref)) <= 1e-8 * np.max(np.abs(ref))


def test_two_material_lattice_auto_runs_embedded(lattice_case):
    scene, t, ref, _ = lattice_case
    sol = kn.solve(scene, rtol=1e-10, t_eval=t)
    assert sol.stats.method == "ida/embedded"
    assert "embedded_unavailable" not in sol.stats.extra
    assert np.max(np.abs(sol.response - ref)) <= 1e-8 * np.max(np.abs(ref))


def test_two_material_lattice_volterra_converges_to_the_reference(lattice_case):
    """Volterra at dt and dt/2: second order, and the Richardson extrapolation lands on
    the exact reference far below either run's error."""
    scene, t, ref, _ = lattice_case
    runs = [kn.solve(scene, method="volterra", dt=dt, t_eval=t).response
            for dt in (0.2, 0.1)]
    errs = [np.max(np.abs(r - ref)) for r in runs]
    order = np.log2(errs[0] / errs[1])
    assert abs(order - 2.0) <= 0.05  # measured 2.0004
    rich = (4 * runs[1] - runs[0]) / 3
    assert np.max(np.abs(rich - ref)) <= 1e-2 * errs[1]


def test_fields_come_in_link_order():
    """Strain and stress per link in the network's order: a link's strain from the
    displacements, its stress the material's instantaneous response at t = 0+."""
    net = kn.chain(4)
    mats = [([0, 2], kn.Material(PAPER, modulus=1.0)), ([1, 3], kn.Material(SOFT, modulus=3.0))]
    scene = kn.Scene(net, mats, kn.Step(0.1), t_end=1.0)
    sol = kn.solve(scene, rtol=1e-10, t_eval=np.array([0.0, 1.0]))
    u = sol.displacement[0, :, 0]
    L = np.diff(net.positions[:, 0])
    np.testing.assert_allclose(sol.strain[0], np.diff(u) / L, rtol=1e-12)
    # a chain under an end force: every link carries the force; at t = 0+ no arm has relaxed
    np.testing.assert_allclose(sol.stress[0], 0.1, rtol=1e-10)
    moduli = np.array([1.0, 3.0, 1.0, 3.0])
    np.testing.assert_allclose(sol.strain[0] * moduli, 0.1, rtol=1e-10)


# -- the Jacobian ------------------------------------------------------------------------
@pytest.mark.parametrize("energy", ["quadratic", "fung"])
@pytest.mark.parametrize("strain", ["linear", "green", "stretch"])
@pytest.mark.parametrize("net", ["lattice", "lattice3d"])
def test_two_material_jacobian_matches_finite_differences(net, strain, energy):
    network = kn.lattice(4, 3) if net == "lattice" else kn.lattice3d(3, 3, 3)
    fung = energy == "fung"
    mat_a = kn.Material(kn.Prony([0.7, 9.0], gamma0=0.4, gammas=[0.3, 0.3]), modulus=1.3,
                        energy=energy, b=4.0 if fung else None)
    mat_b = kn.Material(SOFT, modulus=2.1, energy=energy, b=9.0 if fung else None)
    asm = Assembly(two_material_scene(network, strain, kn.Step(0.05), mat_a=mat_a,
                                      mat_b=mat_b))
    assert len(asm.blocks) == 2
    rng = np.random.default_rng(7)
    y = np.concatenate([0.05 * rng.standard_normal(asm.n_free),
                        0.02 * rng.standard_normal(asm.n_q)])
    yp = rng.standard_normal(asm.n_y)
    cj, value = 3.7, 0.02
    assert_jacobian_matches_fd(asm, y, yp, cj, value)
    # the compiled residual against the numpy kernels
    r1, r2 = np.empty(asm.n_y), np.empty(asm.n_y)
    asm.residual(y, yp, value, r1)
    asm.residual_numpy(y, yp, value, r2)
    np.testing.assert_allclose(r1, r2, rtol=1e-12, atol=1e-14 * np.max(np.abs(r2)))


def test_block_schur_solve_is_the_inverse_jacobian():
    """The multi-material Schur preconditioner applies J(cj)^-1 exactly (per-link beta,
    refactorized at each setup) on green strain and on linear strain."""
    from kelvinnet.solvers.schur import SchurPreconditioner
    for strain in ("green", "linear"):
        asm = Assembly(two_material_scene(kn.lattice(4, 4), strain, kn.Step(0.05)))
        pre = SchurPreconditioner(asm)
        assert not pre.exact_for_any_cj  # the blocks' arms differ: beta(cj) per link
        rng = np.random.default_rng(3)
        y = np.concatenate([0.03 * rng.standard_normal(asm.n_free),
                            0.01 * rng.standard_normal(asm.n_q)])
        cj, value = 2.3, 0.03
        pre.setup(y, cj, value)
        r = rng.standard_normal(asm.n_y)
        z = np.empty(asm.n_y)
        pre.solve(r, z)
        J = asm.jacobian(y, cj, value)
        assert np.max(np.abs(J @ z - r)) <= 1e-10 * np.max(np.abs(r))


def test_block_schur_fixed_ratio_when_the_arms_are_shared():
    """Same spectrum, different moduli, linear strain: S(cj) = (1 + c beta(cj)) K_xx on
    every link with one beta, so K_xx is factorized once and any cj is exact."""
    from kelvinnet.solvers.schur import SchurPreconditioner
    asm = Assembly(two_material_scene(kn.lattice(4, 4), "linear", kn.Step(0.05),
                                      mat_a=kn.Material(SOFT, modulus=1.0),
                                      mat_b=kn.Material(SOFT, modulus=4.0)))
    assert len(asm.blocks) == 2 and asm.shared_arms
    pre = SchurPreconditioner(asm)
    assert pre.exact_for_any_cj and pre.factorizations == 1
    rng = np.random.default_rng(5)
    y = rng.standard_normal(asm.n_y)
    pre.setup(y, 0.7, 0.0)
    for cj in (0.7, 40.0):
        r = rng.standard_normal(asm.n_y)
        z = np.empty(asm.n_y)
        pre.solve(r, z, cj)
        assert np.max(np.abs(asm.jacobian(y, cj, 0.0) @ z - r)) <= 1e-10 * np.max(np.abs(r))
    assert pre.factorizations == 1


# -- Volterra against IDA in 3-D, green strain ------------------------------------------
def test_heterogeneous_3d_green_lattice_volterra_agrees_with_ida():
    """Two materials (different spectra, moduli and Fung exponents) on a 3 x 3 x 3
    green-strain lattice, creep-recovery: IDA against the Richardson extrapolation of
    Volterra at dt, dt/2, dt/4, which converge at second order."""
    net = kn.lattice3d(3, 3, 3)
    mat_a = kn.Material(kn.Prony([1.0, 10.0], gamma0=0.4, gammas=[0.3, 0.3]), modulus=1.0,
                        energy="fung", b=3.0)
    mat_b = kn.Material(kn.Prony([0.5, 4.0, 40.0], gamma0=0.5, gammas=[0.25, 0.0, 0.25]),
                        modulus=2.0)
    scene = two_material_scene(net, "green", kn.OnOff(0.3, 0.0, 5.0), t_end=10.0,
                               mat_a=mat_a, mat_b=mat_b)
    t = np.linspace(0.0, 10.0, 11)
    ida = kn.solve(scene, rtol=1e-11, t_eval=t)
    runs = [kn.solve(scene, method="volterra", dt=dt, t_eval=t).response
            for dt in (0.2, 0.1, 0.05)]
    d1, d2 = np.max(np.abs(runs[0] - runs[1])), np.max(np.abs(runs[1] - runs[2]))
    assert abs(np.log2(d1 / d2) - 2.0) <= 0.2
    rich = (4 * runs[2] - runs[1]) / 3
    scale = np.max(np.abs(ida.response))
    assert np.max(np.abs(rich - ida.response)) <= 1e-7 * scale
    assert np.max(np.abs(runs[2] - ida.response)) > 1e2 * np.max(np.abs(rich - ida.response))


# -- one material: today's scene, bit for bit -------------------------------------------
@pytest.mark.parametrize("strain", ["linear", "green"])
def test_one_material_is_todays_scene_bit_for_bit(strain):
    net = kn.lattice(5, 4)
    load = kn.OnOff(0.05, 0.0, 6.0)
    today = kn.Scene(net, PAPER, load, strain=strain, energy="fung", t_end=12.0)
    fung = kn.Material(PAPER, energy="fung")
    left = halves(net)
    forms = [fung, [(np.arange(net.n_links), fung)],
             [(left, fung), (~left, kn.Material(PAPER, modulus=1.0, energy="fung", b=10.0))]]
    t = np.linspace(0.0, 12.0, 13)
    ref = kn.solve(today, rtol=1e-8, t_eval=t)
    for spec in forms:
        scene = kn.Scene(net, spec, load, strain=strain, t_end=12.0)
        assert scene.uniform and scene.spec is PAPER and type(Assembly(scene)) is Assembly
        sol = kn.solve(scene, rtol=1e-8, t_eval=t)
        for field in ("response", "displacement", "strain", "stress"):
            assert np.array_equal(getattr(sol, field), getattr(ref, field)), field
        assert sol.stats.unknowns == ref.stats.unknowns


def test_materials_of_a_one_material_scene():
    scene = kn.Scene(kn.chain(3), PAPER, kn.Step(0.1))
    ((links, mat),) = scene.materials
    assert np.array_equal(links, np.arange(3)) and mat.spec is PAPER
    assert mat.energy is scene.energy and scene.n_q == 3 * 6


def test_multi_material_scene_spec_is_its_materials():
    import dataclasses
    scene = two_material_scene(kn.chain(4), t_end=2.0)
    assert scene.energy is None and scene.spec is scene.materials
    again = dataclasses.replace(scene, t_end=3.0)
    assert again.t_end == 3.0 and len(again.materials) == 2
    for (l1, m1), (l2, m2) in zip(scene.materials, again.materials):
        assert np.array_equal(l1, l2) and m1 is m2
    with pytest.raises(ValueError, match="no one spectrum"):
        scene.arms


# -- bad input -----------------------------------------------------------------------------
def bad(spec, match, net=None, **kw):
    with pytest.raises(ValueError, match=match):
        kn.Scene(net or kn.chain(4), spec, kn.Step(0.1), **kw)


def test_bad_materials_name_the_parameter():
    a, b = kn.Material(PAPER), kn.Material(SOFT, modulus=2.0)
    bad([([0, 1], a), ([2], b)], r"spec \(the materials\): 1 link\(s\) have no material: links 3")
    bad([([0, 1, 2], a), ([2, 3], b)], r"spec \(the materials\): link 2 is given twice")
    bad([([0, 1, 1], a), ([2, 3], b)], r"entry 0: link 1 is listed twice")
    bad([([0, 1, 4], a), ([2, 3], b)], r"entry 0: link index 4 is out of range 0..3")
    bad([([0, -1], a), ([1, 2, 3], b)], r"link index -1 is out of range")
    bad([], r"spec \(the materials\): an empty list")
    bad([([], a), ([0, 1, 2, 3], b)], r"entry 0: no links")
    bad([(np.array([True, False, True]), a), ([1, 3], b)],
        r"entry 0: a boolean link mask must have length n_links=4, got 3")
    bad([([0, 1], a), ([2, 3], "soft")], r"entry 1: expected a pair \(link_indices, Material\)")
    bad([([0.0, 1.0], a), ([2, 3], b)], r"link indices must be integers")
    bad(a, r"^energy: a Material carries its own energy", energy="fung")
    bad("paper", r"^spec must be a Prony spectrum, a Material or a list")


def test_bad_material_names_the_parameter():
    for modulus in (0.0, -1.0, np.nan, np.inf, "1"):
        with pytest.raises(ValueError, match="^modulus"):
            kn.Material(PAPER, modulus=modulus)
    with pytest.raises(ValueError, match="^b is Fung's exponent"):
        kn.Material(PAPER, b=3.0)
    with pytest.raises(ValueError, match="^b must be positive"):
        kn.Material(PAPER, energy="fung", b=-1.0)
    with pytest.raises(ValueError, match="^spec must be a Prony"):
        kn.Material([1.0, 2.0])
    # W''(0) = K~ is the material's modulus, not the spectrum's
    stiff = kn.Energy(2.0 * kn.model.elastic.E**2 / 2, name="stiff")
    with pytest.raises(ValueError, match=r"energy stiff: W''\(0\) = 2.0 must equal"):
        kn.Material(PAPER, modulus=3.0, energy=stiff)
    assert kn.Material(PAPER, modulus=2.0, energy=stiff).modulus == 2.0


def test_bad_input_comes_before_any_work(monkeypatch):
    """The materials are checked when the scene is made, before any assembly."""
    import kelvinnet.assembly.blocks as blocks
    monkeypatch.setattr(blocks.BlockAssembly, "_set_laws",
                        lambda *a: pytest.fail("assembled a bad scene"))
    bad([([0, 1], kn.Material(PAPER)), ([1, 2, 3], kn.Material(SOFT))], "given twice")


def test_peers_refuse_multi_material_scenes():
    scene = two_material_scene(kn.chain(4), t_end=2.0)
    for method, opts in (("recursion", {"dt": 0.1}), ("reduced", {})):
        with pytest.raises(ValueError, match=f"method '{method}'.*one-material scenes"):
            kn.solve(scene, method=method, **opts)
    with pytest.raises(ValueError, match="^kernel: a multi-material scene"):
        kn.solve(scene, method="volterra", dt=0.1, kernel=kn.BoxSpectrum(1.0, 0.1, 10.0))


# -- scene files -------------------------------------------------------------------------
TOML_HEAD = ('scene = "custom"\nt_end = 5.0\n[network]\ntype = "lattice"\nnx = 4\nny = 4\n'
             '[load]\ntype = "step"\namplitude = 0.01\n')
SOFT_TOML = ('taus = [0.5, 5.0, 50.0]\ngamma0 = 0.45\ngammas = [0.3, 0.0, 0.25]\n'
             'modulus = 3.0\n')


def read_toml(tmp_path, text):
    from kelvinnet.app.scenes import read_scene_file
    f = tmp_path / "scene.toml"
    f.write_text(text)
    return read_scene_file(f).custom.scene


def test_scene_file_materials_are_the_python_scene(tmp_path):
    """A box over the link midpoints and "rest" give the same materials as the masks in
    Python, and the same solution bit for bit."""
    scene = read_toml(tmp_path, TOML_HEAD
                      + '[[material]]\nlinks = {box_min = [0.0, 0.0], box_max = [1.2, 3.0]}\n'
                      + 'reading = "3^n"\n'
                      + '[[material]]\nlinks = "rest"\n' + SOFT_TOML + 'energy = "fung"\nb = 4.0\n')
    net = kn.lattice(4, 4)
    left = net.positions[net.links].mean(axis=1)[:, 0] <= 1.2
    mine = kn.Scene(net, [(left, kn.Material(PAPER)),
                          (~left, kn.Material(SOFT, modulus=3.0, energy="fung", b=4.0))],
                    kn.Step(0.01), t_end=5.0)
    assert not scene.uniform and len(scene.materials) == 2
    for (l1, m1), (l2, m2) in zip(scene.materials, mine.materials):
        assert np.array_equal(l1, l2) and m1.same_law(m2)
    t = np.linspace(0.0, 5.0, 6)
    a, b = (kn.solve(s, rtol=1e-8, t_eval=t) for s in (scene, mine))
    assert np.array_equal(a.displacement, b.displacement)


@pytest.mark.parametrize("materials, match", [
    ('[[material]]\nlinks = "rest"\n[[material]]\nlinks = "rest"\n', r"'material\[1\]\.links'"
     r": \"rest\" is already taken by material\[0\]"),
    ('[[material]]\nlinks = [0, 1]\n', r"scene: spec \(the materials\): 31 link\(s\) have no"),
    ('[[material]]\nlinks = "rest"\nmodulus = -1.0\n', r"\[material\[0\]\]: modulus must be "
     "positive"),
    ('[[material]]\nlinks = "rest"\nshear = 1.0\n', r"unknown key 'material\[0\]\.shear'"),
    ('[[material]]\nlinks = "left"\n', r"key 'material\[0\]\.links': links are a list"),
    ('[[material]]\nlinks = "rest"\ngamma0 = 0.5\n', r"'material\[0\]\.gamma0' applies only "
     r"with material\[0\]\.taus"),
    ('energy = "fung"\n[[material]]\nlinks = "rest"\n', r"'energy' and \[\[material\]\] both"),
    ('[spectrum]\n[[material]]\nlinks = "rest"\n', r"'spectrum' and \[\[material\]\] both"),
])
def test_scene_file_bad_materials_name_the_key(tmp_path, materials, match):
    from kelvinnet.app.scenes import SceneFileError
    head = TOML_HEAD
    if materials.startswith("energy"):
        head, materials = 'energy = "fung"\n' + TOML_HEAD, materials.split("\n", 1)[1]
    with pytest.raises(SceneFileError, match=match):
        read_toml(tmp_path, head + materials)
