"""The embedded driver on scenes with mass and damping: its callbacks' Newton-matrix
inverse against the CSC Jacobian assembled independently, tolerance series against the
matrix exponential of an independently assembled system (test_inertia.py's
references), and the steps of the method each of its linear solves is (IDA's modified
Newton on the whole sparse Jacobian; GMRES preconditioned by the Python elimination)."""

import numpy as np
import pytest

import kelvinnet as kn
from kelvinnet.assembly import Assembly
from kelvinnet.solvers.schur import SchurPreconditioner
from kelvinnet.solvers.sundials import binding as sundials
from kelvinnet.solvers.sundials import callbacks, embedded

from references import lti_piecewise_constant, onoff_segments, rel_err
from test_embedded import assert_inverts_the_newton_matrix
from test_inertia import DEVICES, _spec, device_system, lattice_system


def _massed_lattice(strain, control):
    """A 5 x 4 lattice with massed nodes, massless damped ones and massless undamped
    ones (every kind of row), under force or prescribed displacement."""
    net = kn.lattice(5, 4)
    rng = np.random.default_rng(11)
    mass = rng.uniform(0.2, 1.0, net.n_nodes)
    mass[[6, 8, 12]] = 0.0
    damping = rng.uniform(0.05, 0.5, net.n_nodes)
    damping[8] = 0.0  # 6 and 12: massless and damped; 8: algebraic
    amp = 0.02 if control == "force" else 0.01
    return kn.Scene(net, kn.Prony.paper(), kn.OnOff(amp, 0.0, 4.0), strain=strain,
                    control=control, t_end=8.0, mass=mass, damping=damping), amp


@pytest.mark.parametrize("nonaffine", ["lagged", "gmres"])
@pytest.mark.parametrize("strain", ["linear", "green"])
@pytest.mark.parametrize("control", ["force", "displacement"])
def test_setup_and_solve_callbacks_invert_the_newton_matrix_with_mass(strain, control,
                                                                      nonaffine):
    """After the setup callback at ``(y, cj)`` the solve callback applies the inverse of
    the CSC Newton matrix ``dR/dy + cj dR/dy'`` (mass, damping and kinematic rows
    included), at ``cj`` from 0.01 to 400: ``v`` and ``Q`` eliminated into the
    displacement system in the callbacks, against the sparse Jacobian of the Python
    assembly."""
    scene, amp = _massed_lattice(strain, control)
    asm = Assembly(scene)
    inr = asm.inertia
    assert inr.n_v > 0 and inr.damped.size > 0 and inr.algebraic.size > 0
    rng = np.random.default_rng(8)
    lib = sundials.load()
    with embedded.EmbeddedIDA(asm, SchurPreconditioner(asm), 1e-8,
                              np.full(asm.n_y, 1e-10), nonaffine=nonaffine) as ida:
        assert ida.linear_solver == nonaffine
        assert_inverts_the_newton_matrix(ida, asm, lib, amp, rng)


def test_residual_callback_is_the_assemblys_residual_with_mass():
    """The compiled residual (links, load, mass, damping and kinematic rows) against the
    numpy reference residual of the assembly at a random state and rate."""
    import ctypes as C

    scene, amp = _massed_lattice("green", "force")
    asm = Assembly(scene)
    rng = np.random.default_rng(3)
    lib = sundials.load()
    with embedded.EmbeddedIDA(asm, SchurPreconditioner(asm), 1e-8,
                              np.full(asm.n_y, 1e-10)) as ida:
        residual = ida._callbacks[0]
        rr = lib.nvec.N_VNew_Serial(asm.n_y, ida.ctx)
        try:
            y = 0.01 * rng.standard_normal(asm.n_y)
            yp = rng.standard_normal(asm.n_y)
            ida.y[:], ida.ydot[:] = y, yp
            ida.floats[callbacks._C0], ida.floats[callbacks._C1] = amp, 0.0
            assert residual.ctypes(0.0, ida.yy, ida.yp, rr, C.c_void_p(ida.P.ctypes.data)) == 0
            got = ida._view(rr).copy()
        finally:
            lib.core.N_VDestroy(rr)
    ref = np.empty(asm.n_y)
    asm.residual_numpy(y, yp, amp, ref)
    assert np.max(np.abs(got - ref)) <= 1e-13 * np.max(np.abs(ref))
    assert np.max(np.abs(got[asm.inertia.v_rows])) > 0  # the kinematic rows are there


@pytest.mark.parametrize("case", DEVICES)
def test_device_with_mass_converges_to_the_matrix_exponential(case):
    """Underdamped, overdamped and massless damped devices on the embedded driver: the
    error against the matrix exponential falls with rtol and is small at the tightest
    (the velocity too, where there is one)."""
    m, c = DEVICES[case]
    scene = kn.Scene(kn.device(), _spec(), kn.OnOff(1.5, 0.0, 6.0), t_end=12.0, mass=m,
                     damping=c)
    t = np.linspace(0, 12.0, 241)
    A, B, out = device_system(m, c)
    segs = onoff_segments(1.5, 0.0, 6.0)
    ref = lti_piecewise_constant(A, B, out, 0.0, segs, t)
    v_ref = lti_piecewise_constant(A, B, np.eye(A.shape[0])[1], 0.0, segs, t) if m else None
    errs, v_errs = [], []
    for rtol in (1e-5, 1e-7, 1e-9, 1e-11):
        sol = kn.solve(scene, rtol=rtol, t_eval=t, linsolver="embedded")
        assert sol.stats.method == "ida/embedded"
        assert sol.stats.extra["embedded_linear_solver"] == "lagged"
        errs.append(rel_err(sol.response, ref))
        if m:
            v_errs.append(rel_err(sol.velocity[:, 1, 0], v_ref))
            assert np.all(sol.velocity[:, 0, 0] == 0.0)
        else:
            assert sol.velocity is None
    print(case, errs, v_errs)
    for e in (errs, v_errs) if m else (errs,):
        assert all(b < a / 5 for a, b in zip(e, e[1:])), e
        assert e[0] < 1e-3 and e[-1] < 1e-8, e


@pytest.mark.parametrize("massless", [False, True])
def test_lattice_with_nodal_masses_converges_to_the_matrix_exponential(massless):
    nx, ny = 3, 3
    rng = np.random.default_rng(7)
    mass = rng.uniform(0.2, 1.0, nx * ny)
    if massless:
        mass[4] = 0.0
    damping = np.where(mass > 0, rng.uniform(0.0, 0.4, nx * ny), 0.0)
    scene = kn.Scene(kn.lattice(nx, ny), _spec(), kn.OnOff(0.8, 0.0, 4.0), t_end=8.0,
                     mass=mass, damping=damping)
    t = np.linspace(0, 8.0, 161)
    A, B, out, d = lattice_system(nx, ny, mass, damping)
    ref = lti_piecewise_constant(A, B, out, d, onoff_segments(0.8, 0.0, 4.0), t)
    errs = []
    for rtol in (1e-6, 1e-8, 1e-10, 1e-11):
        sol = kn.solve(scene, rtol=rtol, t_eval=t, linsolver="embedded")
        assert sol.stats.method == "ida/embedded"
        errs.append(rel_err(sol.response, ref))
        assert np.isnan(sol.velocity[0, 4]).all() == massless
    print(errs)
    assert all(b < a for a, b in zip(errs, errs[1:])), errs
    assert errs[0] < 1e-4 and errs[-1] < 1e-8, errs


def _step_scene():
    net = kn.lattice(12, 12)
    mass = np.full(net.n_nodes, 0.5)
    mass[::7] = 0.0  # some algebraic rows
    return kn.Scene(net, kn.Prony.paper(), kn.OnOff(0.02, 0.0, 20.0), t_end=40.0,
                    mass=mass, damping=0.05)


def test_lagged_solve_with_mass_takes_the_sparse_paths_steps():
    """The default linear solve with mass is IDA's modified Newton on the exact
    elimination at the last setup: the method of "sparse" (the whole CSC Jacobian,
    SuperLU), so the same steps up to round-off flipping IDA's decisions, and the same
    response to the tolerance."""
    scene = _step_scene()
    t = np.linspace(0.0, 40.0, 161)
    a = kn.solve(scene, rtol=1e-8, t_eval=t, linsolver="embedded")
    b = kn.solve(scene, rtol=1e-8, t_eval=t, linsolver="sparse")
    assert a.stats.extra["embedded_linear_solver"] == "lagged"
    print("steps", a.stats.steps, b.stats.steps)
    assert abs(a.stats.steps - b.stats.steps) <= 0.02 * b.stats.steps
    assert rel_err(a.response, b.response) < 1e-6
    assert rel_err(a.velocity[:, ~np.isnan(a.velocity[0, :, 0]), :],
                   b.velocity[:, ~np.isnan(b.velocity[0, :, 0]), :]) < 1e-5


def test_gmres_with_mass_takes_the_schur_paths_steps(monkeypatch):
    """GMRES preconditioned by the compiled elimination is the "schur" path's method
    (there by the Python elimination): the same steps up to round-off, and the same
    response; and the lagged solve's steps are close to both."""
    scene = _step_scene()
    t = np.linspace(0.0, 40.0, 161)
    monkeypatch.setattr(embedded, "NONAFFINE_SOLVER", "gmres")
    a = kn.solve(scene, rtol=1e-8, t_eval=t, linsolver="embedded")
    monkeypatch.undo()
    b = kn.solve(scene, rtol=1e-8, t_eval=t, linsolver="schur")
    assert a.stats.extra["embedded_linear_solver"] == "gmres"
    print("steps", a.stats.steps, b.stats.steps)
    assert abs(a.stats.steps - b.stats.steps) <= 0.02 * b.stats.steps
    assert rel_err(a.response, b.response) < 1e-6


def test_auto_runs_mass_on_the_embedded_driver_and_says_how():
    scene = kn.Scene(kn.device(), kn.Prony.paper(), kn.Step(1.0), t_end=10.0, mass=1.0)
    sol = kn.solve(scene, rtol=1e-6)
    assert sol.stats.method == "ida/embedded"
    assert "embedded_unavailable" not in sol.stats.extra
    assert sol.stats.extra["embedded_linear_solver"] == "lagged"
    # no internal variables: still refused, and "auto" says so
    spec = kn.Prony([1.0], gamma0=1.0, gammas=[0.0], modulus=4.0)
    elastic = kn.Scene(kn.device(), spec, kn.Step(1.0), t_end=5.0, mass=1.0)
    sol = kn.solve(elastic, rtol=1e-6)
    assert sol.stats.method != "ida/embedded"
    assert "no internal variables" in sol.stats.extra["embedded_unavailable"]
    with pytest.raises(ValueError, match="embedded.*no internal variables"):
        kn.solve(elastic, linsolver="embedded")
