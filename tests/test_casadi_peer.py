"""The benchmark's CasADi IDAS peer (an optional dependency: skipped without casadi)
against the exact lattice reference, and the package's independence from it."""

import subprocess
import sys

import numpy as np
import pytest

import kelvinnet as kn
from benchmarks.references import creep_recovery, elastic_lattice, error_of


def test_the_package_never_imports_casadi():
    code = "import sys, kelvinnet; sys.exit(1 if 'casadi' in sys.modules else 0)"
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


@pytest.fixture
def peer_class():
    pytest.importorskip("casadi")
    from benchmarks.casadi_peer import CasadiPeer
    return CasadiPeer


def _m2(n):
    spec = kn.Prony.paper()
    net = kn.lattice(n, n)
    scene = kn.Scene(net, spec, kn.OnOff(0.02, 0.0, 40.0), t_end=80.0)
    t = np.linspace(0.0, 80.0, 401)
    c, _ = elastic_lattice(net, spec.modulus)
    return scene, t, creep_recovery(spec, 0.02, c, 40.0, t)


@pytest.mark.parametrize("rtol", [1e-5, 1e-8])
def test_casadi_agrees_with_the_exact_lattice_reference(peer_class, rtol):
    """M2 on a 4 x 4 lattice: the peer's own DAE (built from positions and links, not from
    the package's assembly) reaches the exact creep-recovery to a small multiple of rtol,
    and its error falls with rtol (a wrong load jump, sign or output time would not)."""
    scene, t, exact = _m2(4)
    res = peer_class(scene, t, rtol).solve()
    err = error_of(res.response, exact)
    assert err < 100 * rtol
    assert res.build_time > 0 and res.solve_time > 0 and res.stats.steps > 0


def test_casadi_green_strain_agrees_with_ida(peer_class):
    """Green strain (nonlinear link forces): CasADi at rtol 1e-9 against IDA at 1e-12
    on the whole-system sparse path."""
    scene = kn.Scene(kn.lattice(4, 4), kn.Prony.paper(), kn.OnOff(0.2, 0.0, 40.0),
                     strain="green", t_end=80.0)
    t = np.linspace(0.0, 80.0, 161)
    ref = kn.solve(scene, "ida", rtol=1e-12, t_eval=t, linsolver="sparse").response
    lin = kn.solve(kn.Scene(scene.net, scene.spec, scene.load, t_end=80.0), "ida",
                   rtol=1e-12, t_eval=t, linsolver="sparse").response
    assert error_of(lin, ref) > 1e-4  # the load is large enough for green strain to matter
    res = peer_class(scene, t, 1e-9).solve()
    assert error_of(res.response, ref) < 1e-7


def test_casadi_peer_refuses_what_it_cannot_run(peer_class):
    scene = kn.Scene(kn.lattice(3, 3), kn.Prony.paper(), kn.Cosine(0.01, 1.0), t_end=10.0)
    with pytest.raises(ValueError, match="load"):
        peer_class(scene, np.linspace(0.0, 10.0, 11), 1e-6)
