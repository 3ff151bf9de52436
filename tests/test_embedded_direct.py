"""The embedded driver's direct solve for non-affine links (modified Newton on the
refactorized block elimination, through IDA's direct-solver interface): the plain
variant against IDA on the whole-system sparse Jacobian (the same method), the default
one's accuracy over tolerance series against independent references, on and off the
band, in 2-D and 3-D, and what "auto" says it ran."""

import numpy as np
import pytest

import kelvinnet as kn
from kelvinnet.analysis.crosscheck import richardson
from kelvinnet.assembly import Assembly
from kelvinnet.solvers.sundials import embedded


def _creep(network, strain="green", energy="quadratic", amp=0.02, t_end=80.0):
    return kn.Scene(network, kn.Prony.paper(), kn.OnOff(amp, 0.0, t_end / 2), strain=strain,
                    energy=energy, t_end=t_end)


def _rel(a, ref):
    return float(np.max(np.abs(a - ref)) / np.max(np.abs(ref)))


@pytest.mark.parametrize("strain, energy, control", [("green", "quadratic", "force"),
                                                     ("green", "fung", "displacement"),
                                                     ("stretch", "fung", "force")])
def test_lagged_solve_takes_the_sparse_paths_steps(monkeypatch, strain, energy, control):
    """IDA's plain modified Newton on the elimination (setup at IDA's state and ``cj``,
    IDA's own refactorization rule and ``cj`` scaling) is what IDA does on "sparse" with
    the whole CSC Jacobian: the same steps, Newton iterations and setups up to round-off in two different exact
    solves flipping IDA's discrete decisions (measured: within 1.5 % in steps, 5 % in
    iterations, 3 setups), and the same fields to the tolerance.

    The counts follow the first restart's round-off: on green-fung-displacement,
    displacements perturbed by 1e-13 (relative) there moved the steps to 295-300
    (lagged) and 271-275 (sparse), and the chord restart's last bits to 335 and 297
    (two error-test failures more).  Both paths start from the same restart, which is
    not what this compares, so it is pinned to full Newton (272 and 276 steps)."""
    monkeypatch.setattr(embedded, "NONAFFINE_SOLVER", "lagged")
    from kelvinnet.solvers import ida
    monkeypatch.setattr(ida, "RESTART_KEEP", 0.0)
    amp = 0.02 if control == "force" else 0.01
    scene = kn.Scene(kn.lattice(12, 12), kn.Prony.paper(), kn.OnOff(amp, 0.0, 40.0),
                     control=control, strain=strain, energy=energy, t_end=80.0)
    t_eval = np.linspace(0.0, 80.0, 161)
    a = kn.solve(scene, rtol=1e-8, t_eval=t_eval, linsolver="embedded")
    b = kn.solve(scene, rtol=1e-8, t_eval=t_eval, linsolver="sparse")
    assert a.stats.extra["embedded_linear_solver"] == "lagged"
    assert a.stats.extra["direct_refreshes"] == 0
    print("steps", a.stats.steps, b.stats.steps, "evals", a.stats.residual_evals,
          b.stats.residual_evals, "setups", a.stats.factorizations, b.stats.factorizations)
    assert abs(a.stats.steps - b.stats.steps) <= 0.02 * b.stats.steps
    # residual evaluations are Newton iterations on both paths (no products); an
    # iteration count near IDA's convergence threshold flips more easily than a step
    assert abs(a.stats.residual_evals - b.stats.residual_evals) <= 0.06 * b.stats.residual_evals
    # both count the restarts' Newton factorizations beside IDA's setups
    assert abs(a.stats.factorizations - b.stats.factorizations) <= 0.1 * b.stats.factorizations
    # identical to round-off where no decision flipped (two of the three cases); else
    # two integrations at rtol 1e-8, the stress (a derivative of the displacements
    # through the law) the most sensitive field
    for name, within in (("response", 1e-7), ("displacement", 1e-7), ("stress", 1e-6)):
        x, y = getattr(a, name), getattr(b, name)
        print(name, np.max(np.abs(x - y)) / np.max(np.abs(y)))
        assert np.max(np.abs(x - y)) <= within * np.max(np.abs(y)), name


CASES = [
    ("banded-20x20-green", lambda: kn.lattice(20, 20), "green", "quadratic", 0.02, True),
    ("off-band-40x40-green", lambda: kn.lattice(40, 40), "green", "quadratic", 0.02, False),
    # a lattice this small is banded: the sparse L D L^T forced (PREFER_BAND off)
    ("off-band-3d-green-fung", lambda: kn.lattice3d(4, 4, 4), "green", "fung", 0.02, False),
    ("banded-12x12-stretch-large", lambda: kn.lattice(12, 12), "stretch", "fung", 0.1, True),
]


@pytest.mark.parametrize("name, network, strain, energy, amp, banded", CASES,
                         ids=[c[0] for c in CASES])
def test_direct_solve_converges_with_the_tolerance(monkeypatch, name, network, strain,
                                                   energy, amp, banded):
    """A tolerance series of the default direct solve against IDA on the whole-system
    sparse Jacobian at rtol 1e-11 (another linear solver and Newton matrix, and IDA's own
    refactorization rule): the error falls with rtol and stays within a small multiple
    of it, on the band and off it (where the compiled sparse L D L^T refactorizes)."""
    t_end = 8.0 if "40x40" in name else 80.0
    scene = _creep(network(), strain, energy, amp, t_end)
    asm = Assembly(scene)
    if "3d" in name:
        monkeypatch.setattr(embedded, "PREFER_BAND", False)
    assert embedded.banded_setup(asm) == banded
    t_eval = np.linspace(0.0, t_end, 81)
    ref = kn.solve(scene, rtol=1e-11, t_eval=t_eval, linsolver="sparse").response
    errors = []
    for rtol in (1e-5, 1e-7, 1e-9):
        sol = kn.solve(scene, rtol=rtol, t_eval=t_eval, linsolver="embedded")
        extra = sol.stats.extra
        assert extra["embedded_linear_solver"] == "direct"
        assert extra["schur_factorization"] == ("banded-cholesky" if banded else "compiled-cholesky")
        errors.append(_rel(sol.response, ref))
    print(name, errors)
    assert errors[0] > errors[1] > errors[2]
    for rtol, err in zip((1e-5, 1e-7, 1e-9), errors):
        assert err <= 30 * rtol


def test_direct_solve_against_richardson_volterra():
    """Green strain on a small lattice against Volterra's convolution at three step
    sizes, Richardson-extrapolated (no IDA, no Newton matrix; settled to far below the
    tolerances here): the error falls with rtol and stays within a small multiple of it."""
    scene = _creep(kn.lattice(5, 5), t_end=20.0)
    t_eval = np.linspace(0.0, 20.0, 41)
    runs = [kn.solve(scene, method="volterra", dt=dt, t_eval=t_eval).response
            for dt in (0.1, 0.05, 0.025)]
    rich = [richardson(runs[0], runs[1], 2.0), richardson(runs[1], runs[2], 2.0)]
    own = _rel(rich[0], rich[1])  # how far the reference itself is settled
    assert own < 1e-10
    errors = []
    for rtol in (1e-5, 1e-7, 1e-9):
        sol = kn.solve(scene, rtol=rtol, t_eval=t_eval, linsolver="embedded")
        assert sol.stats.extra["embedded_linear_solver"] == "direct"
        errors.append(_rel(sol.response, rich[1]))
    print("richardson change", own, "ida", errors)
    assert errors[0] > errors[1] > errors[2]
    for rtol, err in zip((1e-5, 1e-7, 1e-9), errors):
        assert err <= 30 * rtol


def test_auto_runs_the_direct_solve_and_says_so():
    """"auto" takes the embedded driver with the direct solve for green strain, on the
    band and off it, and the stats say which solve ran and how often it refactorized."""
    for network in (kn.lattice(8, 8), kn.lattice(40, 40)):
        sol = kn.solve(_creep(network, t_end=4.0), rtol=1e-6)
        extra = sol.stats.extra
        assert extra["linsolver"] == "embedded", extra
        assert extra["embedded_linear_solver"] == "direct"
        assert extra["linear_setups"] >= 2  # one per piece at least
        assert sol.stats.factorizations >= extra["linear_setups"]
    lin = kn.solve(_creep(kn.lattice(8, 8), strain="linear", t_end=4.0), rtol=1e-6)
    assert lin.stats.extra["embedded_linear_solver"] == "exact"


def test_unknown_nonaffine_solver_is_refused():
    scene = _creep(kn.lattice(3, 3), t_end=1.0)
    asm = Assembly(scene)
    from kelvinnet.solvers.schur import SchurPreconditioner

    with pytest.raises(ValueError, match="nonaffine"):
        embedded.EmbeddedIDA(asm, SchurPreconditioner(asm), 1e-6, np.full(asm.n_y, 1e-8),
                             nonaffine="newton")
