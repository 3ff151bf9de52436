"""Every output a solve returns is computed.  The buffers a solve stores its outputs
into, and the displacement array of its fields, are not cleared before they are
written (clearing them cost a pass over every output on the repeated small solves), so
a row or column left unwritten would hold whatever the memory held.  Here those arrays
start as NaN, on every method and path, and no NaN comes out."""

import numpy as np
import pytest

import kelvinnet as kn
from kelvinnet.assembly import memory, outputs, system


@pytest.fixture
def nan_first(monkeypatch):
    real = memory.output_array

    def output_array(shape, zero=True):
        a = real(shape, zero)
        if not zero:
            a[...] = np.nan
        return a

    monkeypatch.setattr(outputs, "output_array", output_array)
    monkeypatch.setattr(system, "output_array", output_array)


def _scene(strain="green", control="force", **kwargs):
    amp = 0.02 if control == "force" else 0.01
    spec = kwargs.pop("spec", kn.Prony.paper())
    return kn.Scene(kn.lattice(5, 4), spec, kn.OnOff(amp, 0.0, 20.0), strain=strain,
                    control=control, t_end=40.0, **kwargs)


CASES = [
    ("ida embedded, green", _scene(), {}),
    ("ida embedded, linear, displacement control", _scene("linear", "displacement"), {}),
    ("ida schur", _scene(), {"linsolver": "schur"}),
    ("ida sparse", _scene("linear"), {"linsolver": "sparse"}),
    ("ida, mass", _scene(mass=0.005, damping=0.001), {}),
    ("ida, elastic", _scene(spec=kn.Prony([], gamma0=1.0)), {}),
    ("reduced", _scene("linear"), {"method": "reduced"}),
    ("recursion", _scene("linear"), {"method": "recursion", "dt": 0.5}),
    ("volterra", _scene("linear"), {"method": "volterra", "dt": 0.5}),
]


@pytest.mark.parametrize("name, scene, options", CASES, ids=[c[0] for c in CASES])
@pytest.mark.parametrize("keep", ["all", "subset"])
def test_no_output_is_left_unwritten(nan_first, name, scene, options, keep):
    t_eval = np.linspace(0.0, 40.0, 33)  # breakpoints at 20 and 40 among them
    if keep == "subset":
        keep = kn.Keep(times=t_eval[::4], nodes=[0, 7, 19], links=[0, 5, 11])
    sol = kn.solve(scene, rtol=1e-6, t_eval=t_eval, keep=keep, **options)
    for field in ("response", "responses", "reactions", "displacement", "strain", "stress"):
        value = getattr(sol, field)
        if value is not None:
            assert np.all(np.isfinite(value)), field
