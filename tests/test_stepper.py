"""kn.Stepper: a running simulation advanced frame by frame (DESIGN.md 9.6).

The stepped trajectory is checked against one ``kn.solve`` of the same piecewise load
(a ``kn.Table`` for linear frames that join; a load with one constant piece per frame,
built here, for frames that jump), against a tight-tolerance solve of that load as the
reference, and on the 1-D device against the exact solution of the linear
internal-variable system (matrix exponential, assembled here from the documented
model in ``references.py``, with the load affine on each frame).
"""

import numpy as np
import pytest

import kelvinnet as kn
from kelvinnet.model.loads import _affine
from kelvinnet.solvers.sundials import embedded
from references import device_force_system, lti_affine_frames, rel_err

FAST = dict(taus=[0.05, 0.5, 5.0], gamma0=0.25)  # relaxes within a few frames of 1/60 s
DT = 1.0 / 60.0


class _Frames(kn.Load):
    """The load of a sequence of frames: on ``[k dt, (k+1) dt)`` affine from
    ``values[k][0]`` to ``values[k][1]`` (a breakpoint at every frame, as in solve)."""

    def __init__(self, dt, values):
        self.dt, self.values = dt, [tuple(map(float, v)) for v in values]
        self.amplitude = max(abs(x) for v in self.values for x in v)

    def _pieces(self, t_end):
        out = []
        for k, (v0, v1) in enumerate(self.values):
            t0 = k * self.dt
            out.append((t0, *_affine(t0, v0, (v1 - v0) / self.dt)))
        out.append((len(self.values) * self.dt, *_affine(0.0, self.values[-1][1], 0.0)))
        return out


def _run(stepper, frames):
    states = [stepper.advance(DT, load=f) for f in frames]
    return np.array([s.t for s in states]), np.array([s.response for s in states]), states


def _smooth_frames(n, amplitude=0.05):
    f = lambda t: amplitude * np.sin(3.0 * t) + 0.6 * amplitude * t  # noqa: E731
    tk = np.arange(n + 1) * DT
    return tk, f(tk), [(f(tk[k]), f(tk[k + 1])) for k in range(n)]


def test_linear_frames_equal_one_solve_of_the_table_over_a_tolerance_series():
    """Green 5 x 5 lattice, 120 linear frames that join (no restart after the first):
    at every rtol the stepped response is as accurate as one solve of the same
    piecewise-linear Table (which restarts at every sample), and the error falls as
    rtol tightens."""
    tk, fk, frames = _smooth_frames(120)
    net, spec = kn.lattice(5, 5), kn.Prony(**FAST)
    table_scene = kn.Scene(net, spec, kn.Table(tk, fk), strain="green", t_end=tk[-1])
    ref = kn.solve(table_scene, rtol=1e-11, t_eval=tk[1:]).response
    scene = kn.Scene(net, spec, kn.Step(0.1), strain="green")
    errors = []
    for rtol in (1e-5, 1e-7, 1e-9):
        stepper = kn.Stepper(scene, rtol=rtol)
        assert stepper.path == "embedded"
        t, resp, _ = _run(stepper, frames)
        np.testing.assert_allclose(t, tk[1:], rtol=1e-14)
        assert stepper.restarts == 1  # the first frame only: every later one joins
        err_solve = rel_err(kn.solve(table_scene, rtol=rtol, t_eval=tk[1:]).response, ref)
        err = rel_err(resp, ref)
        assert err <= 10 * max(err_solve, rtol), (rtol, err, err_solve)
        errors.append(err)
    assert errors[0] > 10 * errors[1] and errors[1] > 3 * errors[2], errors


@pytest.mark.parametrize("control, amplitude", [("force", 0.05), ("displacement", 0.02)])
def test_constant_frames_that_jump_equal_one_solve_of_the_same_steps(control, amplitude):
    """Green 4 x 4 lattice, a constant load per frame that changes every frame (a jump
    at every frame: a restart, as at a breakpoint of solve)."""
    rng = np.random.default_rng(3)
    values = amplitude * rng.uniform(-1.0, 1.0, 30)
    frames = [float(v) for v in values]
    net, spec = kn.lattice(4, 4), kn.Prony(**FAST)
    steps = _Frames(DT, [(v, v) for v in values])
    t_out = np.arange(1, values.size + 1) * DT
    kw = dict(strain="green", control=control)
    ref_scene = kn.Scene(net, spec, steps, t_end=t_out[-1], **kw)
    # outputs just before each breakpoint: the left limits, what a frame ends with
    t_left = t_out * (1 - 1e-13)
    ref = kn.solve(ref_scene, rtol=1e-11, t_eval=t_left).response
    scene = kn.Scene(net, spec, kn.Step(amplitude), **kw)
    errors = []
    for rtol in (1e-5, 1e-8):
        stepper = kn.Stepper(scene, rtol=rtol)
        _, resp, states = _run(stepper, frames)
        assert stepper.restarts == values.size
        err_solve = rel_err(kn.solve(ref_scene, rtol=rtol, t_eval=t_left).response, ref)
        err = rel_err(resp, ref)
        assert err <= 10 * max(err_solve, rtol), (rtol, err, err_solve)
        errors.append(err)
    assert errors[1] < errors[0] / 30, errors
    # the fields of the last state: as solve's at that time
    last = kn.solve(ref_scene, rtol=1e-11, t_eval=t_left[-1:])
    assert rel_err(states[-1].stress, last.stress[0]) < 1e-6
    assert rel_err(states[-1].strain, last.strain[0]) < 1e-6
    np.testing.assert_allclose(states[-1].displacement, last.displacement[0],
                               atol=1e-6 * np.max(np.abs(last.displacement)))


def _device_exact(spec, frames, dt):
    """Response at each frame's end: the device's ``[Q]`` under the affine frames
    (:func:`references.lti_affine_frames`), ``u = c.Q + d F``."""
    A, B, c, d = device_force_system(spec.taus, spec.gamma0, spec.gammas, spec.modulus)
    Q = lti_affine_frames(A, B, frames, dt)
    return Q @ c + d * np.array([v1 for _, v1 in frames])


def _mixed_frames(n, rng):
    """Jumps to a constant, linear frames that join, constants that join, jumps to a
    linear frame, in turn."""
    frames = []
    for k in range(n):
        last = frames[-1][1] if frames else 0.0
        kind = k % 4
        if kind == 0:
            v = rng.uniform(-1, 1)
            frames.append((v, v))
        elif kind == 1:
            frames.append((last, last + rng.uniform(-1, 1)))
        elif kind == 2:
            frames.append((last, last))
        else:
            frames.append((rng.uniform(-1, 1), rng.uniform(-1, 1)))
    return frames


def test_device_against_the_exact_solution_over_a_tolerance_series():
    spec = kn.Prony.paper()
    dt = 0.5
    frames = _mixed_frames(40, np.random.default_rng(1))
    ref = _device_exact(spec, frames, dt)
    scene = kn.Scene(kn.device(), spec, kn.Step(1.0))
    errors = []
    for rtol in (1e-5, 1e-6, 1e-7, 1e-8):
        stepper = kn.Stepper(scene, rtol=rtol)
        resp = np.array([stepper.advance(dt, load=f).response for f in frames])
        assert stepper.restarts == 20  # kinds 0 and 3 jump; 1 and 2 join
        err = rel_err(resp, ref)
        assert err <= 10 * rtol, (rtol, err)
        errors.append(err)
    assert errors[0] > 30 * errors[-1], errors


def test_a_jump_gives_the_right_limit_as_solve_does():
    """After a jump, a frame of 1e-9 s ends at the right limit: the instantaneous
    elastic response to the new load with Q carried over, which is what solve reports
    at the breakpoint."""
    spec = kn.Prony.paper()
    scene = kn.Scene(kn.device(), spec, kn.Step(1.0))
    stepper = kn.Stepper(scene, rtol=1e-9)
    for _ in range(30):
        before = stepper.advance(1.0, load=0.5)
    after = stepper.advance(1e-9, load=-0.25)
    # the same history through solve: 0.5 on [0, 30), then -0.25
    jump = _Frames(1.0, [(0.5, 0.5)] * 30 + [(-0.25, -0.25)])
    ref_scene = kn.Scene(kn.device(), spec, jump, t_end=31.0)
    sol = kn.solve(ref_scene, rtol=1e-10, t_eval=np.array([30.0 * (1 - 1e-15), 30.0]))
    assert abs(before.response - sol.response[0]) < 1e-8 * abs(sol.response[0])
    assert abs(after.response - sol.response[1]) < 1e-8 * abs(sol.response[1])
    # and the jump itself is the instantaneous compliance 1/K~ times the load step
    assert abs((after.response - before.response) - (-0.75 / spec.modulus)) < 1e-8


def test_the_fallback_paths_agree_with_one_solve():
    """scikit-sundae's paths, on linear frames that join and then on jumps to
    constants, against one solve of the same load."""
    _, _, smooth = _smooth_frames(30)
    frames = smooth + [(0.08, 0.08), (0.02, 0.02), (0.02, 0.02), (0.05, 0.05)]
    scene = kn.Scene(kn.lattice(4, 4), kn.Prony(**FAST), kn.Step(0.1), strain="green")
    t_left = np.arange(1, len(frames) + 1) * DT * (1 - 1e-13)
    same = kn.Scene(scene.net, scene.spec, _Frames(DT, frames), strain="green",
                    t_end=len(frames) * DT)
    ref = kn.solve(same, rtol=1e-11, t_eval=t_left).response
    rtol = 1e-7
    err_solve = rel_err(kn.solve(same, rtol=rtol, t_eval=t_left).response, ref)
    for path in ("embedded", "sparse", "schur"):
        stepper = kn.Stepper(scene, rtol=rtol, linsolver=path)
        assert stepper.path == path and stepper.embedded_unavailable is None
        _, resp, _ = _run(stepper, frames)
        assert stepper.restarts == 4  # the first frame, and three jumps
        err = rel_err(resp, ref)
        assert err <= 10 * max(err_solve, rtol), (path, err, err_solve)


def test_auto_falls_back_and_says_why(monkeypatch):
    def broken(self, *args, **kwargs):
        raise OSError("no SUNDIALS today")

    monkeypatch.setattr(embedded.EmbeddedIDA, "_create_sundials_objects", broken)
    scene = kn.Scene(kn.lattice(9, 9), kn.Prony(**FAST), kn.Step(0.1), strain="green")
    stepper = kn.Stepper(scene, rtol=1e-6)
    assert stepper.path == "schur"
    assert "no SUNDIALS today" in stepper.embedded_unavailable
    state = stepper.advance(DT, load=0.05)
    assert state.response > 0
    with pytest.raises(ValueError, match="linsolver 'embedded'.*no SUNDIALS today"):
        kn.Stepper(scene, rtol=1e-6, linsolver="embedded")


def test_a_purely_elastic_scene_steps_by_equilibrium():
    spec = kn.Prony([1.0], gamma0=1.0, gammas=[0.0])
    scene = kn.Scene(kn.device(), spec, kn.Step(1.0))
    stepper = kn.Stepper(scene)
    assert stepper.path == "static"
    assert stepper.advance(0.1, load=(0.0, 0.3)).response == pytest.approx(0.3 / spec.modulus)


def test_the_dict_form_is_by_load_group():
    scene = kn.Scene(kn.device(), kn.Prony.paper(), kn.Step(1.0))
    a = kn.Stepper(scene).advance(0.5, load={0: (0.0, 1.0)})
    b = kn.Stepper(scene).advance(0.5, load=(0.0, 1.0))
    assert a.response == b.response and a.load == 1.0


@pytest.mark.parametrize("dt", [0.0, -1.0, np.nan, np.inf, True, "0.1", None])
def test_a_bad_dt_is_a_value_error_naming_it(dt):
    stepper = kn.Stepper(kn.Scene(kn.device(), kn.Prony.paper(), kn.Step(1.0)))
    with pytest.raises(ValueError, match="dt"):
        stepper.advance(dt, load=1.0)
    assert stepper.t == 0.0 and stepper.restarts == 0


def test_a_frame_below_the_resolution_of_t_is_a_value_error():
    stepper = kn.Stepper(kn.Scene(kn.device(), kn.Prony.paper(), kn.Step(1.0)))
    stepper.advance(1e6, load=1.0)
    with pytest.raises(ValueError, match="dt=1e-12 is below the resolution of t"):
        stepper.advance(1e-12, load=1.0)
    assert stepper.advance(1.0, load=1.0).t == 1e6 + 1.0


@pytest.mark.parametrize("load", [None, "1", np.nan, (1.0,), (1.0, 2.0, 3.0), (1.0, np.inf),
                                  {1: 0.5}, {0: 0.5, 1: 0.5}, {0: "x"}, True, [[1.0, 2.0]]])
def test_a_bad_load_is_a_value_error_naming_it(load):
    stepper = kn.Stepper(kn.Scene(kn.device(), kn.Prony.paper(), kn.Step(1.0)))
    stepper.advance(0.1, load=0.5)
    with pytest.raises(ValueError, match="load"):
        stepper.advance(0.1, load=load)
    assert stepper.t == pytest.approx(0.1) and stepper.restarts == 1


def test_bad_construction_arguments_are_value_errors_naming_them():
    scene = kn.Scene(kn.device(), kn.Prony.paper(), kn.Step(1.0))
    for kwargs, name in [(dict(rtol=0.0), "rtol"), (dict(rtol=2.0), "rtol"),
                         (dict(atol=-1.0), "atol"), (dict(linsolver="lu"), "linsolver")]:
        with pytest.raises(ValueError, match=name):
            kn.Stepper(scene, **kwargs)
    with pytest.raises(ValueError, match="scene"):
        kn.Stepper("scene")


@pytest.mark.parametrize("path", ["embedded", "schur"])
def test_a_solver_failure_names_the_time(monkeypatch, path):
    """IDA's step budget cut to 2 steps per frame: a frame from rest that needs more
    fails, the SolverError names the time reached inside it, and the stepper refuses
    to go on."""
    from kelvinnet.solvers import ida

    scene = kn.Scene(kn.lattice(8, 8), kn.Prony(**FAST), kn.Step(0.1), strain="green")
    stepper = kn.Stepper(scene, rtol=1e-8, linsolver=path)
    stepper.advance(0.25, load=0.01)
    monkeypatch.setattr(ida, "MAX_NUM_STEPS", 2)
    with pytest.raises(kn.SolverError, match=r"IDA failed at t=0\.2[5-9].*frame from t=0\.25") as info:
        stepper.advance(0.25, load=(0.01, 0.05))
    assert 0.25 < info.value.t < 0.5 and info.value.reason is kn.FailureReason.STEP_LIMIT
    with pytest.raises(RuntimeError, match="failed at t=0.2"):
        stepper.advance(0.25, load=0.05)


def test_the_real_time_target_scene_is_as_accurate_as_solve():
    """The real-time target scene (20 x 20 Green, the paper spectrum, rtol 1e-6, a
    smooth load linear over each frame), 160 frames: the stepped response within three
    times the error of one solve of the same Table at the same rtol (reference: that
    solve at rtol 1e-10).  With the algebraic displacements out of the error test and
    kn.solve's "direct" linear solve, an error alternating in sign doubled from frame to
    frame near t = 2.5 s, to 6.7e-5 (solve: 1.1e-5)."""
    tk = np.arange(161) * DT
    fk = 0.01 * (1.0 - np.cos(np.pi * tk))
    net, spec = kn.lattice(20, 20), kn.Prony.paper()
    table = kn.Scene(net, spec, kn.Table(tk, fk), strain="green", t_end=tk[-1])
    ref = kn.solve(table, rtol=1e-10, t_eval=tk[1:]).response
    err_solve = rel_err(kn.solve(table, rtol=1e-6, t_eval=tk[1:]).response, ref)
    with kn.Stepper(kn.Scene(net, spec, kn.Step(0.02), strain="green"), rtol=1e-6) as st:
        assert st.path == "embedded" and st._engine.ida.linear_solver == "lagged"
        resp = [st.advance(DT, load=(fk[k], fk[k + 1])).response for k in range(160)]
    err = rel_err(resp, ref)
    assert err <= 3 * err_solve, (err, err_solve)
