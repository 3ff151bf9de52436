"""Moduli from time-domain runs and cycle energies against closed forms.

References are independent of the code under test: E', E'' from the Prony formulas;
the lattice's static compliance from a stiffness matrix assembled independently
(tests/references.py).
"""

import numpy as np
import pytest

import kelvinnet as kn
from kelvinnet.analysis.moduli import (complex_modulus, cycle_energy, harmonic_fit, last_cycle,
                                loop_area, measure_modulus)
from references import lattice_geometry, static_response

SPEC = kn.Prony.paper()
OMEGAS = np.logspace(-4, 1, 6)


def _dense_compliance(nx, ny):
    """Mean top displacement per unit force per top node, linear strain, K~ = 1."""
    return static_response(*lattice_geometry(nx, ny), 1.0)


@pytest.mark.parametrize("control", ["displacement", "force"])
def test_device_moduli_match_exact(control):
    for w in OMEGAS:
        scene = kn.Scene(kn.device(), SPEC, kn.Cosine(1.0, w), control=control,
                         t_end=4 * 2 * np.pi / w)
        r = measure_modulus(scene, rtol=1e-10)
        assert abs(r.storage / SPEC.storage(w) - 1) < 1e-6, (w, r)
        assert abs(r.loss / SPEC.loss(w) - 1) < 1e-6, (w, r)


def test_fit_without_transients_is_wrong():
    # The transient columns carry real information: a harmonic-only fit of the
    # same short window misses E'' by far more than the tolerance.
    w = 1e-2
    scene = kn.Scene(kn.device(), SPEC, kn.Cosine(1.0, w), control="displacement",
                     t_end=4 * 2 * np.pi / w)
    t = np.linspace(0, scene.t_end, 401)
    sol = kn.solve(scene, rtol=1e-10, t_eval=t)
    A, _, _ = harmonic_fit(sol.t, sol.response, w, np.zeros(0))
    assert abs(-A.imag / SPEC.loss(w) - 1) > 1e-3
    E, res = complex_modulus(scene, sol.t, sol.response)
    assert abs(E.imag / SPEC.loss(w) - 1) < 1e-6 and res < 1e-7


@pytest.mark.parametrize("control", ["force", "displacement"])
def test_lattice_loss_tangent_matches_device(control):
    nx = ny = 4
    c = _dense_compliance(nx, ny)
    for w in (1e-3, 1e-1, 3.0):
        scene = kn.Scene(kn.lattice(nx, ny), SPEC, kn.Cosine(1.0, w), control=control,
                         t_end=4 * 2 * np.pi / w)
        r = measure_modulus(scene, rtol=1e-10)
        tan = SPEC.loss(w) / SPEC.storage(w)
        assert abs(r.tan_delta / tan - 1) < 1e-6
        if control == "force":  # structural modulus = device modulus / (K~ c)
            assert abs(r.storage * c / SPEC.storage(w) - 1) < 1e-6
            assert abs(r.loss * c / SPEC.loss(w) - 1) < 1e-6


def _sinusoid_energy(net, w, F0, cycles, per_cycle):
    T = 2 * np.pi / w
    scene = kn.Scene(net, SPEC, kn.Cosine(F0, w), t_end=cycles * T)
    t = np.linspace(0.0, cycles * T, cycles * per_cycle + 1)
    sol = kn.solve(scene, rtol=1e-10, t_eval=t)
    idx = last_cycle(sol.t, T)
    n = net.loaded.size
    return (n * cycle_energy(sol.t[idx], sol.response[idx], scene.load),
            n * loop_area(sol.response[idx], sol.load[idx]))


def test_energy_per_cycle_device():
    # Slowest retardation time ~1.2e3 s: 12 periods of 6.3e3 s leave e^-60 of it.
    w, F0 = 1e-3, 0.7
    E = SPEC.storage(w) + 1j * SPEC.loss(w)
    U = F0 / abs(E)
    exact = np.pi * F0 * U * (SPEC.loss(w) / abs(E))
    W, area = _sinusoid_energy(kn.device(), w, F0, 12, 512)
    assert abs(W / exact - 1) < 1e-6
    # The polygon area is the trapezoid rule: O(h^2), (2 pi / 512)^2 / 6 = 2.5e-5.
    assert abs(area / exact - 1) < 5e-5


def test_energy_per_cycle_lattice():
    w, F0, nx = 1e-3, 0.3, 4
    c = _dense_compliance(nx, nx)
    E = SPEC.storage(w) + 1j * SPEC.loss(w)
    U = F0 * c / abs(E)  # mean top displacement amplitude (K~ = 1)
    exact = nx * np.pi * F0 * U * (SPEC.loss(w) / abs(E))
    W, _ = _sinusoid_energy(kn.lattice(nx, nx), w, F0, 12, 256)
    assert abs(W / exact - 1) < 1e-6


def test_loop_area_of_ellipse_orientation():
    th = np.linspace(0, 2 * np.pi, 2001)[:-1]
    u, F = 2 * np.cos(th - 0.3), 3 * np.cos(th)   # u lags F: dissipative
    assert loop_area(u, F) == pytest.approx(np.pi * 2 * 3 * np.sin(0.3), rel=1e-5)
    assert loop_area(u[::-1], F[::-1]) < 0


def test_bad_inputs():
    scene = kn.Scene(kn.device(), SPEC, kn.Step(1.0), t_end=1.0)
    with pytest.raises(ValueError, match="Cosine"):
        measure_modulus(scene)
    with pytest.raises(ValueError, match="complete cycle"):
        last_cycle(np.linspace(0, 1, 5), 2.0)
