"""kn.solve on dynamic scenes carries IDA on across continuous load boundaries (the
embedded driver): against exact references, against the restarting solve, and where
it must still restart.

References: the matrix exponential of the device with mass or damping under a load
affine on each sample interval (``test_stepper_dynamic._exact_frames``), and of a 3 x 3
lattice with a mass on every node (``test_inertia.lattice_system``), both assembled
from the documented model with numpy/scipy, none from the package.  The restarting
solve is the same path with ``JOIN_CONTINUOUS`` off (a restart at every sample, as on
the scikit-sundae paths).
"""

import numpy as np
import pytest

import kelvinnet as kn
from kelvinnet.solvers import ida
from references import lti_affine_frames, rel_err
from test_inertia import _pchip_device_reference, device_system, lattice_system
from test_stepper_dynamic import DEVICES, _device_system, _spec

DT = 1.0 / 60.0


def _samples(n):
    tk = np.arange(n + 1) * DT
    return tk, 0.5 * (1.0 - np.cos(np.pi * tk)) + 0.2 * np.sin(7.0 * tk)


def _solve(scene, rtol, t_eval, join=True, linsolver="auto"):
    old = ida.JOIN_CONTINUOUS
    ida.JOIN_CONTINUOUS = join
    try:
        return kn.solve(scene, rtol=rtol, t_eval=t_eval, linsolver=linsolver)
    finally:
        ida.JOIN_CONTINUOUS = old


def _device_error(sol, z, m):
    err = rel_err(sol.response, z[:, 0])
    if m:
        err = max(err, rel_err(sol.velocity[:, 1, 0], z[:, 1]))
    return err


@pytest.mark.parametrize("case", DEVICES)
def test_device_under_a_linear_table_joins_and_matches_the_matrix_exponential(case):
    """240 linear samples of 1/60 s: no restart (the table starts from 0), every sample
    joined (but where a piece would take many steps); the response and velocity at the samples against the matrix exponential,
    falling with rtol, within the bound the restarting solve meets (the global error of
    a ringing device: about 15-120 rtol measured for the joined solve, 11-200 restarting),
    and in fewer steps than the restarting solve at rtol 1e-5 and 1e-6 (the heavily
    damped device, whose velocity relaxes within a sample, takes about as many at
    tighter tolerances)."""
    m, c = DEVICES[case]
    tk, fk = _samples(240)
    z = lti_affine_frames(*_device_system(m, c), list(zip(fk[:-1], fk[1:])), DT)
    scene = kn.Scene(kn.device(), _spec(), kn.Table(tk, fk), t_end=tk[-1], mass=m,
                     damping=c)
    errors = []
    for rtol in (1e-5, 1e-6, 1e-7, 1e-8):
        sol = _solve(scene, rtol, tk[1:])
        assert sol.stats.method == "ida/embedded"
        joined = sol.stats.extra["joined"]
        assert joined + sol.stats.restarts == 239 and "join_unavailable" not in sol.stats.extra
        # from rtol 1e-7 the heavily damped device's pieces take some 15-25 steps, and
        # those beyond JOIN_MAX_STEPS restart
        assert joined == 239 or (case == "overdamped" and rtol < 1e-6), (rtol, joined)
        err = _device_error(sol, z, m)
        assert err < 300 * rtol, (rtol, err)
        if rtol >= 1e-6:
            restarting = _solve(scene, rtol, tk[1:], join=False)
            assert restarting.stats.restarts == 239 and restarting.stats.extra["joined"] == 0
            assert sol.stats.steps < restarting.stats.steps, (rtol, sol.stats.steps,
                                                              restarting.stats.steps)
            # the two agree to the tolerance: each within its own error of the reference
            gap = rel_err(sol.response, restarting.response)
            assert gap <= err + _device_error(restarting, z, m), (rtol, gap)
        errors.append(err)
    assert errors[0] > 30 * errors[-1], errors


def test_lightly_damped_device_joined_is_more_accurate_in_fewer_steps():
    """The ringing device, where the restart's order-one start costs most: the joined
    solve takes at most three quarters of the restarting solve's steps at every rtol of
    the series and is at least as accurate (measured: 247 against 1268 steps at 1e-5,
    2401 against 3571 at 1e-8; errors 2-5 times smaller)."""
    m, c = DEVICES["underdamped"]
    tk, fk = _samples(240)
    z = lti_affine_frames(*_device_system(m, c), list(zip(fk[:-1], fk[1:])), DT)
    scene = kn.Scene(kn.device(), _spec(), kn.Table(tk, fk), t_end=tk[-1], mass=m,
                     damping=c)
    for rtol in (1e-5, 1e-6, 1e-7, 1e-8):
        joined, restarting = _solve(scene, rtol, tk[1:]), _solve(scene, rtol, tk[1:], False)
        assert joined.stats.steps < 0.75 * restarting.stats.steps, rtol
        assert _device_error(joined, z, m) <= _device_error(restarting, z, m), rtol


def test_lattice_with_mass_on_every_node_under_a_linear_table():
    """3 x 3 lattice, a mass (and some damping) on every node, 120 linear samples: joined
    everywhere, against the matrix exponential of the lattice, falling with rtol, and
    in fewer steps than the restarting solve."""
    nx, ny = 3, 3
    rng = np.random.default_rng(3)
    mass = rng.uniform(0.2, 1.0, nx * ny)
    damping = rng.uniform(0.0, 0.4, nx * ny)
    tk, fk = _samples(120)
    fk = 0.8 * fk
    A, B, out, d = lattice_system(nx, ny, mass, damping)
    assert d == 0.0  # nothing algebraic: the response is the state's
    states = lti_affine_frames(A, B, list(zip(fk[:-1], fk[1:])), DT)
    ref = states @ out
    scene = kn.Scene(kn.lattice(nx, ny), _spec(), kn.Table(tk, fk), t_end=tk[-1],
                     mass=mass, damping=damping)
    errors = []
    for rtol in (1e-6, 1e-8):
        sol = _solve(scene, rtol, tk[1:])
        restarting = _solve(scene, rtol, tk[1:], join=False)
        assert sol.stats.extra["joined"] == 119 and sol.stats.restarts == 0
        err = rel_err(sol.response, ref)
        assert err < 300 * rtol, (rtol, err)
        assert sol.stats.steps < restarting.stats.steps, rtol
        errors.append(err)
    assert errors[0] > 10 * errors[1], errors


def test_a_table_with_jumps_restarts_at_the_jumps_only():
    """A staircase (``kind="previous"``) with repeated values: a restart where the value
    changes, a join where it repeats (but after a piece of many steps, as right after a
    jump can be); against the matrix exponential (a constant on each interval)."""
    m, c = DEVICES["underdamped"]
    fk = np.array([0.0, 0.4, 0.4, 0.4, 1.0, 1.0, -0.3, -0.3, -0.3, -0.3, 0.2, 0.2])
    dt = 0.05  # short pieces: a few steps each (JOIN_MAX_STEPS)
    tk = np.arange(fk.size) * dt
    frames = [(f, f) for f in fk[:-1]] + [(fk[-1], fk[-1])] * 4
    z = lti_affine_frames(*_device_system(m, c), frames, dt)
    t_end = tk[-1] + 4 * dt
    scene = kn.Scene(kn.device(), _spec(), kn.Table(tk, fk, kind="previous"), t_end=t_end,
                     mass=m, damping=c)
    t_out = dt * np.arange(1, len(frames) + 1)
    t_out[-1] = t_end
    jumps = int(np.count_nonzero(np.diff(fk)))
    boundaries = fk.size - 1  # the held last value starts at tk[-1]
    for rtol in (1e-5, 1e-6):
        sol = _solve(scene, rtol, t_out)
        joined = sol.stats.extra["joined"]
        # never across a jump; a piece right after one may take too many steps to join
        assert joined + sol.stats.restarts == boundaries and 0 < joined <= boundaries - jumps
        assert joined >= boundaries - jumps - 2, (rtol, joined)
        assert _device_error(sol, z, m) < 100 * rtol, rtol
        restarting = _solve(scene, rtol, t_out, join=False)
        assert restarting.stats.restarts == boundaries


def test_a_linear_table_starting_with_a_jump_restarts_there():
    """``f_0 != 0`` at ``t_0 > 0``: a jump from 0 there (a restart), then every sample
    joined; the state after the jump against the matrix exponential of the two parts."""
    m, c = DEVICES["underdamped"]
    t0 = 0.25
    tk = t0 + np.arange(61) * DT
    fk = 0.3 + 0.2 * np.sin(5.0 * (tk - t0))
    scene = kn.Scene(kn.device(), _spec(), kn.Table(tk, fk), t_end=tk[-1], mass=m,
                     damping=c)
    # at rest under zero load until t0, then from rest there
    z = lti_affine_frames(*_device_system(m, c), list(zip(fk[:-1], fk[1:])), DT)
    sol = _solve(scene, 1e-6, tk[1:])
    assert sol.stats.restarts == 1 and sol.stats.extra["joined"] == 59
    assert _device_error(sol, z, m) < 100 * 1e-6


def test_a_scene_with_an_algebraic_dof_restarts_and_says_why():
    """Mass on all but one free node: that node's displacements are algebraic and in the
    error test, so the scene restarts at every sample (the docstring of
    ``join_unavailable`` says why) and ``stats.extra`` says so."""
    nx, ny = 3, 3
    mass = np.full(nx * ny, 0.5)
    mass[4] = 0.0
    tk, fk = _samples(30)
    scene = kn.Scene(kn.lattice(nx, ny), _spec(), kn.Table(tk, fk), t_end=tk[-1], mass=mass)
    sol = kn.solve(scene, rtol=1e-6, t_eval=tk[1:])
    assert sol.stats.extra["joined"] == 0 and sol.stats.restarts == 29
    assert "without mass or damping" in sol.stats.extra["join_unavailable"]


def test_the_scikit_paths_restart_and_the_overdamped_scene_is_unchanged():
    m, c = DEVICES["underdamped"]
    tk, fk = _samples(30)
    scene = kn.Scene(kn.device(), _spec(), kn.Table(tk, fk), t_end=tk[-1], mass=m, damping=c)
    sol = kn.solve(scene, rtol=1e-6, t_eval=tk[1:], linsolver="sparse")
    assert sol.stats.restarts == 29 and "joined" not in sol.stats.extra
    still = kn.Scene(kn.device(), _spec(), kn.Table(tk, fk), t_end=tk[-1])
    plain = kn.solve(still, rtol=1e-6, t_eval=tk[1:])
    assert plain.stats.method == "ida/embedded"
    assert plain.stats.restarts == 29 and "joined" not in plain.stats.extra


def test_joins_compares_the_two_values_to_round_off():
    from kelvinnet.solvers.inertia import JOIN_TOLERANCE, joins

    tk = np.arange(4) / 60.0
    p = kn.Table(tk, np.sin(tk)).pieces(1.0)  # a smooth history, finely sampled
    assert joins(p[0], p[1], 1.0) and joins(p[1], p[2], 1.0)
    assert not joins(p[2], p[3], 1.0)  # the hold after the last sample: its whole slope
    corner = kn.Table([0.0, 0.3, 0.7], [0.0, 0.1, 0.25]).pieces(1.0)
    assert not joins(corner[0], corner[1], 0.25)  # a kink of 7 % of the peak (JOIN_KINK)
    jump = kn.OnOff(1.0, 0.0, 0.5).pieces(1.0)
    assert not joins(jump[0], jump[1], 1.0)
    tiny = kn.Table([0.0, 0.5], [0.0, 1.0], kind="previous").pieces(1.0)
    assert not joins(tiny[0], tiny[1], 1.0)
    assert JOIN_TOLERANCE < 1e-13


def test_load_groups_with_mass_on_every_node_join_where_every_group_is_smooth(monkeypatch):
    """``test_combined``'s two materials and three load groups, with a mass or a damping
    on every free node and the tabulated prescribed displacement sampled finely (every
    0.1 s): its samples join (each group's affine coefficients moved to the clock of the
    last restart), the prescribed step at 2.5 and the force's switch-off at 3 restart;
    every field against that module's matrix exponential, as accurate as the restarting
    solve, in fewer steps."""
    import test_combined as tc

    tk = np.arange(61) / 10.0  # 2.5 and 3 among them, exactly
    fk = 0.02 * np.sin(1.3 * tk) ** 2
    slopes = np.diff(fk) / np.diff(tk)
    monkeypatch.setattr(tc, "HISTORIES", [tc.HISTORIES[0],
                                          [(float(a), float(b), float(s)) for a, b, s
                                           in zip(tk[:-1], fk[:-1], slopes)],
                                          tc.HISTORIES[2]])
    groups = tc.groups()
    groups[1] = kn.LoadGroup([7, 11], kn.Table(tk, fk), direction=(1.0, 0.0),
                             control="displacement")
    mass = np.where((tc.MASS > 0) | (tc.DAMPING > 0), tc.MASS, 0.5)
    net = kn.lattice(tc.NX, tc.NY)
    scene = kn.Scene(net, tc.materials(net), groups, t_end=tc.T_END, mass=mass,
                     damping=tc.DAMPING)
    t = np.linspace(0.0, tc.T_END, 61)
    ref = tc.reference(t, mass, tc.DAMPING)
    sol = _solve(scene, 1e-8, t, linsolver="embedded")
    restarting = _solve(scene, 1e-8, t, join=False, linsolver="embedded")
    # 59 samples inside (0, 6): 2.5 and 3 jump; the others join unless a piece would
    # take more than JOIN_MAX_STEPS steps (after the jumps the velocities ring)
    joined, restarts = sol.stats.extra["joined"], sol.stats.restarts
    assert joined + restarts == 59 and restarts >= 2 and joined >= 40, (joined, restarts)
    assert restarting.stats.restarts == 59
    assert sol.stats.steps < restarting.stats.steps
    tc.check_fields(sol, ref, 1e-5)
    disp = lambda s: tc._rel(s.displacement.reshape(t.size, -1), ref[0])  # noqa: E731
    assert disp(sol) <= 2 * disp(restarting), (disp(sol), disp(restarting))


@pytest.mark.parametrize("case", DEVICES)
def test_pchip_table_joins_and_beats_the_restarting_solve(case):
    """120 pchip pieces of 1/60 s (a continuous rate: no kink): every sample joined,
    against the matrix exponential of the device with the cubic load, falling with
    rtol, in fewer steps than the restarting solve and at least as accurate (measured:
    2-8 rtol at 1e-6 against 31-112 restarting)."""
    m, c = DEVICES[case]
    tk = np.arange(121) / 60.0
    fk = 0.5 * (1.0 - np.cos(np.pi * tk))
    A, B, out = device_system(m, c)
    ref, states = _pchip_device_reference(A, B, out, tk, fk)
    scene = kn.Scene(kn.device(), _spec(), kn.Table(tk, fk, kind="pchip"), t_end=tk[-1],
                     mass=m, damping=c)

    def error(sol):
        err = rel_err(sol.response, ref)
        return max(err, rel_err(sol.velocity[:, 1, 0], states[:, 1])) if m else err

    errors = []
    for rtol in (1e-6, 1e-8):
        sol, restarting = _solve(scene, rtol, tk[1:]), _solve(scene, rtol, tk[1:], False)
        assert sol.stats.extra["joined"] == 119 and sol.stats.restarts == 0
        assert sol.stats.steps < restarting.stats.steps, rtol
        assert error(sol) <= error(restarting), rtol
        assert error(sol) < 100 * rtol, (rtol, error(sol))
        errors.append(error(sol))
    errors.append(error(_solve(scene, 1e-9, tk[1:])))
    assert errors[0] > errors[1] > errors[2] and errors[0] > 30 * errors[2], errors
