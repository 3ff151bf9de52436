"""Linear scenes against exact references computed independently of the package.

The references (tests/references.py) use numpy/scipy only: the Prony closed form, the
matrix exponential of the linear internal-variable system (an augmented-matrix expm gives
the forced response exactly on each constant-load segment), and a linear network system
assembled from the documented geometry. Nothing from kelvinnet (no
Prony.creep_compliance, no solver, no assembly) is used to build a reference; the first
tests below check the references themselves.

Model (per link k = (a, b), D = X_b - X_a, L = |D|): e_k = D.(u_b - u_a)/L^2,
s_k = Kt e_k - sum_n Q_kn, tau_n Q_kn' + Q_kn = gamma_n Kt e_k, Q(0) = 0, and
sum_k s_k de_k/dx_i = F_i(t) at every free dof.

Load convention assumed: OnOff/Step amplitude is the force on EACH loaded node (the same
force per node, DESIGN.md sec. 2); the response is the MEAN loaded-node displacement
along the direction (force control) or the TOTAL reaction force (displacement control).

Error metric (DESIGN.md sec. 7): max_t |response - ref| / max_t |ref| at the output times.
"""
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import kelvinnet as kn  # deliberately unguarded: these tests must fail, not skip, without it
from references import (DEVICE_GEOM, creep_compliance_by_residues, device_force_reference,
                        device_force_system, lattice_geometry, lti_piecewise_constant,
                        network_displacement_system, network_force_system, onoff_segments,
                        prony_relaxation, rel_err, strain_gradient)

# ---------------------------------------------------------------------------------------
# Spectra used below (plain tuples, so the references never touch kn.Prony)
# ---------------------------------------------------------------------------------------
PAPER = dict(taus=3.0 ** np.arange(1, 7), gamma0=0.25, gammas=np.full(6, 0.75 / 6),
             modulus=1.0)
ODD = dict(taus=np.array([0.1, 2.0, 50.0]), gamma0=0.1, gammas=np.array([0.3, 0.2, 0.4]),
           modulus=2.5)
LATTICE_SPEC = dict(taus=np.array([0.5, 5.0, 50.0]), gamma0=0.3,
                    gammas=np.array([0.1, 0.35, 0.25]), modulus=1.7)


def make_prony(spec):
    return kn.Prony(tuple(spec["taus"]), gamma0=spec["gamma0"], gammas=tuple(spec["gammas"]),
                    modulus=spec["modulus"])


# ---------------------------------------------------------------------------------------
# Cross-checks of the references themselves (they still need only numpy/scipy)
# ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("spec", [PAPER, ODD], ids=["paper", "odd"])
def test_reference_device_creep_matches_radau(spec):
    """expm device creep-recovery vs an independent stiff integration of the same ODE."""
    A, B, c, d = device_force_system(**spec)
    t_eval = np.linspace(0.0, 80.0, 161)
    ref = device_force_reference(spec, onoff_segments(1.0, 0.0, 40.0), t_eval)
    out, q = [], np.zeros(A.shape[0])
    for t0, t1, F in ((0.0, 40.0, 1.0), (40.0, 80.0, 0.0)):
        # outputs in [t0, t1) (the last segment also owns t = 80), plus the segment end
        sel = t_eval[(t_eval >= t0) & ((t_eval < t1) | (t1 == t_eval[-1]))]
        pts = sel if sel[-1] == t1 else np.append(sel, t1)
        sol = solve_ivp(lambda t, y: A @ y + B * F, (t0, t1), q, method="Radau",
                        rtol=1e-12, atol=1e-14, t_eval=pts, jac=A)
        assert sol.success
        out.append(c @ sol.y[:, :sel.size] + d * F)
        q = sol.y[:, -1]
    radau = np.concatenate(out)
    assert rel_err(radau, ref) < 1e-9
    # closed-form end points: J(0+) = 1/Kt, creep limit 1/(Kt gamma0) for a long step
    Kt, g0 = spec["modulus"], spec["gamma0"]
    assert ref[0] == pytest.approx(1.0 / Kt, rel=1e-14)
    long = device_force_reference(spec, onoff_segments(1.0, 0.0), [1e3 * spec["taus"].max()])
    assert long[0] == pytest.approx(1.0 / (Kt * g0), rel=1e-10)


@pytest.mark.parametrize("spec", [PAPER, ODD], ids=["paper", "odd"])
def test_reference_network_assembly_reduces_to_device(spec):
    """The general network assembly applied to the device geometry gives the device
    system (force control) and G(t) eps0 (displacement control)."""
    t = np.linspace(0.0, 80.0, 81)
    segs = onoff_segments(1.0, 0.0, 40.0)
    dev = device_force_reference(spec, segs, t)
    net = lti_piecewise_constant(*network_force_system(*DEVICE_GEOM, **spec), segs, t)
    assert rel_err(net, dev) < 1e-13
    relax = lti_piecewise_constant(*network_displacement_system(*DEVICE_GEOM, **spec),
                                   onoff_segments(0.01, 0.0), t)
    assert rel_err(relax, 0.01 * prony_relaxation(t, **spec)) < 1e-12


def test_reference_lattice_strain_gradient():
    """Gm x reproduces e_k = D.(u_b - u_a)/L^2 computed link by link."""
    pos, links, fixed, loaded, direction = lattice_geometry(5, 4)
    free = ~fixed
    dof_index = -np.ones(fixed.shape, dtype=int)
    dof_index[free] = np.arange(int(free.sum()))
    Gm = strain_gradient(pos, links, dof_index, int(free.sum()))
    rng = np.random.default_rng(1)
    u = np.zeros(pos.shape)
    u[free] = rng.standard_normal(int(free.sum()))
    direct = np.array([(pos[b] - pos[a]) @ (u[b] - u[a]) / np.sum((pos[b] - pos[a]) ** 2)
                       for a, b in links])
    np.testing.assert_allclose(Gm @ u[free], direct, rtol=1e-14, atol=1e-15)
    assert len(links) == 4 * 4 + 5 * 3 + 4 * 3


@pytest.mark.parametrize("spec", [PAPER, LATTICE_SPEC], ids=["paper", "lattice"])
def test_reference_lattice_separability(spec):
    """All links share one spectrum, so the lattice creep response is the device creep
    compliance times a constant: the lattice static compliance ratio r^T (Gm^T Gm)^-1 f."""
    pos, links, fixed, loaded, direction = lattice_geometry(5, 4)
    t = np.linspace(0.0, 40.0, 81)
    segs = onoff_segments(1e-3, 0.0, 20.0)
    lat = lti_piecewise_constant(*network_force_system(pos, links, fixed, loaded, direction,
                                                       **spec), segs, t)
    dev = device_force_reference(spec, segs, t)
    # static ratio, computed by a direct least-squares-free route: minimise the elastic
    # energy 1/2 |Gm x|^2 - f.x with a dense solve on the normal equations
    free = ~fixed
    dof_index = -np.ones(fixed.shape, dtype=int)
    dof_index[free] = np.arange(int(free.sum()))
    Gm = strain_gradient(pos, links, dof_index, int(free.sum()))
    f = np.zeros(Gm.shape[1])
    f[dof_index[loaded, 1]] = 1.0
    x = np.linalg.solve(Gm.T @ Gm, f)
    ratio = np.mean(x[dof_index[loaded, 1]])
    assert ratio > 0
    assert rel_err(lat, ratio * dev) < 1e-12


@pytest.mark.parametrize("spec", [PAPER, LATTICE_SPEC], ids=["paper", "lattice"])
def test_reference_lattice_displacement_separability(spec):
    """Displacement control: the reaction is the device relaxation history
    d * [G(t) - H(t - t_off) G(t - t_off)] times the static reaction per unit prescribed
    motion with Kt = 1, here computed from the full stiffness matrix by static
    condensation (K_pp - K_pf K_ff^-1 K_fp), not by the projector used in the system."""
    pos, links, fixed, loaded, direction = lattice_geometry(5, 4)
    t = np.linspace(0.0, 40.0, 81)
    amp, t_off = 1e-2, 20.0
    latD = lti_piecewise_constant(*network_displacement_system(pos, links, fixed, loaded,
                                                              direction, **spec),
                                  onoff_segments(amp, 0.0, t_off), t)
    hist = amp * (prony_relaxation(t, **spec)
                  - np.where(t >= t_off, prony_relaxation(np.maximum(t - t_off, 0.0), **spec),
                             0.0))
    active = ~fixed
    dof_index = -np.ones(fixed.shape, dtype=int)
    dof_index[active] = np.arange(int(active.sum()))
    Gm = strain_gradient(pos, links, dof_index, int(active.sum()))
    Kfull = Gm.T @ Gm
    p = dof_index[loaded, 1]
    f = np.setdiff1d(np.arange(Kfull.shape[0]), p)
    Kc = Kfull[np.ix_(p, p)] - Kfull[np.ix_(p, f)] @ np.linalg.solve(Kfull[np.ix_(f, f)],
                                                                     Kfull[np.ix_(f, p)])
    k_static = np.ones(p.size) @ Kc @ np.ones(p.size)
    assert k_static > 0
    assert rel_err(latD, k_static * hist) < 1e-12


# ---------------------------------------------------------------------------------------
# 1. Device creep-recovery, paper spectrum
# ---------------------------------------------------------------------------------------
CREEP_T = np.linspace(0.0, 80.0, 161)


def _device_creep(rtol):
    scene = kn.Scene(kn.device(), kn.Prony.paper(), kn.OnOff(1.0, 0.0, 40.0),
                     strain="linear", energy="quadratic", control="force", t_end=80.0)
    sol = kn.solve(scene, method="ida", rtol=rtol, t_eval=CREEP_T)
    np.testing.assert_allclose(sol.t, CREEP_T, rtol=0, atol=1e-12)
    ref = device_force_reference(PAPER, onoff_segments(1.0, 0.0, 40.0), CREEP_T)
    return rel_err(sol.response, ref)


def test_device_creep_recovery_paper_spectrum_exact():
    err = _device_creep(1e-10)
    print(f"device creep-recovery, rtol=1e-10: rel. error {err:.3e}")
    assert err <= 1e-8


def test_device_creep_recovery_error_falls_with_rtol():
    rtols = [1e-4, 1e-6, 1e-8, 1e-10]
    errs = [_device_creep(r) for r in rtols]
    for r, e in zip(rtols, errs):
        print(f"rtol={r:.0e}  rel. error={e:.3e}")
    assert all(b < a for a, b in zip(errs, errs[1:])), errs
    assert errs[-1] <= errs[0] / 1e3, errs


# ---------------------------------------------------------------------------------------
# 2. Device relaxation under a displacement step: reaction = G(t) eps0
# ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("spec", [PAPER, ODD], ids=["paper", "odd"])
def test_device_displacement_step_relaxation(spec):
    eps0, t_end = 0.01, 80.0
    t_eval = np.linspace(0.0, t_end, 161)
    prony = kn.Prony.paper() if spec is PAPER else make_prony(spec)
    scene = kn.Scene(kn.device(), prony, kn.Step(eps0, t_on=0.0), strain="linear",
                     energy="quadratic", control="displacement", t_end=t_end)
    sol = kn.solve(scene, method="ida", rtol=1e-10, t_eval=t_eval)
    np.testing.assert_allclose(sol.t, t_eval, rtol=0, atol=1e-12)
    ref = eps0 * prony_relaxation(t_eval, **spec)
    err = rel_err(sol.response, ref)
    print(f"relaxation ({'paper' if spec is PAPER else 'odd'}): rel. error {err:.3e}")
    assert err <= 1e-9


# ---------------------------------------------------------------------------------------
# 3. Linear-strain 5 x 4 lattice, non-paper spectrum, independently assembled system
# ---------------------------------------------------------------------------------------
def test_lattice_builder_matches_documented_numbering():
    pos, links, fixed, loaded, direction = lattice_geometry(5, 4)
    net = kn.lattice(5, 4)
    np.testing.assert_allclose(np.asarray(net.positions, float), pos)
    got = {tuple(sorted(map(int, l))) for l in np.asarray(net.links)}
    assert got == {tuple(l) for l in links} and len(net.links) == len(links)
    np.testing.assert_array_equal(np.asarray(net.fixed, bool), fixed)
    assert sorted(map(int, np.asarray(net.loaded))) == list(loaded)
    np.testing.assert_allclose(np.asarray(net.direction, float), direction)


def test_lattice_force_control_exact():
    t_eval = np.linspace(0.0, 40.0, 161)
    scene = kn.Scene(kn.lattice(5, 4), make_prony(LATTICE_SPEC), kn.OnOff(1e-3, 0.0, 20.0),
                     strain="linear", energy="quadratic", control="force", t_end=40.0)
    sol = kn.solve(scene, method="ida", rtol=1e-10, t_eval=t_eval)
    np.testing.assert_allclose(sol.t, t_eval, rtol=0, atol=1e-12)
    system = network_force_system(*lattice_geometry(5, 4), **LATTICE_SPEC)
    ref = lti_piecewise_constant(*system, onoff_segments(1e-3, 0.0, 20.0), t_eval)
    err = rel_err(sol.response, ref)
    print(f"lattice 5x4 force control: rel. error {err:.3e}")
    assert err <= 1e-8


def test_lattice_displacement_control_exact():
    t_eval = np.linspace(0.0, 40.0, 161)
    scene = kn.Scene(kn.lattice(5, 4), make_prony(LATTICE_SPEC), kn.OnOff(1e-2, 0.0, 20.0),
                     strain="linear", energy="quadratic", control="displacement",
                     t_end=40.0)
    sol = kn.solve(scene, method="ida", rtol=1e-10, t_eval=t_eval)
    np.testing.assert_allclose(sol.t, t_eval, rtol=0, atol=1e-12)
    system = network_displacement_system(*lattice_geometry(5, 4), **LATTICE_SPEC)
    ref = lti_piecewise_constant(*system, onoff_segments(1e-2, 0.0, 20.0), t_eval)
    err = rel_err(sol.response, ref)
    print(f"lattice 5x4 displacement control: rel. error {err:.3e}")
    assert err <= 1e-8


# ---------------------------------------------------------------------------------------
# 4. Load breakpoints between / at output times
# ---------------------------------------------------------------------------------------
T_ON, T_OFF = 0.37, 3.1415


def _device_onoff(t_eval, linsolver="auto"):
    scene = kn.Scene(kn.device(), kn.Prony.paper(), kn.OnOff(1.0, T_ON, T_OFF),
                     strain="linear", energy="quadratic", control="force", t_end=6.0)
    sol = kn.solve(scene, method="ida", rtol=1e-10, t_eval=t_eval, linsolver=linsolver)
    np.testing.assert_allclose(sol.t, t_eval, rtol=0, atol=1e-12)
    ref = device_force_reference(PAPER, onoff_segments(1.0, T_ON, T_OFF), t_eval)
    return np.asarray(sol.response, float), ref


def test_breakpoints_between_output_times():
    t_eval = np.linspace(0.0, 6.0, 13)
    assert not np.any(np.isclose(t_eval, T_ON)) and not np.any(np.isclose(t_eval, T_OFF))
    resp, ref = _device_onoff(t_eval)
    err = rel_err(resp, ref)
    print(f"breakpoints between outputs: rel. error {err:.3e}")
    assert err <= 1e-8
    assert np.all(resp[t_eval < T_ON] == 0.0)  # nothing happens before the load is on
    first_on = np.flatnonzero(t_eval > T_ON)[0]
    assert resp[first_on] >= 1.0  # already includes the elastic jump 1/Kt (and some creep)


def test_breakpoints_at_output_times_report_right_limit():
    t_eval = np.union1d(np.linspace(0.0, 6.0, 13), [T_ON, T_OFF])
    resp, ref = _device_onoff(t_eval)
    err = rel_err(resp, ref)
    print(f"breakpoints at outputs: rel. error {err:.3e}")
    assert err <= 1e-8
    assert np.all(resp[t_eval < T_ON] == 0.0)
    i_on = int(np.flatnonzero(t_eval == T_ON)[0])
    i_off = int(np.flatnonzero(t_eval == T_OFF)[0])
    # at t_on the reported value is the right limit: the elastic jump 1/Kt, Q still 0
    assert resp[i_on] == pytest.approx(1.0, rel=1e-8)
    # at t_off the right limit is after the recovery jump: u = sum Q(t_off)/Kt < 1
    assert resp[i_off] == pytest.approx(ref[i_off], rel=1e-8)
    assert resp[i_off] < resp[i_off - 1] - 0.5


@pytest.mark.parametrize("linsolver, limit", [("sparse", 0), ("sparse", 10**9),
                                              ("embedded", None)],
                         ids=["call-per-output", "all-in-one-call", "embedded-driver"])
def test_every_output_path_reports_breakpoints_exactly(linsolver, limit, monkeypatch):
    """Through scikit-sundae IDA's outputs come from one call per piece on small systems
    and one call per output on large ones (BULK_OUTPUT_LIMIT); the embedded driver
    makes one IDASolve call per output.  All meet the exact reference with outputs at,
    between and without breakpoints."""
    import kelvinnet.solvers.ida as ida
    if limit is not None:
        monkeypatch.setattr(ida, "BULK_OUTPUT_LIMIT", limit)
    t_eval = np.union1d(np.linspace(0.0, 6.0, 13), [T_ON, T_OFF])
    resp, ref = _device_onoff(t_eval, linsolver)
    assert rel_err(resp, ref) <= 1e-8
    assert resp[t_eval == T_ON][0] == pytest.approx(1.0, rel=1e-8)  # right limit
    # only the end time: no inner outputs in any piece, the breakpoints not outputs
    resp, ref = _device_onoff(np.array([0.0, 6.0]), linsolver)
    assert rel_err(resp, ref) <= 1e-8


def test_output_paths_agree_on_every_field(monkeypatch):
    """The scikit-sundae driver's two output paths, all of a piece's outputs from one
    solve() call and one step() call per output, run the same IDA steps: every field
    agrees to round-off.  Each run is checked to have taken the path it is meant to."""
    import kelvinnet.solvers.ida as ida
    scene = kn.Scene(kn.lattice(4, 3), make_prony(LATTICE_SPEC), kn.OnOff(1e-3, 0.0, 2.0),
                     strain="green", t_end=4.0)
    t_eval = np.linspace(0.0, 4.0, 9)  # the breakpoint 2.0 is an output
    choose = ida._bulk_outputs
    sols = []
    for limit in (0, 10**9):
        monkeypatch.setattr(ida, "BULK_OUTPUT_LIMIT", limit)
        taken = []
        monkeypatch.setattr(ida, "_bulk_outputs", lambda n, m: taken.append(choose(n, m))
                            or taken[-1])
        # "schur": the scikit-sundae driver (the embedded one has one output path)
        sol = kn.solve(scene, rtol=1e-9, t_eval=t_eval, linsolver="schur")
        assert sol.stats.extra["linsolver"] == "schur"
        assert taken == [limit > 0] * 2  # both pieces, on the path asked for
        sols.append(sol)
    a, b = sols
    assert a.stats.steps == b.stats.steps
    for name in ("response", "displacement", "strain", "stress"):
        x, y = getattr(a, name), getattr(b, name)
        assert np.max(np.abs(x - y)) <= 1e-12 * np.max(np.abs(y)), name


@pytest.mark.parametrize("control", ["force", "displacement"])
@pytest.mark.parametrize("linsolver", ["embedded", "embedded-ldlt", "embedded-superlu", "schur",
                                       "sparse"])
def test_every_linear_solver_path_meets_the_lattice_reference(linsolver, control, monkeypatch):
    """Every IDA linear-solver path reproduces the independent expm lattice solution;
    the embedded driver with each factorization of the displacement system (this
    lattice's narrow band takes the banded Cholesky unless the band is disallowed; then
    the compiled sparse LDL^T, unless that is refused too, as for a matrix it finds
    indefinite, which leaves SuperLU)."""
    t_eval = np.linspace(0.0, 40.0, 81)
    amp = 1e-3 if control == "force" else 1e-2
    scene = kn.Scene(kn.lattice(5, 4), make_prony(LATTICE_SPEC), kn.OnOff(amp, 0.0, 20.0),
                     control=control, t_end=40.0)
    factorization = "banded-cholesky"
    if linsolver in ("embedded-ldlt", "embedded-superlu"):
        import kelvinnet.assembly.factor as factor
        monkeypatch.setattr(factor, "BAND_FILL_LIMIT", 0.0)
        monkeypatch.setattr(factor, "band_bytes", lambda n, kd: float("inf"))
        factorization = "compiled-ldlt"
        if linsolver == "embedded-superlu":
            from kelvinnet.assembly import sparse_ldl

            def refuse(self, data):
                raise sparse_ldl.NotPositiveDefinite(0)
            monkeypatch.setattr(sparse_ldl.SparseLDLPattern, "factorize", refuse)
            factorization = "superlu"
        linsolver = "embedded"
    sol = kn.solve(scene, rtol=1e-10, t_eval=t_eval, linsolver=linsolver)
    if linsolver == "embedded":
        assert sol.stats.extra["schur_factorization"] == factorization
    build = network_force_system if control == "force" else network_displacement_system
    system = build(*lattice_geometry(5, 4), **LATTICE_SPEC)
    ref = lti_piecewise_constant(*system, onoff_segments(amp, 0.0, 20.0), t_eval)
    assert rel_err(sol.response, ref) <= 1e-8


@pytest.mark.parametrize("linsolver", ["embedded", "schur", "sparse"])
def test_stiff_long_creep_thirteen_decades(linsolver):
    """Relaxation times 1e-6 ... 1e6 s (one per decade), force off at 1e7 s, run to 1e8 s
    with log-spaced outputs: the restart after the breakpoint must resolve 1e-6 s
    transients at t = 1e7 s (each piece runs on its own clock).  Exact reference by
    retardation roots and residues."""
    taus = 10.0 ** np.arange(-6, 7)
    spec = dict(taus=taus, gamma0=0.05, gammas=np.full(13, 0.95 / 13), modulus=1.0)
    t_eval = np.concatenate([[0.0], np.logspace(-7, 8, 46), [1e7 + 1e-6, 1e7 + 1e-3]])
    t_eval = np.unique(t_eval)
    scene = kn.Scene(kn.device(), make_prony(spec), kn.OnOff(1.0, 0.0, 1e7), t_end=1e8)
    J = lambda t: creep_compliance_by_residues(**spec, t=t)
    ref = J(t_eval) - np.where(t_eval >= 1e7, J(np.maximum(t_eval - 1e7, 0.0)), 0.0)
    # the reference passes its own checks: J(0) = 1/K and J(inf) = 1/(K gamma0)
    assert abs(J(np.array([0.0]))[0] - 1.0) < 1e-12
    assert abs(J(np.array([1e12]))[0] - 1 / 0.05) < 1e-9
    errs = [rel_err(kn.solve(scene, rtol=rtol, t_eval=t_eval, linsolver=linsolver).response, ref)
            for rtol in (1e-6, 1e-12)]
    print(f"13 decades, {linsolver}: errors {errs}")
    assert errs[0] <= 1e-5 and errs[1] <= 1e-10
