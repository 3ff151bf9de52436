"""The embedded driver's set-up failing (the callbacks do not compile, a ctypes call
fails): "auto" runs the next path and says why in the stats; an explicit
``linsolver="embedded"`` is a ValueError naming the cause.  Never a numba or ctypes
exception."""

import ctypes

import numpy as np
import pytest
from numba.core.errors import TypingError

import kelvinnet as kn
from plain_load import PlainCosine
from kelvinnet.solvers.sundials import callbacks, embedded, entry


def _scene():
    return kn.Scene(kn.lattice(8, 8), kn.Prony.paper(), kn.OnOff(0.01, 0.0, 20.0), t_end=40.0)


def _broken_compile(*args, **kwargs):
    raise TypingError("Failed in nopython mode pipeline (step: nopython frontend)")


def _broken_ctypes(self, *args, **kwargs):
    raise ctypes.ArgumentError("argument 1: TypeError: wrong type")


@pytest.mark.parametrize("where, patch", [
    ("residual_callback", _broken_compile), ("compile_output_loop", _broken_compile)])
def test_a_compile_failure_falls_back_under_auto(monkeypatch, where, patch):
    scene = _scene()
    ref = kn.solve(scene, rtol=1e-7, linsolver="schur")
    assert kn.solve(scene, rtol=1e-7).stats.extra["linsolver"] == "embedded"  # unpatched
    monkeypatch.setattr(entry, where, patch)  # where the driver asks for its code
    sol = kn.solve(scene, rtol=1e-7)
    assert sol.stats.extra["linsolver"] == "schur"
    assert "TypingError" in sol.stats.extra["embedded_unavailable"]
    assert "compile" in sol.stats.extra["embedded_unavailable"]
    np.testing.assert_array_equal(sol.response, ref.response)  # the same path as asked
    with pytest.raises(ValueError, match="linsolver 'embedded'.*TypingError"):
        kn.solve(scene, rtol=1e-7, linsolver="embedded")


def test_a_ctypes_failure_in_the_set_up_falls_back_under_auto(monkeypatch):
    scene = _scene()
    monkeypatch.setattr(embedded.EmbeddedIDA, "_create_sundials_objects", _broken_ctypes)
    sol = kn.solve(scene, rtol=1e-7)
    assert sol.stats.extra["linsolver"] == "schur"
    assert "ArgumentError" in sol.stats.extra["embedded_unavailable"]
    with pytest.raises(ValueError, match="setting up the embedded driver failed"):
        kn.solve(scene, rtol=1e-7, linsolver="embedded")


def test_auto_says_why_it_did_not_run_the_embedded_driver():
    """A load whose pieces are plain callables (a user's own Load subclass) cannot be
    evaluated in the compiled callbacks: "auto" runs the Krylov path and says why, and
    the same cosine as a kn.Cosine runs embedded to the same result."""
    plain = kn.Scene(kn.lattice(8, 8), kn.Prony.paper(), PlainCosine(0.01, 0.2), t_end=10.0)
    sol = kn.solve(plain, rtol=1e-6)
    assert sol.stats.extra["linsolver"] == "schur"
    assert "formula the compiled callbacks cannot evaluate" in sol.stats.extra["embedded_unavailable"]
    with pytest.raises(ValueError, match="linsolver 'embedded' cannot run this scene: .*formula"):
        kn.solve(plain, rtol=1e-6, linsolver="embedded")
    known = kn.solve(kn.Scene(kn.lattice(8, 8), kn.Prony.paper(), kn.Cosine(0.01, 0.2),
                              t_end=10.0), rtol=1e-6)
    assert known.stats.extra["linsolver"] == "embedded"
    assert "embedded_unavailable" not in known.stats.extra
    np.testing.assert_allclose(known.response, sol.response, rtol=1e-12, atol=0)


def test_every_reason_the_embedded_driver_cannot_run_is_named():
    """A scene that misses the embedded driver on several counts (elastic materials with
    mass: no internal variables; and a load group whose pieces are plain callables) is
    told each of them, in stats.extra["embedded_unavailable"] (one string, the reasons
    joined by "; ") and in the error of linsolver="embedded"; its two materials, load
    groups and mass are no reason (the driver runs them); a scene with one reason gets
    that one alone."""
    net = kn.lattice(4, 4)
    soft = kn.Material(kn.Prony([], gamma0=1.0), modulus=0.5)
    stiff = kn.Material(kn.Prony([], gamma0=1.0), modulus=2.0)
    left = np.flatnonzero(net.positions[net.links].mean(axis=1)[:, 0] < 1.5)
    right = np.setdiff1d(np.arange(net.n_links), left)
    scene = kn.Scene(net, [(left, soft), (right, stiff)],
                     [kn.LoadGroup([12, 13], PlainCosine(0.01, 0.2)),
                      kn.LoadGroup([15], kn.Step(0.005), direction=(1.0, 0.0))],
                     t_end=4.0, mass=0.3)
    sol = kn.solve(scene, rtol=1e-6, t_eval=np.linspace(0.0, 4.0, 5))
    why = sol.stats.extra["embedded_unavailable"]
    assert isinstance(why, str)
    parts = why.split("; ")
    for needle in ("no internal variables",
                   "formula the compiled callbacks cannot evaluate (function"):
        assert sum(needle in p for p in parts) == 1, (needle, why)
    assert len(parts) == 2, why
    with pytest.raises(ValueError, match="(?s)cannot run this scene: .*internal.*formula"):
        kn.solve(scene, rtol=1e-6, linsolver="embedded")
    one = kn.Scene(net, kn.Prony([], gamma0=1.0), kn.Step(0.01), t_end=4.0, mass=0.3)
    assert kn.solve(one, rtol=1e-6, t_eval=[0.0, 4.0]).stats.extra["embedded_unavailable"] == (
        "the scene has no internal variables")
