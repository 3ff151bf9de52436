"""kn.Stepper on scenes with mass or damping (DESIGN.md 9.3, 9.6).

References: the exact solution of the linear system ``[x, v, Q]`` (``[x, Q]`` for a
massless damped node) by the matrix exponential, assembled here from the documented
model with the load affine on each frame (the device, and one mass on a spring and a
dashpot without internal variables); for load groups with mass the matrix-exponential
reference of ``test_combined.py``; on Green lattices, one ``kn.solve`` of the same
piecewise load at a tight tolerance.  None comes from the package's assembly.

The bound is the stepper's semantics, that of ``kn.solve``: within ten times the error
of one solve of the same load at the same rtol (or of rtol), against the same
reference, and falling with rtol.  Not ten times rtol itself: IDA controls the local
error, and a ringing mass carries its global error over its periods (``kn.solve``'s
own error reaches 20-50 rtol on the displacement of the lightly damped cases here, more
on a small velocity).
"""

import numpy as np
import pytest

import kelvinnet as kn
from references import lti_affine_frames, rel_err
from test_stepper import DT, FAST, _Frames, _mixed_frames, _smooth_frames

TAUS, GAMMA0, GAMMAS, MODULUS = np.array([0.7, 4.0]), 0.4, np.array([0.35, 0.25]), 2.0
# Underdamped (c^2 < 4 m k0, k0 = gamma0 K~ the long-time stiffness), overdamped
# (c^2 > 4 m K~), and massless with damping (a first-order row, no velocity).
DEVICES = {"underdamped": (1.0, 0.3), "overdamped": (0.05, 3.0), "massless-damped": (0.0, 0.8)}


def _spec():
    return kn.Prony(TAUS, gamma0=GAMMA0, gammas=GAMMAS, modulus=MODULUS)


def _device_system(m, c, taus=TAUS, gammas=GAMMAS, k=MODULUS):
    """``z' = A z + B F`` for the device (L = 1, linear strain, quadratic energy):
    ``m x'' + c x' + k x - sum Q = F``, ``tau_n Q_n' = gamma_n k x - Q_n``; ``z`` is
    ``[x, v, Q]`` with mass, ``[x, Q]`` without."""
    taus, gammas = np.asarray(taus, float), np.asarray(gammas, float)
    N, off = taus.size, (2 if m else 1)
    A = np.zeros((off + N, off + N))
    B = np.zeros(off + N)
    if m:
        A[0, 1] = 1.0
        A[1, 0], A[1, 1], A[1, 2:] = -k / m, -c / m, 1.0 / m
        B[1] = 1.0 / m
    else:
        A[0, 0], A[0, 1:] = -k / c, 1.0 / c
        B[0] = 1.0 / c
    A[off:, 0] = gammas * k / taus
    A[off:, off:] = -np.diag(1.0 / taus)
    return A, B


def _step_device(scene, frames, dt, rtol, linsolver="auto"):
    with kn.Stepper(scene, rtol=rtol, linsolver=linsolver) as st:
        states = [st.advance(dt, load=f) for f in frames]
        info = (st.path, st.restarts)
    x = np.array([s.response for s in states])
    v = None if states[0].velocity is None else np.array([s.velocity[1, 0] for s in states])
    return x, v, states, info


@pytest.mark.parametrize("linsolver", ["embedded", "sparse"])
@pytest.mark.parametrize("case", DEVICES)
def test_device_with_mass_against_the_exact_solution_over_a_tolerance_series(case, linsolver):
    """40 frames of 0.25 s: jumps to constants, ramps that join, constants that join,
    jumps to ramps.  The displacement and the velocity at every frame's end against
    the matrix exponential: as accurate as one solve of the same load at the same rtol
    (also against the matrix exponential), and falling with rtol.  IDA controls the
    local error; the ringing device carries its global error over a few periods, and
    solve's own error reaches about 20 rtol there (10 on the other two)."""
    m, c = DEVICES[case]
    dt = 0.25
    frames = _mixed_frames(40, np.random.default_rng(1))
    z = lti_affine_frames(*_device_system(m, c), frames, dt)
    scene = kn.Scene(kn.device(), _spec(), kn.Step(1.0), mass=m, damping=c)
    same = kn.Scene(kn.device(), _spec(), _Frames(dt, frames), t_end=40 * dt, mass=m,
                    damping=c)
    t_left = np.arange(1, 41) * dt * (1 - 1e-13)  # x and v are continuous: either limit
    errors = []
    for rtol in (1e-5, 1e-6, 1e-7, 1e-8):
        x, v, states, (path, restarts) = _step_device(scene, frames, dt, rtol, linsolver)
        assert path == linsolver and restarts == 20  # kinds 0 and 3 jump; 1 and 2 join
        sol = kn.solve(same, rtol=rtol, t_eval=t_left, linsolver=linsolver)
        err, err_solve = rel_err(x, z[:, 0]), rel_err(sol.response, z[:, 0])
        if m:
            err = max(err, rel_err(v, z[:, 1]))
            err_solve = max(err_solve, rel_err(sol.velocity[:, 1, 0], z[:, 1]))
            assert states[-1].velocity[0, 0] == 0.0  # the clamped node
        else:
            assert v is None and sol.velocity is None  # no velocity unknown
        assert err <= 10 * max(err_solve, rtol) and err_solve <= 30 * rtol, (rtol, err,
                                                                             err_solve)
        errors.append(err)
    assert errors[0] > 30 * errors[-1], errors


@pytest.mark.parametrize("m, c", [(0.5, 0.2), (0.0, 0.4)])
@pytest.mark.parametrize("load", ["step", "ramp"])
def test_a_mass_on_a_spring_and_a_dashpot_against_the_closed_form(load, m, c):
    """No internal variables (an elastic link): IDA on ``[x, v]`` (on ``x`` alone for a
    dashpot without mass), not the static path of the overdamped elastic scene.
    ``m x'' + c x' + k x = F`` under a step (one
    constant frame after another) or a linear ramp (frames that join), against the
    matrix exponential: as accurate as one solve of the same load at the same rtol
    (``kn.Step``, or the ramp as a ``kn.Table``), and falling with rtol.  The lightly
    damped mass (damping ratio 0.08) rings over four periods, and solve's own global
    error reaches 50 rtol on the displacement and more on the small velocity."""
    spec = kn.Prony([1.0], gamma0=1.0, gammas=[0.0], modulus=3.0)
    dt, n = 0.1, 100
    if load == "step":
        frames = [(0.7, 0.7)] * n
    else:
        frames = [(0.05 * k * dt, 0.05 * (k + 1) * dt) for k in range(n)]
    z = lti_affine_frames(*_device_system(m, c, taus=[], gammas=[], k=3.0), frames, dt)
    scene = kn.Scene(kn.device(), spec, kn.Step(0.7 if load == "step" else 0.5),
                     mass=m, damping=c)
    tk = np.arange(n + 1) * dt
    history = kn.Step(0.7) if load == "step" else kn.Table(tk, 0.05 * tk)
    same = kn.Scene(kn.device(), spec, history, t_end=tk[-1], mass=m, damping=c)
    errors = []
    for rtol in (1e-6, 1e-8, 1e-10):
        x, v, _, (path, restarts) = _step_device(scene, frames, dt, rtol)
        assert path == "sparse" and restarts == 1  # the first frame only
        sol = kn.solve(same, rtol=rtol, t_eval=tk[1:])
        err, err_solve = rel_err(x, z[:, 0]), rel_err(sol.response, z[:, 0])
        if m:
            err = max(err, rel_err(v, z[:, 1]))
            err_solve = max(err_solve, rel_err(sol.velocity[:, 1, 0], z[:, 1]))
        else:
            assert v is None
        assert err <= 10 * max(err_solve, rtol), (rtol, err, err_solve)
        errors.append(err)
    assert errors[0] > 100 * errors[-1], errors
    if load == "step" and m:  # it rings: the velocity changes sign
        assert np.any(np.diff(np.sign(z[:, 1])) != 0)


def test_a_jump_keeps_the_displacement_and_velocity_of_a_mass():
    """At a force jump a massed dof's displacement and velocity are continuous (its
    acceleration jumps): a frame of 1e-9 s after the jump ends where the last one
    ended, to the size of the acceleration times 1e-9 s, and matches solve's right
    limit at the breakpoint."""
    m, c = DEVICES["underdamped"]
    scene = kn.Scene(kn.device(), _spec(), kn.Step(1.0), mass=m, damping=c)
    with kn.Stepper(scene, rtol=1e-9) as st:
        for _ in range(12):
            before = st.advance(0.5, load=0.5)
        after = st.advance(1e-9, load=-0.25)
    assert abs(after.response - before.response) < 1e-8
    assert abs(after.velocity[1, 0] - before.velocity[1, 0]) < 1e-8
    assert abs(before.velocity[1, 0]) > 1e-3  # it is moving: the check is not 0 = 0
    jump = _Frames(0.5, [(0.5, 0.5)] * 12 + [(-0.25, -0.25)])
    ref = kn.solve(kn.Scene(kn.device(), _spec(), jump, t_end=6.5, mass=m, damping=c),
                   rtol=1e-10, t_eval=np.array([6.0 * (1 - 1e-15), 6.0]))
    assert abs(before.response - ref.response[0]) < 1e-8
    assert abs(after.velocity[1, 0] - ref.velocity[1, 1, 0]) < 1e-8


# -- lattices ------------------------------------------------------------------------------
def _lattice_inertia(n_nodes, seed=5):
    """Mass on about half the nodes, damping on some massed and some massless ones: every
    kind of row (massed, massless damped, algebraic) appears."""
    rng = np.random.default_rng(seed)
    kind = rng.integers(0, 3, n_nodes)  # 0 algebraic, 1 massed, 2 massless damped
    mass = np.where(kind == 1, rng.uniform(0.2, 0.5, n_nodes), 0.0)
    damping = np.where(kind == 2, rng.uniform(0.05, 0.2, n_nodes),
                       np.where(kind == 1, rng.uniform(0.0, 0.05, n_nodes), 0.0))
    return mass, damping


def _jumping_frames(n, amplitude):
    """Ramps that join (a smooth curve sampled per frame), a jump mid-run to another
    constant, then ramps that join again."""
    f = lambda t: amplitude * np.sin(3.0 * t) + 0.6 * amplitude * t  # noqa: E731
    tk = np.arange(n + 1) * DT
    half = n // 2
    frames = [(f(tk[k]), f(tk[k + 1])) for k in range(half)]
    frames.append((-0.5 * amplitude, -0.5 * amplitude))
    t_jump = tk[half + 1]
    g = lambda t: -0.5 * amplitude + 0.8 * amplitude * np.sin(2.0 * (t - t_jump))  # noqa: E731
    frames += [(g(tk[k]), g(tk[k + 1])) for k in range(half + 1, n)]
    return frames


def test_lattice_with_mass_linear_frames_equal_one_solve_of_the_table():
    """Green 5 x 5 lattice with massed, massless damped and algebraic nodes, 120 linear
    frames that join (no restart after the first): the stepped response and velocities
    against one solve of the same piecewise-linear Table (which restarts at every
    sample) at rtol 1e-11, as accurate as that solve at the same rtol, over a
    tolerance series."""
    tk, fk, frames = _smooth_frames(120)
    net, spec = kn.lattice(5, 5), kn.Prony(**FAST)
    mass, damping = _lattice_inertia(net.n_nodes)
    kw = dict(strain="green", mass=mass, damping=damping)
    table_scene = kn.Scene(net, spec, kn.Table(tk, fk), t_end=tk[-1], **kw)
    full = kn.solve(table_scene, rtol=1e-11, t_eval=tk[1:])
    has = ~np.isnan(full.velocity[0])
    V_ref = full.velocity[:, has]
    scene = kn.Scene(net, spec, kn.Step(0.1), **kw)
    errors = []
    for rtol in (1e-5, 1e-7, 1e-9):
        with kn.Stepper(scene, rtol=rtol) as st:
            assert st.path == "embedded"
            states = [st.advance(DT, load=f) for f in frames]
            assert st.restarts == 1  # the first frame only: every later one joins
        np.testing.assert_allclose([s.t for s in states], tk[1:], rtol=1e-14)
        sol = kn.solve(table_scene, rtol=rtol, t_eval=tk[1:])
        err = max(rel_err([s.response for s in states], full.response),
                  rel_err(np.array([s.velocity[has] for s in states]), V_ref))
        err_solve = max(rel_err(sol.response, full.response),
                        rel_err(sol.velocity[:, has], V_ref))
        assert err <= 10 * max(err_solve, rtol), (rtol, err, err_solve)
        errors.append(err)
    assert errors[0] > 10 * errors[1] and errors[1] > 3 * errors[2], errors


@pytest.mark.parametrize("control, amplitude", [("force", 0.05), ("displacement", 0.02)])
def test_lattice_with_mass_equals_one_solve_of_the_same_frames(control, amplitude):
    """Green 5 x 5 lattice with massed, massless damped and algebraic nodes; 60 frames
    of 1/60 s with a jump mid-run.  The stepped response against one solve of the same
    piecewise load (a breakpoint at every frame) at rtol 1e-11, as accurate as solve at
    the same rtol and falling with rtol."""
    frames = _jumping_frames(60, amplitude)
    net, spec = kn.lattice(5, 5), kn.Prony(**FAST)
    mass, damping = _lattice_inertia(net.n_nodes)
    kw = dict(strain="green", control=control, mass=mass, damping=damping)
    t_left = np.arange(1, len(frames) + 1) * DT * (1 - 1e-13)
    same = kn.Scene(net, spec, _Frames(DT, frames), t_end=len(frames) * DT, **kw)
    full = kn.solve(same, rtol=1e-11, t_eval=t_left)
    ref = full.response
    scene = kn.Scene(net, spec, kn.Step(amplitude), **kw)
    errors = []
    for rtol in (1e-5, 1e-7, 1e-9):
        with kn.Stepper(scene, rtol=rtol) as st:
            assert st.path == "embedded"
            states = [st.advance(DT, load=f) for f in frames]
            assert st.restarts == 2  # the first frame and the jump
        resp = np.array([s.response for s in states])
        err_solve = rel_err(kn.solve(same, rtol=rtol, t_eval=t_left).response, ref)
        err = rel_err(resp, ref)
        assert err <= 10 * max(err_solve, rtol), (rtol, err, err_solve)
        errors.append(err)
    assert errors[0] > 10 * errors[1] and errors[1] > 3 * errors[2], errors
    # the last state's fields and velocities: as solve's at that time
    last = states[-1]
    np.testing.assert_allclose(last.displacement, full.displacement[-1],
                               atol=1e-6 * np.max(np.abs(full.displacement)))
    assert rel_err(last.stress, full.stress[-1]) < 1e-6
    v_ref = full.velocity[-1]
    assert np.array_equal(np.isnan(last.velocity), np.isnan(v_ref))
    has = ~np.isnan(v_ref)
    assert rel_err(last.velocity[has], v_ref[has]) < 1e-5


def test_the_embedded_driver_suppresses_only_the_algebraic_displacements():
    """The error test keeps every differential unknown: massed and damped displacements,
    ``Q`` and ``v``; only the massless undamped displacements are left out."""
    net = kn.lattice(5, 5)
    mass, damping = _lattice_inertia(net.n_nodes)
    scene = kn.Scene(net, kn.Prony(**FAST), kn.Step(0.05), strain="green", mass=mass,
                     damping=damping)
    with kn.Stepper(scene) as st:
        inr = st._asm.inertia
        assert inr.massed.size and inr.damped.size and inr.algebraic.size
        ids = st._engine.ida._view(st._engine.ida.ids)
        assert np.all(ids[inr.algebraic] == 0.0)
        assert np.count_nonzero(ids == 0.0) == inr.algebraic.size


@pytest.mark.parametrize("path", ["sparse", "schur"])
def test_the_fallback_paths_run_a_lattice_with_mass(path):
    frames = _jumping_frames(24, 0.05)
    net, spec = kn.lattice(4, 4), kn.Prony(**FAST)
    mass, damping = _lattice_inertia(net.n_nodes, seed=2)
    kw = dict(strain="green", mass=mass, damping=damping)
    t_left = np.arange(1, len(frames) + 1) * DT * (1 - 1e-13)
    same = kn.Scene(net, spec, _Frames(DT, frames), t_end=len(frames) * DT, **kw)
    ref = kn.solve(same, rtol=1e-11, t_eval=t_left).response
    rtol = 1e-7
    err_solve = rel_err(kn.solve(same, rtol=rtol, t_eval=t_left).response, ref)
    with kn.Stepper(kn.Scene(net, spec, kn.Step(0.05), **kw), rtol=rtol, linsolver=path) as st:
        assert st.path == path
        resp = np.array([st.advance(DT, load=f).response for f in frames])
        assert st.restarts == 2
    err = rel_err(resp, ref)
    assert err <= 10 * max(err_solve, rtol), (path, err, err_solve)


# -- load groups with mass -------------------------------------------------------------------
@pytest.mark.parametrize("linsolver", ["embedded", "schur"])
def test_load_groups_with_mass_reach_the_matrix_exponential(linsolver):
    """Two materials, a force group and two displacement groups, mass and damping
    (``test_combined.py``): frames of 0.1 s with each group's load linear over the frame
    (jumps where a history jumps), displacements and velocities at every frame's end
    against the matrix exponential, as accurate as one solve of the scene's own
    histories at the same rtol, over a tolerance series."""
    import test_combined as tc
    from test_embedded_general import _group_frames

    t = np.linspace(0.0, tc.T_END, 61)
    U, V, _, _ = tc.reference(t, tc.MASS, tc.DAMPING)
    has = ~np.isnan(V[0])
    tt = np.round(t, 12)
    frames = [(dt, load) for _, dt, load in _group_frames(tc, t)]
    jumps = {3.0, 2.5}  # a frame ends on the left limit; the reference is the right one
    rows = [i for i in range(1, t.size) if tt[i] not in jumps]
    scale_u, scale_v = np.max(np.abs(U)), np.max(np.abs(V[:, has]))
    errs = []
    for rtol in (1e-6, 1e-8, 1e-10):
        sol = kn.solve(tc.combined_scene(), rtol=rtol, t_eval=t, linsolver=linsolver)
        err_solve = max(
            np.max(np.abs(sol.displacement.reshape(t.size, -1)[rows] - U[rows])) / scale_u,
            np.max(np.abs(sol.velocity.reshape(t.size, -1)[rows][:, has] - V[rows][:, has]))
            / scale_v)
        with kn.Stepper(tc.combined_scene(), rtol=rtol, linsolver=linsolver) as st:
            assert st.path == linsolver and st.embedded_unavailable is None
            err_u = err_v = 0.0
            for i, (dt, load) in enumerate(frames, start=1):
                s = st.advance(dt, load=load)
                if tt[i] in jumps:
                    continue
                err_u = max(err_u, np.max(np.abs(s.displacement.reshape(-1) - U[i])))
                err_v = max(err_v, np.max(np.abs(s.velocity.reshape(-1)[has] - V[i, has])))
            assert st.restarts == 3  # the first frame and the jumps at 2.5 and 3
        errs.append(max(err_u / scale_u, err_v / scale_v))
        assert errs[-1] <= 10 * max(err_solve, rtol), (rtol, errs[-1], err_solve)
    assert errs[0] > errs[1] > errs[2], errs


# -- bad input -------------------------------------------------------------------------------
@pytest.mark.parametrize("bad", [dict(dt=0.0), dict(dt=np.nan), dict(load=None),
                                 dict(load=(1.0, 2.0, 3.0)), dict(load={1: 0.5})])
def test_bad_input_on_a_dynamic_scene_is_a_value_error_before_work(bad):
    scene = kn.Scene(kn.device(), _spec(), kn.Step(1.0), mass=1.0, damping=0.3)
    with kn.Stepper(scene) as st:
        first = st.advance(0.5, load=0.5)
        steps = st.steps
        args = dict(dt=0.1, load=0.7) | bad
        with pytest.raises(ValueError, match="dt" if "dt" in bad else "load"):
            st.advance(args["dt"], load=args["load"])
        assert st.t == 0.5 and st.restarts == 1 and st.steps == steps
        now = st.state
        assert now.response == first.response
        assert np.array_equal(now.velocity, first.velocity)
