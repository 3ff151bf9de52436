"""Figures: the plotting functions take a Solution and draw its data; the hysteresis
figure's loop area equals the energy per cycle the run reports."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("matplotlib")

import kelvinnet as kn  # noqa: E402
from kelvinnet.app.figures import plot_loop, plot_response, plot_strain_map  # noqa: E402
from kelvinnet.app.scenes import PulseTriangle  # noqa: E402

KELVINNET = Path(sys.executable).with_name("kelvinnet")


def test_pulse_triangle_is_the_tension_only_triangle():
    s, T = 0.3, 4.0
    load = PulseTriangle(s, T)
    t = np.linspace(0.0, 3 * T, 1201)
    phase = np.mod(t, T)
    np.testing.assert_allclose(load(t), s * np.minimum(phase, T - phase), atol=1e-14)
    np.testing.assert_allclose(load.breakpoints(3 * T), T / 2 * np.arange(1, 6))
    assert load.amplitude == s * T / 2 and load(t).min() >= -1e-15
    for bad in ({"slope": 0.0, "period": 1.0}, {"slope": 1.0, "period": -1.0},
                {"slope": True, "period": 1.0}):
        with pytest.raises(ValueError, match="slope|period"):
            PulseTriangle(**bad)


@pytest.fixture(scope="module")
def cyclic():
    net = kn.lattice(3, 3)
    scene = kn.Scene(net, kn.Prony.paper(), PulseTriangle(0.05, 10.0), strain="green",
                     t_end=20.0)
    return net, kn.solve(scene, t_eval=np.linspace(0.0, 20.0, 81))


def test_plot_response_draws_the_solution_from_rest(cyclic):
    _, sol = cyclic
    ax = plot_response(sol, from_time=-2.0)
    x, y = ax.lines[0].get_data()
    assert x[0] == -2.0 and y[0] == 0.0 and y[1] == 0.0
    np.testing.assert_array_equal(x[2:], sol.t)
    np.testing.assert_array_equal(y[2:], sol.response)
    assert "displacement" in ax.get_ylabel() and "(s)" in ax.get_xlabel()
    with pytest.raises(ValueError, match="from_time"):
        plot_response(sol, from_time=1.0)
    with pytest.raises(ValueError, match="Solution"):
        plot_response(sol.response)


def test_plot_strain_map_at_any_output_time(cyclic):
    net, sol = cyclic
    ax = plot_strain_map(sol, net, time=5.1)
    k = int(np.argmin(np.abs(sol.t - 5.1)))
    lc = ax.collections[-1]
    np.testing.assert_array_equal(lc.get_array(), sol.strain[k])
    assert lc.get_clim() == (sol.strain[k].min(), sol.strain[k].max())
    assert lc.get_cmap().name == "viridis"
    segs = np.array(lc.get_segments())
    x = net.positions + sol.displacement[k]
    np.testing.assert_allclose(segs[:, 0], x[net.links[:, 0]])
    # Links above the node markers.
    assert lc.get_zorder() > ax.collections[0].get_zorder()
    with pytest.raises(ValueError, match="output range"):
        plot_strain_map(sol, net, time=25.0)
    with pytest.raises(ValueError, match="does not match"):
        plot_strain_map(sol, kn.lattice(4, 4))


def test_plot_loop_one_line_per_cycle(cyclic):
    _, sol = cyclic
    ax = plot_loop(sol, period=10.0)
    assert len(ax.lines) == 2
    u, f = ax.lines[1].get_data()
    m = sol.t >= 10.0 - 1e-9
    np.testing.assert_array_equal(u, sol.response[m])
    np.testing.assert_array_equal(f, sol.load[m])


def _shoelace(x, y):
    return 0.5 * np.sum(y * np.roll(x, -1) - np.roll(y, -1) * x)


def test_hysteresis_loop_area_equals_reported_energy(tmp_path):
    r = subprocess.run([str(KELVINNET), "run", "hysteresis", "--size", "4", "--quick",
                        "--cycles", "2", "--json", "--quiet", "--out", str(tmp_path)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    h = json.loads(r.stdout)["numbers"]
    t, F, u = np.loadtxt(tmp_path / "hysteresis.csv", delimiter=",", skiprows=1).T
    period = h["period_s"]
    last = t >= period - 1e-9 * period  # the last cycle as plotted: [period, 2 period]
    area = 4 * _shoelace(u[last], F[last])  # 4 top nodes
    # The reported energy is the work of the load from its exact rate (Simpson): an
    # independent quadrature of the same integral, agreeing to O(h^2).
    assert area == pytest.approx(h["energy_per_cycle"][-1], rel=1e-3)
    assert area == pytest.approx(h["loop_area"][-1], rel=1e-12)
    # Visibly a loop: its area is a sizeable fraction of its bounding box.
    box = 4 * (u[last].max() - u[last].min()) * (F[last].max() - F[last].min())
    assert area / box > 0.03
    assert (tmp_path / "fig3_hysteresis.png").stat().st_size > 0
