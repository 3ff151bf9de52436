"""SolveStats: one meaning per field on every method."""

import json

import numpy as np
import pytest

import kelvinnet as kn
from kelvinnet.assembly import Assembly

SCENE = kn.Scene(kn.lattice(3, 3), kn.Prony.paper(), kn.OnOff(0.01, 0.0, 1.0), t_end=2.0)
RUNS = [("ida", {"linsolver": "embedded"}, "ida/embedded"), ("ida", {"linsolver": "schur"}, "ida/schur"),
        ("ida", {"linsolver": "sparse"}, "ida/sparse"), ("volterra", {"dt": 0.1}, "volterra"),
        ("recursion", {"dt": 0.1}, "recursion"), ("reduced", {"integrator": "RK45"}, "reduced/RK45")]


@pytest.mark.parametrize("method, options, label", RUNS)
def test_every_field_means_the_same_on_every_method(method, options, label):
    asm = Assembly(SCENE)
    sol = kn.solve(SCENE, method, t_eval=np.linspace(0.0, 2.0, 5), **options)
    st = sol.stats
    assert isinstance(st, kn.SolveStats) and st.method == label
    # the size of the system each method integrates
    expected = {"volterra": asm.n_free, "reduced": asm.n_links * asm.N}.get(method, asm.n_y)
    assert st.unknowns == expected
    assert st.restarts == 1  # one breakpoint (the force comes off at t = 1)
    assert st.steps >= 2 and st.residual_evals >= 1 and st.factorizations >= 1
    assert 0.0 < st.wall_time < 600.0
    if method == "ida":
        assert st.extra["linsolver"] == options["linsolver"]


def test_fixed_steps_count_panels_of_positive_width():
    """dt = 0.1 on two pieces of length 1: ten steps each, whatever the method."""
    t = np.linspace(0.0, 2.0, 5)
    for method in ("volterra", "recursion"):
        assert kn.solve(SCENE, method, t_eval=t, dt=0.1).stats.steps == 20, method


def test_stats_are_saved_as_json(tmp_path):
    sol = kn.solve(SCENE, t_eval=np.linspace(0.0, 2.0, 5))
    npz, _ = sol.save(tmp_path / "run")
    back = kn.Solution.load_npz(npz)["stats"]
    assert back == json.loads(json.dumps(sol.stats.as_dict()))
    assert back["steps"] == sol.stats.steps and back["extra"]["linsolver"] == "embedded"


def test_a_static_scene_has_no_steps():
    elastic = kn.Scene(kn.lattice(3, 3), kn.Prony([1.0], gamma0=1.0, gammas=[0.0]),
                       kn.OnOff(0.01, 0.0, 1.0), strain="green", t_end=2.0)
    st = kn.solve(elastic, t_eval=np.linspace(0.0, 2.0, 5)).stats
    assert st.method == "ida/static" and st.steps == 0 and st.restarts == 1
    assert st.factorizations >= 5 and st.extra["static"] is True
