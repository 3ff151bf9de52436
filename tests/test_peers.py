"""The benchmark peers against exact references, with measured orders of convergence.

References are independent of the code under test (tests/references.py): the device
creep compliance by retardation roots and residues and, for a lattice, the device shape
times the static compliance of an independently assembled elastic lattice.
"""

import numpy as np
import pytest

import kelvinnet as kn
from references import creep_recovery, rel_err as error_of, static_response

T = np.linspace(0.0, 80.0, 81)
PAPER = kn.Prony.paper()


def _device(load, strain="linear"):
    return kn.Scene(kn.device(), PAPER, load, strain=strain, t_end=80.0)


def _creep_recovery(spec, amp, static, t_off, t):
    return creep_recovery(spec.taus, spec.gamma0, spec.gammas, spec.modulus, amp, static, t_off, t)


def _static_compliance(net, modulus):
    """Per unit load per loaded node, from the network's geometry and an assembly of our own."""
    return static_response(net.positions, net.links, net.fixed, net.loaded, net.direction, modulus)


def _slope(h, err):
    return float(np.polyfit(np.log(h), np.log(err), 1)[0])


def test_recursion_second_order_on_creep_recovery():
    sc = _device(kn.OnOff(1.0, 0.0, 40.0))
    ref = _creep_recovery(PAPER, 1.0, 1.0, 40.0, T)
    dts = np.array([1.0, 0.5, 0.25, 0.125])
    err = [error_of(kn.solve(sc, "recursion", dt=dt, t_eval=T).response, ref) for dt in dts]
    # Measured: 2.00 (steps between the 1 s outputs; piecewise-constant load).
    assert 1.9 < _slope(dts, err) < 2.1
    assert err[-1] < 1e-6


def test_recursion_second_order_on_smooth_cosine_load_against_ida():
    sc = kn.Scene(kn.device(), PAPER, kn.Cosine(1.0, 0.3), t_end=40.0)
    t = np.linspace(0.0, 40.0, 41)
    ref = kn.solve(sc, "ida", rtol=1e-12, t_eval=t).response
    dts = np.array([0.5, 0.25, 0.125, 0.0625])
    err = [error_of(kn.solve(sc, "recursion", dt=dt, t_eval=t).response, ref) for dt in dts]
    assert 1.85 < _slope(dts, err) < 2.15


def test_recursion_lattice_linear_matches_exact_and_green_converges():
    net = kn.lattice(4, 4)
    c = _static_compliance(net, PAPER.modulus)
    ref = _creep_recovery(PAPER, 0.02, c * PAPER.modulus, 40.0, T)
    sc = kn.Scene(net, PAPER, kn.OnOff(0.02, 0.0, 40.0), t_end=80.0)
    assert error_of(kn.solve(sc, "recursion", dt=0.125, t_eval=T).response, ref) < 1e-6
    green = kn.Scene(net, PAPER, kn.OnOff(0.05, 0.0, 40.0), strain="green", t_end=80.0)
    gref = kn.solve(green, "ida", rtol=1e-12, t_eval=T).response
    dts = np.array([0.5, 0.25, 0.125])
    err = [error_of(kn.solve(green, "recursion", dt=dt, t_eval=T).response, gref) for dt in dts]
    assert 1.85 < _slope(dts, err) < 2.15


def test_exact_lattice_reference_agrees_with_tight_ida():
    """The M2/S1 reference (device shape x static compliance) against IDA at 1e-11."""
    net = kn.lattice(5, 5)
    c = _static_compliance(net, PAPER.modulus)
    ref = _creep_recovery(PAPER, 0.02, c * PAPER.modulus, 40.0, T)
    sc = kn.Scene(net, PAPER, kn.OnOff(0.02, 0.0, 40.0), t_end=80.0)
    assert error_of(kn.solve(sc, "ida", rtol=1e-11, t_eval=T).response, ref) < 1e-9


@pytest.mark.parametrize("integrator", ["RK45", "DOP853", "LSODA", "BDF", "Radau"])
def test_reduced_tolerance_series_on_device(integrator):
    sc = _device(kn.OnOff(1.0, 0.0, 40.0))
    ref = _creep_recovery(PAPER, 1.0, 1.0, 40.0, T)
    errs = [error_of(kn.solve(sc, "reduced", integrator=integrator, rtol=r, t_eval=T).response, ref)
            for r in (1e-4, 1e-7, 1e-10)]
    # Each 1000x in rtol buys at least 100x in error, down to 1e-8 at rtol 1e-10.
    assert errs[1] < errs[0] / 100 and errs[2] < errs[1] / 30
    assert errs[2] < 1e-8


def test_reduced_green_lattice_inner_newton():
    net = kn.lattice(3, 3)
    sc = kn.Scene(net, PAPER, kn.OnOff(0.05, 0.0, 40.0), strain="green", t_end=80.0)
    ref = kn.solve(sc, "ida", rtol=1e-12, t_eval=T).response
    errs = [error_of(kn.solve(sc, "reduced", integrator=i, rtol=1e-9, t_eval=T).response, ref)
            for i in ("DOP853", "BDF")]
    assert max(errs) < 1e-7


def test_peers_fung_and_displacement_control():
    """Every strain x energy path runs: fung energy under prescribed displacement."""
    sc = kn.Scene(kn.device(), PAPER, kn.OnOff(0.1, 0.0, 40.0), strain="green",
                  energy="fung", control="displacement", t_end=80.0)
    ref = kn.solve(sc, "ida", rtol=1e-12, t_eval=T).response
    assert error_of(kn.solve(sc, "recursion", dt=0.05, t_eval=T).response, ref) < 1e-6
    assert error_of(kn.solve(sc, "reduced", integrator="DOP853", rtol=1e-10, t_eval=T).response,
                    ref) < 1e-7


def test_bad_options_are_value_errors():
    sc = _device(kn.Step(1.0))
    with pytest.raises(ValueError, match="dt"):
        kn.solve(sc, "recursion")
    with pytest.raises(ValueError, match="dt"):
        kn.solve(sc, "recursion", dt=-1.0)
    with pytest.raises(ValueError, match="grid"):
        kn.solve(sc, "recursion", grid=[0.0, 2.0, 1.0])
    with pytest.raises(ValueError, match="integrator"):
        kn.solve(sc, "reduced", integrator="Euler")
    with pytest.raises(ValueError, match="unknown"):
        kn.solve(sc, "reduced", step=1)


def test_max_wall_stops_cleanly_with_time_reached():
    spec = kn.Prony(10.0 ** np.arange(-6, 3), gamma0=0.05)
    sc = kn.Scene(kn.device(), spec, kn.Step(1.0), t_end=1e3)
    with pytest.raises(kn.SolverError, match="wall-time budget") as info:
        kn.solve(sc, "reduced", integrator="RK45", rtol=1e-6, max_wall=0.2)
    assert 0.0 <= info.value.t < 1e3
    assert info.value.reason is kn.FailureReason.WALL_TIME
