"""Tabulated load histories, ``kn.Table(t, f, kind)``.

The pieces are checked against numpy's and scipy's interpolation; the responses of a
device and of a small linear-strain lattice against the exact solution of the linear
internal-variable system assembled in ``references.py``, under the same piecewise-linear
force (a matrix exponential with the force and its slope as extra states, computed
here) on every linear-solver path of IDA and on the Volterra reference; and a table that
samples a smooth load against the exact response to the smooth load itself (second
order in the sampling step).
"""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg as sla
from scipy.interpolate import PchipInterpolator

import kelvinnet as kn
from references import (DEVICE_GEOM, creep_compliance_by_residues, lattice_geometry,
                        lti_cosine, lti_piecewise_polynomial,
                        network_displacement_system, network_force_system, rel_err)

KELVINNET = Path(sys.executable).with_name("kelvinnet")
SPEC = dict(taus=[0.5, 5.0], gamma0=0.4, gammas=[0.35, 0.25], modulus=2.0)
# A protocol with a jump at t_0 > 0, a ramp down through zero, a hold and a ramp back.
T_S = np.array([0.5, 1.0, 2.0, 2.5, 4.0, 5.0])
F_S = np.array([0.3, 1.0, -0.5, -0.5, 0.8, 0.2])
T_END = 8.0


def prony():
    return kn.Prony(SPEC["taus"], gamma0=SPEC["gamma0"], gammas=SPEC["gammas"],
                    modulus=SPEC["modulus"])


def geometry(kind):
    return DEVICE_GEOM if kind == "device" else lattice_geometry(3, 3)


def network(kind):
    return kn.device() if kind == "device" else kn.lattice(3, 3)


def lti_piecewise_linear(A, B, c, d, t_s, f_s, t_eval):
    """Exact output ``c.Q + d F`` of ``Q' = A Q + B F``, ``Q(0) = 0``, for the
    right-continuous load that is 0 before ``t_s[0]``, linear between samples and held
    after the last: on each segment ``[Q; F; F']`` evolves by the exponential of
    ``[[A, B, 0], [0, 0, 1], [0, 0, 0]]``; ``Q`` is continuous across segments."""
    A = np.atleast_2d(np.asarray(A, float))
    n = A.shape[0]
    M = np.zeros((n + 2, n + 2))
    M[:n, :n] = A
    M[:n, n] = np.asarray(B, float).ravel()
    M[n, n + 1] = 1.0
    starts = np.concatenate([[0.0], t_s]) if t_s[0] > 0 else np.asarray(t_s, float)
    values = np.concatenate([[0.0], f_s]) if t_s[0] > 0 else np.asarray(f_s, float)
    slopes = np.zeros(starts.size)
    k0 = starts.size - t_s.size  # index of the segment starting at t_s[0]
    slopes[k0:k0 + t_s.size - 1] = np.diff(f_s) / np.diff(t_s)
    out = np.full(np.shape(t_eval), np.nan)
    Q = np.zeros(n)
    for k, tk in enumerate(starts):
        t_next = starts[k + 1] if k + 1 < starts.size else np.inf
        z0 = np.concatenate([Q, [values[k], slopes[k]]])
        for i in np.flatnonzero((t_eval >= tk) & (t_eval < t_next)):
            z = sla.expm(M * (t_eval[i] - tk)) @ z0
            out[i] = c @ z[:n] + d * z[n]
        if np.isfinite(t_next):
            Q = (sla.expm(M * (t_next - tk)) @ z0)[:n]
    assert np.all(np.isfinite(out))
    return out


def t_eval_for(t_end=T_END, n=33):
    """Uniform outputs plus every sample time (where the right limit is reported)."""
    return np.unique(np.concatenate([np.linspace(0.0, t_end, n), T_S]))


# -- the load itself -------------------------------------------------------------------
def test_linear_values_and_rates_match_numpy_interpolation():
    load = kn.Table(T_S, F_S)
    t = np.linspace(0.0, 7.0, 1401)
    expected = np.where(t < T_S[0], 0.0, np.interp(t, T_S, F_S))
    assert np.allclose(load(t), expected, rtol=0, atol=1e-15)
    pieces = load.pieces(7.0)
    # one piece before t_0, one per sample interval, one hold after the last sample
    assert [p.start for p in pieces] == [0.0, *T_S]
    assert all(p.affine is not None for p in pieces)
    slopes = np.diff(F_S) / np.diff(T_S)
    for p, s in zip(pieces[1:-1], slopes):
        mid = 0.5 * (p.start + p.stop)
        assert p.rate(mid) == pytest.approx(s, rel=1e-14)
        assert p.affine[0] == pytest.approx(np.interp(p.start, T_S, F_S), rel=1e-14)
    assert pieces[-1].affine == (F_S[-1], 0.0)
    assert np.allclose(load.breakpoints(7.0), T_S)


def test_right_continuous_jump_at_t0_and_held_after_the_end():
    load = kn.Table(T_S, F_S)
    before = np.nextafter(T_S[0], 0.0)
    assert float(load(before)) == 0.0
    assert float(load(T_S[0])) == F_S[0]  # the right limit at the jump
    assert float(load(T_S[-1])) == pytest.approx(F_S[-1], abs=1e-15)
    assert np.all(load(np.array([5.0, 6.0, 1e6])) == F_S[-1])
    # a run ending exactly at t_0 reports the jump there (a closing piece, as a Step's)
    closing = load.closing_piece(T_S[0])
    assert closing is not None and closing.value(T_S[0]) == F_S[0]
    # and nowhere else: the samples are kinks, even where an interval's formula
    # evaluated at its end misses the next sample in its last bits
    rng = np.random.default_rng(1)
    for _ in range(20):
        t_s = np.cumsum(rng.random(8))
        table = kn.Table(t_s, rng.standard_normal(8))
        assert all(table.closing_piece(x) is None for x in t_s[1:])
    # a table starting at t = 0 has no zero piece: the load is f_0 from 0 on
    at_zero = kn.Table([0.0, 1.0], [2.0, 4.0])
    assert at_zero.pieces(2.0)[0].start == 0.0 and float(at_zero(0.0)) == 2.0
    assert kn.Table([1.5], [3.0])(np.array([1.0, 1.5, 9.0])).tolist() == [0.0, 3.0, 3.0]


def test_pchip_values_rates_and_pieces_match_scipy():
    t_s, f_s = np.array([0.5, 1.0, 1.3, 3.0, 4.0]), np.array([0.0, 1.0, 1.1, 0.2, 0.2])
    load = kn.Table(t_s, f_s, kind="pchip")
    ref = PchipInterpolator(t_s, f_s)
    t = np.linspace(0.0, 6.0, 601)
    inside = (t >= t_s[0]) & (t < t_s[-1])
    expected = np.where(inside, ref(np.clip(t, t_s[0], t_s[-1])), 0.0)
    expected[t >= t_s[-1]] = f_s[-1]
    assert np.allclose(load(t), expected, rtol=0, atol=1e-15)
    pieces = load.pieces(6.0)
    # every sample a breakpoint: one cubic piece per sample interval
    assert [p.start for p in pieces] == [0.0, *t_s]
    assert [p.stop for p in pieces] == [*t_s, 6.0]
    for p, h in zip(pieces[1:-1], np.diff(t_s)):
        assert p.affine is None and type(p.formula) is kn.model.loads.PiecewiseCubic
        assert p.time_scale == pytest.approx(h / (2 * np.pi))
        tm = np.linspace(p.start, p.stop, 33)
        assert np.allclose(p.value(tm), ref(tm), rtol=0, atol=1e-15)
        assert np.allclose(p.rate(tm), ref.derivative()(tm), rtol=1e-13, atol=1e-14)
    assert np.isinf(pieces[0].time_scale) and np.isinf(pieces[-1].time_scale)
    assert [p.start for p in load.pieces(1.2)] == [0.0, 0.5, 1.0]  # clipped to t_end
    assert load.peak == pytest.approx(1.1)
    assert np.max(np.abs(load(t))) <= load.peak  # monotone: no overshoot


@pytest.mark.parametrize("kind", ["linear", "pchip"])
def test_fast_evaluation_is_the_pieces_own_formulas_bit_for_bit(kind):
    rng = np.random.default_rng(3)
    for start in (0.0, 0.7):
        t_s = start + np.concatenate([[0.0], np.cumsum(rng.random(12))])
        load = kn.Table(t_s, rng.standard_normal(13), kind=kind)
        t = np.concatenate([np.linspace(0.0, t_s[-1] + 1.0, 501), t_s, np.nextafter(t_s, 0)])
        assert np.array_equal(load(t), kn.Load.__call__(load, t))  # piece by piece


# -- exact references ------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["device", "lattice"])
def test_ida_matches_exact_piecewise_linear_response(kind):
    scene = kn.Scene(network(kind), prony(), kn.Table(T_S, F_S), t_end=T_END)
    t = t_eval_for()
    ref = lti_piecewise_linear(*network_force_system(*geometry(kind), **SPEC), T_S, F_S, t)
    sol = kn.solve(scene, t_eval=t, rtol=1e-10)
    assert rel_err(sol.response, ref) < 1e-7
    assert np.allclose(sol.load, kn.Table(T_S, F_S)(t), rtol=0, atol=1e-15)


def test_prescribed_displacement_history_matches_the_exact_reaction():
    scene = kn.Scene(network("lattice"), prony(), kn.Table(T_S, 0.01 * F_S), t_end=T_END,
                     control="displacement")
    t = t_eval_for()
    ref = lti_piecewise_linear(*network_displacement_system(*geometry("lattice"), **SPEC),
                               T_S, 0.01 * F_S, t)
    sol = kn.solve(scene, t_eval=t, rtol=1e-10)
    assert rel_err(sol.response, ref) < 1e-7


@pytest.mark.parametrize("linsolver", ["embedded", "schur", "sparse"])
def test_every_linear_solver_path_matches_the_exact_response(linsolver):
    scene = kn.Scene(network("lattice"), prony(), kn.Table(T_S, F_S), t_end=T_END)
    t = t_eval_for()
    ref = lti_piecewise_linear(*network_force_system(*geometry("lattice"), **SPEC), T_S,
                               F_S, t)
    sol = kn.solve(scene, t_eval=t, rtol=1e-10, linsolver=linsolver)
    assert sol.stats.extra["linsolver"] == linsolver
    assert rel_err(sol.response, ref) < 1e-7


def observed_order(hs, errors):
    return float(np.polyfit(np.log(hs), np.log(errors), 1)[0])


@pytest.mark.parametrize("kind", ["device", "lattice"])
def test_volterra_converges_at_second_order_to_the_exact_response(kind):
    scene = kn.Scene(network(kind), prony(), kn.Table(T_S, F_S), t_end=T_END)
    t = t_eval_for()
    ref = lti_piecewise_linear(*network_force_system(*geometry(kind), **SPEC), T_S, F_S, t)
    dts = 2.0 ** -np.arange(3, 7)  # every output and sample time is a grid node
    errors = [rel_err(kn.solve(scene, method="volterra", dt=dt, t_eval=t).response, ref)
              for dt in dts]
    assert 1.8 <= observed_order(dts, errors) <= 2.3, errors
    assert errors[-1] < 1e-4


@pytest.mark.parametrize("kind", ["device", "lattice"])
def test_sampled_smooth_load_converges_at_second_order_in_the_sampling_step(kind):
    amplitude, omega, t_end = 0.5, 1.5, 4.0
    system = network_force_system(*geometry(kind), **SPEC)
    t = np.linspace(0.0, t_end, 33)  # sample times of every table below
    exact = lti_cosine(*system, amplitude, omega, t)
    hs = 2.0 ** -np.arange(3, 7)
    errors = []
    for h in hs:
        t_s = np.linspace(0.0, t_end, int(round(t_end / h)) + 1)
        load = kn.Table(t_s, amplitude * np.cos(omega * t_s))
        sol = kn.solve(kn.Scene(network(kind), prony(), load, t_end=t_end), t_eval=t,
                       rtol=1e-11)
        errors.append(rel_err(sol.response, exact))
    assert 1.8 <= observed_order(hs, errors) <= 2.3, errors
    # the smooth load itself, through the same solver, for scale: the table's error is
    # the sampling, not the integrator
    smooth = kn.solve(kn.Scene(network(kind), prony(), kn.Cosine(amplitude, omega),
                               t_end=t_end), t_eval=t, rtol=1e-11)
    assert rel_err(smooth.response, exact) < 1e-3 * errors[-1]


def test_pchip_table_runs_on_ida_against_a_fine_linear_sampling_of_it():
    t_s, f_s = np.array([0.0, 1.0, 1.5, 3.0, 4.0]), np.array([0.0, 0.6, 1.0, 0.1, 0.3])
    load = kn.Table(t_s, f_s, kind="pchip")
    scene = kn.Scene(network("lattice"), prony(), load, t_end=6.0)
    t = np.linspace(0.0, 6.0, 25)
    sol = kn.solve(scene, t_eval=t, rtol=1e-10)
    assert sol.stats.extra["linsolver"] == "embedded"  # the cubic runs compiled
    fine = np.linspace(0.0, 4.0, 4097)  # h = 2^-10: interpolation error ~ 1e-7
    ref = lti_piecewise_linear(*network_force_system(*geometry("lattice"), **SPEC), fine,
                               PchipInterpolator(t_s, f_s)(fine), t)
    assert rel_err(sol.response, ref) < 2e-6


def _pchip_reference(system, t_s, f_s, t):
    """The exact response to scipy's pchip of the samples (0 before, held after), by
    the matrix exponential of the piecewise-cubic input (references.py)."""
    pp = PchipInterpolator(t_s, f_s)
    starts = list(t_s)
    coefs = [pp.c[::-1, i] for i in range(t_s.size - 1)] + [[f_s[-1]]]
    if t_s[0] > 0:
        starts, coefs = [0.0, *starts], [[0.0], *coefs]
    return lti_piecewise_polynomial(*system, starts, coefs, t)


@pytest.mark.parametrize("linsolver", ["embedded", "schur"])
def test_pchip_error_drops_with_rtol_under_displacement_control(linsolver):
    """Each sample interval is its own cubic piece, so IDA never steps across a jump of
    the curvature: its error against the exact response falls with rtol (a tolerance
    series) and stays within a few rtol.  With one piece over every sample (the table
    before) this scene's error was 5.8e-8 at rtol 1e-9 and 1.0e-4 at rtol 1e-5."""
    t_s, f_s = T_S, 0.01 * F_S
    load = kn.Table(t_s, f_s, kind="pchip")
    scene = kn.Scene(network("lattice"), prony(), load, t_end=T_END, control="displacement")
    t = t_eval_for(n=41)
    ref = _pchip_reference(network_displacement_system(*geometry("lattice"), **SPEC),
                           t_s, f_s, t)
    rtols = [1e-5, 1e-7, 1e-9]
    errors = []
    for rtol in rtols:
        sol = kn.solve(scene, t_eval=t, rtol=rtol, linsolver=linsolver)
        assert sol.stats.extra["linsolver"] == linsolver
        assert sol.stats.restarts == t_s.size  # the jump at t_0, every inner sample, t_last
        errors.append(rel_err(sol.response, ref))
    assert errors[0] > errors[1] > errors[2], errors
    assert all(e < 10 * r for e, r in zip(errors, rtols)), errors


# -- a staircase: Table(kind="previous") ----------------------------------------------
def _staircase_exact(t, t_s, f_s):
    """Superposition of steps of the exact creep compliance (residues, references.py):
    ``u(t) = sum_i (f_i - f_(i-1)) J(t - t_i)`` for ``t >= t_i``, the device (L = 1)."""
    out = np.zeros_like(t)
    for ti, jump in zip(t_s, np.diff(np.concatenate([[0.0], f_s]))):
        on = t >= ti
        out[on] += jump * creep_compliance_by_residues(**SPEC, t=t[on] - ti)
    return out


def test_staircase_values_pieces_and_jumps():
    load = kn.Table(T_S, F_S, kind="previous")
    t = np.array([0.0, 0.49, 0.5, 0.7, 1.0, 2.2, 2.5, 4.99, 5.0, 9.0])
    np.testing.assert_array_equal(load(t), [0.0, 0.0, 0.3, 0.3, 1.0, -0.5, -0.5, 0.8, 0.2, 0.2])
    pieces = load.pieces(T_END)
    assert [p.start for p in pieces] == [0.0, *T_S]
    assert [p.affine for p in pieces] == [(0.0, 0.0)] + [(f, 0.0) for f in F_S]
    np.testing.assert_array_equal(load.breakpoints(T_END), T_S)
    assert load.time_scale == np.inf and load.peak == 1.0
    # a run that ends on a sample reports the value from there on (the right limit)
    assert float(load.closing_piece(2.0).value(2.0)) == -0.5
    assert load.closing_piece(2.5) is None  # -0.5 on both sides: no jump
    fine = np.linspace(0.0, 6.0, 601)
    assert np.array_equal(load(fine), kn.Load.__call__(load, fine))


@pytest.mark.parametrize("method, options", [
    ("ida", dict(linsolver="embedded")), ("ida", dict(linsolver="schur")),
    ("ida", dict(linsolver="sparse")), ("volterra", dict(dt=2.0 ** -6)),
    ("recursion", dict(dt=2.0 ** -6)), ("reduced", dict(integrator="RK45"))])
def test_staircase_on_every_path_against_superposed_exact_creep_compliances(method, options):
    scene = kn.Scene(network("device"), prony(), kn.Table(T_S, F_S, kind="previous"),
                     t_end=T_END)
    t = t_eval_for()
    ref = _staircase_exact(t, T_S, F_S)
    if method == "ida":
        errors = []
        for rtol in (1e-6, 1e-8, 1e-10):
            sol = kn.solve(scene, t_eval=t, rtol=rtol, **options)
            assert sol.stats.method == f"ida/{options['linsolver']}"
            errors.append(rel_err(sol.response, ref))
        assert errors[0] > errors[1] > errors[2] and errors[2] < 1e-8, errors
    else:
        kw = dict(rtol=1e-8) if method == "reduced" else {}
        sol = kn.solve(scene, method, t_eval=t, **kw, **options)
        assert rel_err(sol.response, ref) < 2e-5
    assert sol.stats.restarts == T_S.size
    np.testing.assert_array_equal(sol.load, kn.Table(T_S, F_S, kind="previous")(t))


@pytest.mark.parametrize("args, needle", [
    (([0.0, 2.0, 1.0], [0, 1, 2]), "t must be strictly increasing: t[1]=2.0"),
    (([0.0, np.nan], [0, 1]), "t must be finite"),
    (([0.0, 1.0], [0, np.inf]), "f must be finite"),
    (([0.0, 1.0], [0, 1, 2]), "t and f must have the same length"),
    (([], []), "at least 1"),
])
def test_staircase_bad_input_names_the_parameter(args, needle):
    with pytest.raises(ValueError) as info:
        kn.Table(*args, kind="previous")
    assert needle in str(info.value)
    assert kn.Table([1.5], [3.0], kind="previous")(np.array([1.0, 2.0])).tolist() == [0.0, 3.0]


# -- bad input -------------------------------------------------------------------------
@pytest.mark.parametrize("args, kwargs, needle", [
    (([0.0, 1.0, 1.0], [0, 1, 2]), {}, "t must be strictly increasing"),
    (([0.0, 2.0, 1.0], [0, 1, 2]), {}, "t must be strictly increasing"),
    (([0.0, np.nan], [0, 1]), {}, "t must be finite"),
    (([0.0, 1.0], [0, np.inf]), {}, "f must be finite"),
    (([0.0, 1.0, 2.0], [0, 1]), {}, "t and f must have the same length"),
    (([-1.0, 1.0], [0, 1]), {}, "t[0] must be >= 0"),
    (([], []), {}, "at least 1"),
    (([1.0], [1.0]), {"kind": "pchip"}, "at least 2"),
    (([[0.0, 1.0]], [[0, 1]]), {}, "t must be one-dimensional"),
    ((["0", "1"], [0, 1]), {}, "t must be an array of real numbers"),
    (([0.0, 1.0], [True, False]), {}, "f must be an array of real numbers"),
    (([0.0, 1.0], [0, 1]), {"kind": "cubic"}, "unknown kind"),
])
def test_bad_input_names_the_parameter(args, kwargs, needle):
    with pytest.raises(ValueError) as info:
        kn.Table(*args, **kwargs)
    assert needle in str(info.value)


def test_table_is_immutable():
    load = kn.Table(T_S, F_S)
    with pytest.raises(AttributeError):
        load.kind = "pchip"
    with pytest.raises(ValueError):
        load.t[0] = 0.0


@pytest.mark.parametrize("text, needle", [
    ("t,f\n0,0\n1,x\n", "line 3: column 'f': 'x' is not a finite number"),
    ("t,f\n0,0\n1,nan\n", "line 3: column 'f'"),
    ("t,f\n0,0\n2,1\n# note\n1,2\n", "line 5: t must be strictly increasing"),
    ("t,f\n0,0\n1\n", "line 3: 1 cells"),
    ("time,f\n0,0\n", "line 1: no column 't'"),
    ("", "empty file"),
])
def test_unreadable_csv_names_the_file_and_the_line(tmp_path, text, needle):
    path = tmp_path / "protocol.csv"
    path.write_text(text)
    with pytest.raises(ValueError) as info:
        kn.Table.read_csv(path)
    assert str(path) in str(info.value) and needle in str(info.value), str(info.value)


def test_missing_or_binary_csv_names_the_file(tmp_path):
    with pytest.raises(ValueError, match="nothing.csv: cannot read"):
        kn.Table.read_csv(tmp_path / "nothing.csv")
    (tmp_path / "bin.csv").write_bytes(b"\xff\xfe\x00t,f")
    with pytest.raises(ValueError, match="bin.csv: not a text file"):
        kn.Table.read_csv(tmp_path / "bin.csv")


def test_read_csv_picks_the_named_columns(tmp_path):
    path = tmp_path / "p.csv"
    rows = "\n".join(f"{i},{float(t)!r},{float(f)!r}" for i, (t, f) in enumerate(zip(T_S, F_S)))
    path.write_text("# a protocol\nstep,time_s,force_N\n" + rows + "\n\n")
    load = kn.Table.read_csv(path, t_column="time_s", f_column="force_N", kind="pchip")
    assert load == kn.Table(T_S, F_S, kind="pchip")


# -- scene files -----------------------------------------------------------------------
def test_scene_file_table_load_runs_as_the_python_scene(tmp_path):
    (tmp_path / "data").mkdir()
    rows = "\n".join(f"{float(t)!r},{float(f)!r}" for t, f in zip(T_S, F_S))
    (tmp_path / "data" / "protocol.csv").write_text("time,force\n" + rows + "\n")
    scene_file = tmp_path / "scene.toml"
    scene_file.write_text(
        'scene = "custom"\nt_end = 8.0\n[network]\ntype = "lattice"\nnx = 3\nny = 3\n'
        '[spectrum]\ntaus = [0.5, 5.0]\ngamma0 = 0.4\ngammas = [0.35, 0.25]\nmodulus = 2.0\n'
        '[load]\ntype = "table"\ncsv = "data/protocol.csv"\nt_column = "time"\n'
        'f_column = "force"\n[solver]\nrtol = 1e-10\n[output]\nn = 33\n')
    r = subprocess.run([str(KELVINNET), "run", str(scene_file), "--quiet", "--out",
                        str(tmp_path / "o")], capture_output=True, text=True, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    out = np.loadtxt(tmp_path / "o" / "response.csv", delimiter=",", skiprows=1)
    t = np.linspace(0.0, 8.0, 33)
    assert np.array_equal(out[:, 0], t)
    scene = kn.Scene(kn.lattice(3, 3), prony(), kn.Table(T_S, F_S), t_end=8.0)
    sol = kn.solve(scene, t_eval=t, rtol=1e-10)
    assert np.allclose(out[:, 1], sol.load, rtol=0, atol=0)
    assert np.allclose(out[:, 2], sol.response, rtol=1e-12, atol=0)
    ref = lti_piecewise_linear(*network_force_system(*geometry("lattice"), **SPEC), T_S,
                               F_S, t)
    assert rel_err(out[:, 2], ref) < 1e-7


@pytest.mark.parametrize("load, data, needle", [
    ('type = "table"\n', None, "missing key 'load.csv'"),
    ('type = "table"\ncsv = "p.csv"\namplitude = 1.0\n', "t,f\n0,1\n",
     "key 'load.amplitude' does not apply to a table load"),
    ('type = "table"\ncsv = "absent.csv"\n', None, "no such file"),
    ('type = "table"\ncsv = "p.csv"\n', "t,f\n0,1\n1,oops\n", "p.csv, line 3"),
    ('type = "table"\ncsv = "p.csv"\nkind = "spline"\n', "t,f\n0,1\n", "unknown kind"),
    ('type = "step"\ncsv = "p.csv"\n', "t,f\n0,1\n", "key 'load.csv' does not apply"),
])
def test_scene_file_table_load_errors(tmp_path, load, data, needle):
    if data is not None:
        (tmp_path / "p.csv").write_text(data)
    scene_file = tmp_path / "scene.toml"
    scene_file.write_text('scene = "custom"\n[network]\ntype = "device"\n[spectrum]\n'
                          '[load]\n' + load)
    r = subprocess.run([str(KELVINNET), "run", str(scene_file), "--quiet", "--out",
                        str(tmp_path / "o")], capture_output=True, text=True, cwd=tmp_path)
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert "Traceback" not in r.stderr and needle in r.stderr, r.stderr
    assert str(scene_file) in r.stderr


def test_scene_file_staircase_table_runs_as_the_python_scene(tmp_path):
    from kelvinnet.app.scenes import read_scene_file
    (tmp_path / "steps.csv").write_text("t,f\n" + "".join(f"{a},{b}\n" for a, b in
                                                          zip(T_S, F_S)))
    (tmp_path / "s.toml").write_text(
        'scene = "custom"\nt_end = 8.0\n[network]\ntype = "device"\n'
        '[spectrum]\ntaus = [0.5, 5.0]\ngamma0 = 0.4\ngammas = [0.35, 0.25]\nmodulus = 2.0\n'
        '[load]\ntype = "table"\ncsv = "steps.csv"\nkind = "previous"\n')
    scene = read_scene_file(tmp_path / "s.toml").custom.scene
    assert scene.load == kn.Table(T_S, F_S, kind="previous")
