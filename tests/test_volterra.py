"""The Volterra reference solver: order of convergence, agreement with IDA, the box
spectrum, failures and bad input.

Exact references are built with numpy/scipy only (tests/references.py: matrix
exponentials of the linear internal-variable system, a lattice stiffness assembled from
the documented geometry); nothing from kelvinnet's spectrum, assembly or solvers is used to
build them.  Where no exact solution exists (green and stretch strain, Fung energy),
the reference is IDA at rtol=1e-12: an independent method (adaptive BDF on the ODE form)
whose error is orders of magnitude below the Volterra errors measured.

Linear networks: with one spectrum on every link and linear strain, the response is the
device's time shape times the lattice's static response.  Proof: let u_s be the static
solution for a unit load; then x(t) = u_s c(t) gives link stresses
s_k = K e_k(u_s) (g * dc)(t), which balances F(t) exactly when (g * dc) = F/F_unit, i.e.
c = K J * dF (force control), and is self-equilibrated with reaction R_s (g * du)(t) in
displacement control.  The static part is assembled independently.

Error metric (DESIGN.md): max_t |response - ref| / max_t |ref|.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg as sla
import scipy.special
import sympy as sp

import kelvinnet as kn
from kelvinnet.analysis.crosscheck import main as crosscheck_main
from kelvinnet.analysis.crosscheck import observed_order, richardson
from kelvinnet.model.elastic import E, K
from kelvinnet.solvers.volterra import refine_geometric
from references import (device_force_reference, lattice_geometry, onoff_segments, rel_err,
                        static_response)

TAUS, GAMMA0, GAMMAS, MOD = (1.0, 5.0, 50.0), 0.3, (0.2, 0.3, 0.2), 1.7
T_END, T_OFF = 16.0, 8.0
DTS = 0.2 / 2.0 ** np.arange(5)            # four halvings
T_OUT = np.arange(0.0, T_END + 1e-9, 0.4)  # on every grid
SLOPE, PERIOD = 0.05, 8.0                  # triangle displacement: peak 0.1


def spec():
    return kn.Prony(TAUS, gamma0=GAMMA0, gammas=GAMMAS, modulus=MOD)


def slope(dts, errs):
    return float(np.polyfit(np.log(dts), np.log(errs), 1)[0])


# -- independent exact references ---------------------------------------------------------
def _arrays():
    tau, gam = np.array(TAUS), np.array(GAMMAS)
    return tau, gam


def device_creep_exact(t, amplitude=1.0, t_off=T_OFF):
    """Device, linear strain, force F(t) = amplitude on [0, t_off): x = (F + sum Q)/K,
    Q' = diag(1/tau)(gamma (F + 1^T Q) - Q), by the augmented matrix exponential."""
    return device_force_reference(dict(taus=TAUS, gamma0=GAMMA0, gammas=GAMMAS, modulus=MOD),
                                  onoff_segments(amplitude, 0.0, t_off), t)


def triangle(t):
    A = SLOPE * PERIOD / 4
    return A * (2 / np.pi) * np.arcsin(np.sin(2 * np.pi * np.asarray(t) / PERIOD))


def device_relaxation_exact(t):
    """Device, linear strain, displacement u(t) = triangle: reaction K u - sum Q with
    tau Q' + Q = gamma K u; states [Q, u, u'] with u'' = 0 on each linear piece."""
    tau, gam = _arrays()
    n = tau.size
    M = np.zeros((n + 2, n + 2))
    M[:n, :n] = -np.eye(n) / tau[:, None]
    M[:n, n] = gam * MOD / tau
    M[n, n + 1] = 1.0
    q = PERIOD / 4
    breaks = np.r_[0.0, np.arange(q, T_END + q, 2 * q)]
    out = np.empty_like(t)
    z = np.zeros(n + 2)
    z[n + 1] = SLOPE
    k = 0
    starts = [(0.0, z.copy())]
    for b in breaks[1:]:  # state at each kink: propagate, flip the slope
        t0, z0 = starts[-1]
        zb = sla.expm(M * (b - t0)) @ z0
        zb[n + 1] = -zb[n + 1]
        starts.append((b, zb))
    for i, ti in enumerate(t):
        k = max(j for j, (b, _) in enumerate(starts) if b <= ti)
        t0, z0 = starts[k]
        zi = sla.expm(M * (ti - t0)) @ z0
        out[i] = MOD * zi[n] - zi[:n].sum()
    return out


def lattice_static(nx, ny, control):
    """Linear-strain lattice (unit link modulus K=MOD), assembled from the documented
    geometry: the mean top-row y displacement under a unit force per top node, or the
    total top-row y reaction for a unit prescribed y displacement of the top row."""
    return static_response(*lattice_geometry(nx, ny), MOD, control)


def scene(net, strain="linear", control="force", energy="quadratic", amplitude=None):
    if control == "force":
        amp = amplitude if amplitude is not None else (0.3 if net == "device" else 0.2)
        load = kn.OnOff(amp, 0.0, T_OFF)
    else:
        load = kn.Triangle(SLOPE, PERIOD)
    network = kn.device() if net == "device" else kn.lattice(4, 4)
    return kn.Scene(network, spec(), load, strain=strain, energy=energy, control=control,
                    t_end=T_END)


def exact_linear(net, control):
    if control == "force":
        shape = device_creep_exact(T_OUT, amplitude=0.3 if net == "device" else 0.2)
        return shape if net == "device" else MOD * shape * lattice_static(4, 4, "force")
    shape = device_relaxation_exact(T_OUT)
    return shape if net == "device" else shape / MOD * lattice_static(4, 4, "displacement")


# -- orders of convergence ------------------------------------------------------------------
CASES = [
    ("device", "linear", "force", "quadratic"),
    ("device", "linear", "displacement", "quadratic"),
    ("lattice", "linear", "force", "quadratic"),
    ("lattice", "linear", "displacement", "quadratic"),
    ("device", "green", "force", "quadratic"),
    ("device", "green", "displacement", "quadratic"),
    ("lattice", "green", "force", "quadratic"),
    ("lattice", "green", "displacement", "quadratic"),
    ("device", "green", "force", "fung"),  # 1-D stretch: core sympy kernels emit DiracDelta
    ("lattice", "stretch", "force", "fung"),
]


@pytest.mark.parametrize("net,strain,control,energy", CASES)
def test_second_order(net, strain, control, energy):
    sc = scene(net, strain, control, energy)
    if strain == "linear":
        ref = exact_linear(net, control)
    else:
        ref = kn.solve(sc, method="ida", rtol=1e-12, t_eval=T_OUT).response
    errs = [rel_err(kn.solve(sc, method="volterra", dt=dt, t_eval=T_OUT).response, ref)
            for dt in DTS]
    p = slope(DTS, errs)
    print(f"{net}/{strain}/{control}/{energy}: errors {np.array(errs)}, order {p:.3f}")
    assert abs(p - 2.0) <= 0.2, (errs, p)
    assert errs[-1] < 1e-4  # the finest step is accurate, not just convergent


def test_linear_lattice_claim_against_ida():
    """The shape-times-static reference is itself checked against IDA (independent)."""
    for control in ("force", "displacement"):
        ida = kn.solve(scene("lattice", control=control), rtol=1e-11, t_eval=T_OUT).response
        assert rel_err(ida, exact_linear("lattice", control)) < 1e-8


def test_geometric_grid_long_creep():
    """Long creep-recovery on a geometric grid: nested refinement converges at order 2
    to the exact solution, with far fewer steps than a uniform grid of the first step."""
    t_end, t_off = 2000.0, 1000.0
    sc = kn.Scene(kn.device(), spec(), kn.OnOff(0.3, 0.0, t_off), t_end=t_end)
    t = np.array([0.0, 1.0, 10.0, 100.0, 999.0, 1000.0, 1001.0, 1010.0, 1100.0, 2000.0])
    ref = device_creep_exact(t, amplitude=0.3, t_off=t_off)
    dt, r = 0.05, 1.05
    dts, errs, steps = [], [], []
    for _ in range(5):
        s = kn.solve(sc, method="volterra", dt=dt, grid="geometric", ratio=r, t_eval=t)
        dts.append(dt)
        errs.append(rel_err(s.response, ref))
        steps.append(s.stats.steps)
        dt, r = refine_geometric(dt, r)
    p = slope(dts, errs)
    print(f"geometric: errors {np.array(errs)}, steps {steps}, order {p:.3f}")
    assert abs(p - 2.0) <= 0.2
    assert steps[-1] < 0.1 * t_end / dts[-1]


# -- agreement with IDA on the paper's 20 x 20 scene ----------------------------------------
@pytest.mark.slow
def test_lattice_20x20_green_creep_recovery_agrees_with_ida():
    sc = kn.Scene(kn.lattice(20, 20), kn.Prony.paper(), kn.OnOff(1.0, 0.0, 40.0),
                  strain="green", t_end=80.0)
    t = np.arange(0.0, 80.0 + 1e-9, 8.0)  # on every grid of the dt sequence
    report = kn.crosscheck(sc, dts=(1.6, 0.8, 0.4), rtol=1e-12, t_eval=t)
    print(report.summary())
    assert report.max_rel_diff < 1e-7
    assert abs(report.observed_order - 2.0) <= 0.2


# -- the box spectrum ------------------------------------------------------------------------
BOX = dict(C=0.5, tau1=0.1, tau2=100.0)


def test_box_spectrum_closed_form():
    box = kn.BoxSpectrum(**BOX)
    # g(0) = 1 and g(inf) = 1/(1 + C ln(tau2/tau1)), independent of scipy's exp1:
    # d/dt [E1(t/tau2) - E1(t/tau1)] = (exp(-t/tau1) - exp(-t/tau2)) / t, integrated
    # numerically from 0.
    from scipy.integrate import quad
    t = np.array([0.0, 1e-3, 0.1, 1.0, 10.0, 100.0, 1e4])
    norm = 1 + BOX["C"] * np.log(BOX["tau2"] / BOX["tau1"])
    integrand = lambda s: (np.exp(-s / BOX["tau1"]) - np.exp(-s / BOX["tau2"])) / s
    diff = [np.log(BOX["tau2"] / BOX["tau1"]) + quad(integrand, 0, ti, limit=200)[0]
            for ti in t]
    np.testing.assert_allclose(box(t), (1 + BOX["C"] * np.array(diff)) / norm, rtol=1e-10)
    assert box(np.array([0.0]))[0] == 1.0


def _box_scene(prony, net):
    network = kn.device() if net == "device" else kn.lattice(3, 3)
    return kn.Scene(network, prony, kn.OnOff(0.2, 0.0, 10.0), strain="linear", t_end=20.0)


@pytest.mark.parametrize("net", ["device", "lattice"])
def test_box_spectrum_volterra_vs_ida_on_fit(net):
    """Volterra on the exact box kernel vs IDA on a 2-per-decade NNLS Prony fit.

    The fit's own error in the response, to first order in dg = g_fit - g (K = 1):
    under a unit force step, g * dJ = 1 for both kernels, so g * d(dJ) = -dg * dJ, whose
    right side is bounded by ||dg|| J(t); convolving back with J gives
    |dJ| <= J(inf)^2 ||dg||.  Creep-recovery is two steps, so relative to max J = J(inf)
    the response differs by at most 2 ||dg||_inf / g(inf) (lattice: the same, since
    its linear response is the device shape times a static factor).  Sharper: the
    difference must be the fit's effect, Volterra(exact kernel) - Volterra(fit),
    leaving IDA vs Volterra on the same kernel at discretisation level.
    """
    box = kn.BoxSpectrum(**BOX)
    fit = kn.fit_prony(box, BOX["tau1"], BOX["tau2"], per_decade=2)
    dense = np.concatenate([[0.0], np.logspace(-4, 3, 2000)])
    fit_err = float(np.max(np.abs(box(dense) - kn.PronyKernel(fit)(dense))))
    sc = _box_scene(fit, net)
    t = np.arange(0.0, 20.0 + 1e-9, 0.5)
    dts = (0.05, 0.025)
    V_exact = richardson(*[kn.solve(sc, method="volterra", dt=d, kernel=box,
                                    t_eval=t).response for d in dts], 2.0)
    V_fit = richardson(*[kn.solve(sc, method="volterra", dt=d, t_eval=t).response
                         for d in dts], 2.0)
    ida = kn.solve(sc, method="ida", rtol=1e-11, t_eval=t).response
    diff = rel_err(ida, V_exact)
    fit_effect = rel_err(V_fit, V_exact)
    same_kernel = rel_err(ida, V_fit)
    bound = 2 * fit_err / box.equilibrium
    print(f"{net}: kernel fit error {fit_err:.2e} ({fit.n_arms} arms), response bound "
          f"{bound:.2e}; IDA(fit) vs Volterra(box) {diff:.2e}; fit effect {fit_effect:.2e}; "
          f"IDA vs Volterra on the fit {same_kernel:.2e}")
    assert 1e-5 < fit_err < 1e-2  # a real, small approximation
    assert diff <= bound
    assert same_kernel < 0.01 * fit_effect
    assert abs(diff - fit_effect) <= 0.05 * fit_effect


def test_box_spectrum_second_order():
    box = kn.BoxSpectrum(**BOX)
    sc = _box_scene(kn.Prony([1.0]), "device")  # the spectrum is unused: kernel= wins
    t = np.arange(0.0, 20.0 + 1e-9, 0.4)
    dts = 0.2 / 2.0 ** np.arange(6)
    runs = [kn.solve(sc, method="volterra", dt=d, kernel=box, t_eval=t).response for d in dts]
    p = observed_order(dts, np.array(runs))
    print(f"box spectrum self-convergence order {p:.3f}")
    assert abs(p - 2.0) <= 0.2


def test_fit_prony_returns_valid_spectrum():
    fit = kn.fit_prony(kn.BoxSpectrum(**BOX), 0.1, 100.0, per_decade=2, modulus=2.0)
    assert isinstance(fit, kn.Prony)
    assert fit.modulus == 2.0 and fit.n_arms <= 7
    assert np.isclose(fit.gamma0 + fit.gammas.sum(), 1.0, atol=1e-12)


# -- Solution, statistics, kernel options -----------------------------------------------
def test_solution_fields_and_stats():
    sc = scene("lattice", "green")
    s = kn.solve(sc, method="volterra", dt=0.4, t_eval=T_OUT)
    ida = kn.solve(sc, rtol=1e-10, t_eval=T_OUT)
    assert s.method == "volterra"
    assert s.displacement.shape == ida.displacement.shape
    assert s.strain.shape == ida.strain.shape == s.stress.shape
    np.testing.assert_array_equal(s.load, ida.load)
    for field in ("displacement", "strain", "stress"):
        a, b = getattr(s, field), getattr(ida, field)
        assert np.max(np.abs(a - b)) < 1e-3 * np.max(np.abs(b))
    st = s.stats
    assert isinstance(st, kn.SolveStats) and st.method == "volterra"
    assert st.steps == 20 + 20  # per piece 20 panels; its start (the jump) is a restart
    from kelvinnet.assembly import Assembly
    assert st.unknowns == Assembly(sc).n_free  # the history integral leaves only x
    assert st.extra["newton_iterations"] >= st.steps + 1  # a solve per node, jumps too
    assert st.restarts == 1 and st.factorizations > 0
    assert st.extra["dt"] == 0.4 and st.extra["grid"] == "uniform"


def test_scaled_kernel_is_normalised():
    sc = scene("device")
    base = kn.solve(sc, method="volterra", dt=0.2, t_eval=T_OUT).response
    G = lambda t: MOD * kn.PronyKernel(spec())(t)
    scaled = kn.solve(sc, method="volterra", dt=0.2, t_eval=T_OUT, kernel=G).response
    np.testing.assert_allclose(scaled, base, rtol=1e-13, atol=0)


def test_off_grid_outputs_are_interpolated():
    sc = scene("device")
    t = np.array([0.0, 0.13, 7.99, 8.0, 8.07, 15.9])
    s = kn.solve(sc, method="volterra", dt=0.01, t_eval=t)
    assert rel_err(s.response, device_creep_exact(t, 0.3)) < 1e-5
    assert s.load[2] == 0.3 and s.load[3] == 0.0  # right limit at the breakpoint


# -- failures and bad input -----------------------------------------------------------------
def test_newton_failure_names_time_and_residual():
    # sigma_e = K tanh(e) saturates at K: a force above it has no equilibrium.
    sat = kn.Energy(K * sp.log(sp.cosh(E)), name="saturating")
    sc = kn.Scene(kn.device(), spec(), kn.OnOff(2.0 * MOD, 2.0, 4.0), energy=sat, t_end=6.0)
    with pytest.raises(kn.SolverError, match=r"t=2\b.*residual norm") as info:
        kn.solve(sc, method="volterra", dt=0.5)
    assert info.value.t == 2.0
    assert info.value.reason in (kn.FailureReason.NEWTON, kn.FailureReason.SINGULAR)


def test_newton_iteration_limit_names_time_and_residual():
    sc = scene("lattice", "green")
    with pytest.raises(kn.SolverError, match=r"t=0\b.*did not converge in 1 iter.*residual norm"):
        kn.solve(sc, method="volterra", dt=0.4, max_newton=1)


def _not_array_kernel(t):
    import math
    return math.exp(-t)


@pytest.mark.parametrize("options,name", [
    (dict(dt=0.0), "dt"), (dict(dt=-0.1), "dt"), (dict(dt=np.nan), "dt"),
    (dict(dt=T_END * 1.01), "dt"), (dict(), "dt"), (dict(dt="0.1"), "dt"),
    (dict(dt=0.1, kernel=3.0), "kernel"),
    (dict(dt=0.1, kernel=scipy.special.exp1), "kernel"),  # infinite at 0
    (dict(dt=0.1, kernel=_not_array_kernel), "kernel"),
    (dict(dt=0.1, kernel=lambda t: 1.0), "kernel"),
    (dict(dt=0.1, kernel=lambda t: np.where(t > 5, np.nan, 1.0)), "kernel"),
    (dict(dt=0.1, kernel=lambda t: -np.ones_like(t)), "kernel"),
    (dict(dt=0.1, grid="log"), "grid"),
    (dict(dt=0.1, ratio=1.1), "ratio"),
    (dict(dt=0.1, grid="geometric", ratio=0.9), "ratio"),
    (dict(dt=0.1, max_newton=0), "max_newton"),
    (dict(dt=0.1, newton_tol=-1.0), "newton_tol"),
    (dict(dt=0.1, atol=1e-9), "atol"),
])
def test_bad_input_names_parameter(options, name):
    with pytest.raises(ValueError, match=name):
        kn.solve(scene("device"), method="volterra", **options)


def test_bad_kernel_constructors():
    with pytest.raises(ValueError, match="tau2"):
        kn.BoxSpectrum(C=1.0, tau1=10.0, tau2=1.0)
    with pytest.raises(ValueError, match="C"):
        kn.BoxSpectrum(C=-1.0, tau1=1.0, tau2=10.0)
    with pytest.raises(ValueError, match="per_decade"):
        kn.fit_prony(kn.BoxSpectrum(**BOX), 0.1, 100.0, per_decade=0)
    with pytest.raises(ValueError, match="t_max"):
        kn.fit_prony(kn.BoxSpectrum(**BOX), 100.0, 0.1)


# -- the cross-check helper and its command line ----------------------------------------
def test_crosscheck_small_scene():
    r = kn.crosscheck(scene("device", "green"), dts=(0.4, 0.2, 0.1), rtol=1e-12)
    assert abs(r.observed_order - 2.0) <= 0.2
    assert r.max_rel_diff < 0.05 * r.finest_rel_diff  # extrapolation gains accuracy
    assert r.max_rel_diff < 1e-6
    with pytest.raises(ValueError, match="dts"):
        kn.crosscheck(scene("device"), dts=(0.1, 0.2))


def test_crosscheck_cli(capsys):
    status = crosscheck_main(["--net", "device", "--strain", "green", "--t-end", "8",
                              "--t-off", "4", "--amplitude", "0.3", "--dts", "0.4,0.2"])
    out = capsys.readouterr().out
    assert status == 0 and "Richardson Volterra vs IDA" in out
    assert crosscheck_main(["--dts", "0.1,abc"]) == 2
    assert "dts" in capsys.readouterr().err


def test_crosscheck_cli_bad_input_subprocess():
    src = Path(kn.__file__).resolve().parents[1]
    # what the console script kelvinnet-crosscheck runs, in a fresh process
    code = "import sys; from kelvinnet.analysis.crosscheck import main; sys.exit(main())"
    proc = subprocess.run([sys.executable, "-c", code, "--t-end", "-1"],
                          capture_output=True, text=True, env={"PYTHONPATH": str(src)})
    assert proc.returncode == 2
    assert "t_end" in proc.stderr and "Traceback" not in proc.stderr
