"""The embedded driver under every load formula of ``kelvinnet.model.loads``.

The compiled load evaluation is checked against each piece's own numpy formula at many
times; the responses of a device and of a small linear-strain lattice, under force and
under prescribed displacement, against the exact solution of the linear
internal-variable system assembled in ``references.py`` (a matrix exponential with the
load's derivatives or its rotation as extra states) over a tolerance series; the
embedded driver against the ``"schur"`` path (the same steps, round-off apart) and the
``"sparse"`` path (the tolerance apart) on linear and Green strain.
"""

import math
from dataclasses import dataclass

import numpy as np
import pytest
from scipy.interpolate import PchipInterpolator

import kelvinnet as kn
from kelvinnet.model.loads import Harmonic, Load, PiecewiseCubic, _constant, _formula
from kelvinnet.solvers.sundials import callbacks as cb
from kelvinnet.solvers.sundials.embedded import set_load
from references import (DEVICE_GEOM, lattice_geometry, lti_cosine, lti_piecewise_polynomial,
                        network_displacement_system, network_force_system, rel_err)
from test_reliability import device_under_cosine_strain

SPEC = dict(taus=[0.5, 5.0], gamma0=0.4, gammas=[0.35, 0.25], modulus=2.0)
T_END = 10.0
EPS = np.finfo(float).eps
# Table samples: a jump at t_0 > 0, down through zero, a hold, back up.
T_S = np.array([0.5, 1.0, 2.0, 2.5, 4.0, 5.0])
F_S = np.array([0.3, 1.0, -0.5, -0.5, 0.8, 0.2])


def prony():
    return kn.Prony(SPEC["taus"], gamma0=SPEC["gamma0"], gammas=SPEC["gammas"],
                    modulus=SPEC["modulus"])


@dataclass(frozen=True)
class ShiftedSine(Load):
    """A user's own Load built from the package's formulas: ``offset + amplitude
    sin(omega t)`` from ``t_on`` on (a harmonic with a phase and an offset)."""

    amplitude: float
    omega: float
    offset: float
    t_on: float

    @property
    def time_scale(self) -> float:
        return 1.0 / self.omega

    def _pieces(self, t_end):
        sine = Harmonic(self.amplitude, self.omega, -math.pi / 2, self.offset)
        return [(0.0, *_constant(0.0)), (self.t_on, *_formula(sine))]

    @property
    def peak(self) -> float:
        return abs(self.amplitude) + abs(self.offset)


class CubicPieces(Load):
    """A user's own Load built from the package's formulas: the monotone cubic through
    ``(t, f)`` as one :class:`PiecewiseCubic` piece per sample interval, so that every
    sample is a breakpoint (as ``Table(kind="pchip")`` builds it, here written
    independently of it)."""

    def __init__(self, t, f) -> None:
        self.t, self.f = np.asarray(t, float), np.asarray(f, float)
        self.p = PchipInterpolator(self.t, self.f)
        self.amplitude = float(np.max(np.abs(self.f)))

    @property
    def time_scale(self) -> float:
        return float(np.min(np.diff(self.t))) / (2 * math.pi)

    def _pieces(self, t_end):
        x, c = self.p.x, self.p.c
        cubics = [(x[i], *_formula(PiecewiseCubic(x[i:i + 2], c[:, i:i + 1])))
                  for i in range(x.size - 1)]
        return [(0.0, *_constant(0.0)), *cubics, (x[-1], *_constant(float(self.f[-1])))]


# Each load with its exact description as polynomial segments (start, coefficients
# ascending in t - start), written from its definition, or None for a harmonic.
def _triangle_segments(slope, period, t_end):
    q, A = period / 4, slope * period / 4
    segs, k = [(0.0, [0.0, slope])], 0
    while (2 * k + 1) * q < t_end:
        sign = -1.0 if k % 2 == 0 else 1.0
        segs.append(((2 * k + 1) * q, [-sign * A, sign * slope]))
        k += 1
    return segs


def _table_segments(kind):
    if kind == "linear":
        slopes = np.diff(F_S) / np.diff(T_S)
        segs = [(t, [f, s]) for t, f, s in zip(T_S[:-1], F_S[:-1], slopes)]
    else:
        c = PchipInterpolator(T_S, F_S).c
        segs = [(t, c[::-1, i]) for i, t in enumerate(T_S[:-1])]
    return segs + [(T_S[-1], [F_S[-1]])]


LOADS = {
    "step": (kn.Step(0.7, 1.5), [(1.5, [0.7])]),
    "onoff": (kn.OnOff(0.7, 0.5, 4.0), [(0.5, [0.7]), (4.0, [0.0])]),
    "triangle": (kn.Triangle(0.4, 4.0), _triangle_segments(0.4, 4.0, T_END)),
    "table-linear": (kn.Table(T_S, F_S), _table_segments("linear")),
    "table-pchip": (kn.Table(T_S, F_S, kind="pchip"), _table_segments("pchip")),
    "cubic-pieces": (CubicPieces(T_S, F_S), _table_segments("pchip")),
    "cosine": (kn.Cosine(0.7, 1.3), None),
}


def exact(load_key, system, t):
    load, segments = LOADS[load_key]
    if segments is None:
        return lti_cosine(*system, load.amplitude, load.omega, t)
    starts = [s for s, _ in segments]
    return lti_piecewise_polynomial(*system, starts, [c for _, c in segments], t)


def t_eval():
    return np.unique(np.concatenate([np.linspace(0.0, T_END, 41), T_S]))


# -- the compiled load evaluation -------------------------------------------------------
def compiled_values(piece, t_local):
    """``load_value`` of the callbacks at local times, with the blocks the driver fills."""
    P, F = np.zeros(cb._NP, dtype=np.int64), np.zeros(cb._NFL)
    affine = piece.affine
    keep = set_load(P, F, None if affine else piece, *(affine or (0.0, 0.0)))
    out = np.array([cb.load_value(P, F, t) for t in t_local])
    del keep
    return out


@pytest.mark.parametrize("load", [
    kn.Cosine(2.5, 7.3), kn.Cosine(1e-3, 1e6), kn.Triangle(0.3, 2.0), kn.OnOff(1.0, 0.5, 2.0),
    kn.Step(-0.4, 0.25), kn.Table(T_S, F_S), kn.Table(T_S, F_S, kind="pchip"),
    kn.Table(np.sort(np.random.default_rng(3).uniform(0.0, 90.0, 400)),
             np.random.default_rng(4).normal(size=400), kind="pchip"),
    ShiftedSine(0.8, 2.1, 0.3, 0.7), CubicPieces(T_S, F_S)], ids=lambda load: repr(load)[:30])
def test_the_compiled_load_is_the_pieces_own_formula(load):
    """At 3000 local times per piece (its ends included, and the stop time of every
    piece, where IDA's last residual is taken): a harmonic within an ulp of numpy's
    cosine (libm's and numpy's may differ in the last bit), a cubic bit for bit
    (scipy's arithmetic), an affine piece within the rounding of ``start + t`` that the
    Python formula pays and the local-clock ``c0 + c1 t`` does not."""
    rng = np.random.default_rng(0)
    t_end = 100.0
    pieces = load.pieces(t_end)
    assert any(p.affine is None for p in pieces) == (load.time_scale < math.inf)
    for p in pieces:
        length = p.stop - p.start
        t_local = np.concatenate([[0.0, length], rng.uniform(0.0, length, 3000)])
        want = np.asarray(p.value(p.start + t_local), dtype=float)
        got = compiled_values(p, t_local)
        f = p.formula
        if f.kind == "cubic":
            np.testing.assert_array_equal(got, want)
        elif f.kind == "harmonic":
            assert np.max(np.abs(got - want)) <= 2 * EPS * (abs(f.amplitude) + abs(f.offset))
        else:
            bound = 4 * EPS * (np.abs(want) + abs(f.slope) * (p.start + t_local))
            assert np.all(np.abs(got - want) <= bound)


def test_a_piece_with_a_plain_callable_is_refused_by_set_load():
    from plain_load import PlainCosine

    (piece,) = PlainCosine(1.0, 1.0).pieces(5.0)
    assert piece.formula is None
    P, F = np.zeros(cb._NP, dtype=np.int64), np.zeros(cb._NFL)
    with pytest.raises(ValueError, match="piece"):
        set_load(P, F, piece, 0.0, 0.0)


@dataclass(frozen=True)
class DampedHarmonic(Harmonic):
    """A user's formula derived from a known one that computes something else."""

    def __call__(self, t):
        return np.exp(-np.asarray(t, dtype=float)) * super().__call__(t)


@dataclass(frozen=True)
class DampedCosine(Load):
    amplitude: float
    omega: float

    def _pieces(self, t_end):
        f = DampedHarmonic(self.amplitude, self.omega)
        return [(0.0, f, lambda t: np.zeros_like(np.asarray(t, dtype=float)))]


def test_a_subclass_of_a_known_formula_is_not_taken_for_it():
    """Only the package's own formula types run compiled: a subclass may compute
    something else, so ``"auto"`` falls back and says why."""
    scene = kn.Scene(kn.device(), prony(), DampedCosine(1.0, 1.0), t_end=2.0)
    sol = kn.solve(scene, rtol=1e-6, t_eval=[0.0, 1.0, 2.0])
    assert sol.stats.extra["linsolver"] == "sparse"
    assert "DampedHarmonic" in sol.stats.extra["embedded_unavailable"]


# -- every load on the embedded driver against exact responses ------------------------------
def geometry(net):
    return DEVICE_GEOM if net == "device" else lattice_geometry(3, 3)


def network(net):
    return kn.device() if net == "device" else kn.lattice(3, 3)


@pytest.mark.parametrize("load_key", list(LOADS))
@pytest.mark.parametrize("control", ["force", "displacement"])
@pytest.mark.parametrize("net", ["device", "lattice"])
def test_every_load_runs_embedded_and_converges_to_the_exact_response(net, control, load_key):
    """Over rtol 1e-5, 1e-7, 1e-9: the embedded driver runs (``"auto"`` chooses it and
    records no reason against it), its error against the exact response falls with
    every tightening, and stays within 100 rtol."""
    load = LOADS[load_key][0]
    scale = 1e-3 if control == "displacement" else 1.0
    if scale != 1.0:
        load = _scaled(load_key, scale)
    system_of = network_force_system if control == "force" else network_displacement_system
    t = t_eval()
    ref = scale * exact(load_key, system_of(*geometry(net), **SPEC), t)
    scene = kn.Scene(network(net), prony(), load, control=control, t_end=T_END)
    errors = []
    for rtol in (1e-5, 1e-7, 1e-9):
        sol = kn.solve(scene, rtol=rtol, t_eval=t)
        assert sol.stats.extra["linsolver"] == "embedded"
        assert "embedded_unavailable" not in sol.stats.extra
        errors.append(rel_err(sol.response, ref))
    print(f"{net} {control} {load_key}: errors {['%.1e' % e for e in errors]}")
    assert errors[0] > errors[1] > errors[2], errors
    assert all(e < 100 * r for e, r in zip(errors, (1e-5, 1e-7, 1e-9))), errors


def _scaled(load_key, s):
    """The same load times ``s`` (prescribed displacements of a few 1e-3)."""
    return {"step": lambda: kn.Step(0.7 * s, 1.5), "onoff": lambda: kn.OnOff(0.7 * s, 0.5, 4.0),
            "triangle": lambda: kn.Triangle(0.4 * s, 4.0),
            "table-linear": lambda: kn.Table(T_S, s * F_S),
            "table-pchip": lambda: kn.Table(T_S, s * F_S, kind="pchip"),
            "cubic-pieces": lambda: CubicPieces(T_S, s * F_S),
            "cosine": lambda: kn.Cosine(0.7 * s, 1.3)}[load_key]()


def test_a_device_under_a_prescribed_cosine_against_the_hereditary_integral():
    """The reaction of a device under ``u = A cos(w t)`` on the paper spectrum against
    the closed-form ``G(t)`` convolution (not a matrix exponential), rtol 1e-6 ... 1e-10."""
    spec, A, w = kn.Prony.paper(), 1e-3, 0.3
    t = np.linspace(0.0, 40.0, 201)
    ref = device_under_cosine_strain(spec, A, w, t)
    scene = kn.Scene(kn.device(), spec, kn.Cosine(A, w), control="displacement", t_end=40.0)
    errors = []
    for rtol in (1e-6, 1e-8, 1e-10):
        sol = kn.solve(scene, rtol=rtol, t_eval=t)
        assert sol.stats.extra["linsolver"] == "embedded"
        errors.append(rel_err(sol.response, ref))
    assert errors[0] > errors[1] > errors[2] and errors[2] < 1e-9, errors


# -- the embedded driver against the other paths --------------------------------------------
@pytest.mark.parametrize("strain", ["linear", "green"])
@pytest.mark.parametrize("control", ["force", "displacement"])
@pytest.mark.parametrize("load_key", ["cosine", "shifted-sine", "triangle", "cubic-pieces"])
def test_embedded_takes_the_schur_paths_steps_and_agrees_with_sparse(monkeypatch, load_key,
                                                                      control, strain):
    """The embedded driver integrates the same pieces from the same states with the
    same method as ``"schur"`` (the exact elimination for linear strain; for Green
    strain its "gmres" solve, GMRES preconditioned by the elimination, whose setup
    evaluates the load at IDA's time under displacement control): the steps agree (up
    to 1 %, for round-off flipping an error test, as in test_embedded.py) and every
    field to 10 rtol.  ``"sparse"`` solves its Newton systems differently and agrees to
    100 rtol, and so does the embedded driver's default direct solve for Green strain.
    (``Table(kind="pchip")`` builds the pieces of "cubic-pieces"; the exact references
    above run it.)"""
    from kelvinnet.solvers.sundials import embedded

    direct = None
    s = 0.01 if control == "force" else 1e-3
    load = {"shifted-sine": lambda: ShiftedSine(0.8 * s, 2.1, 0.3 * s, 0.7),
            "cubic-pieces": lambda: CubicPieces(T_S, s * F_S)}.get(
                load_key, lambda: _scaled(load_key, s))()
    scene = kn.Scene(kn.lattice(4, 4), kn.Prony.paper(), load, strain=strain,
                     control=control, t_end=T_END)
    t, rtol = t_eval(), 1e-9
    if strain != "linear":
        direct = kn.solve(scene, rtol=rtol, t_eval=t, linsolver="embedded")
        assert direct.stats.extra["embedded_linear_solver"] == "direct"
        monkeypatch.setattr(embedded, "NONAFFINE_SOLVER", "gmres")
    sols = {path: kn.solve(scene, rtol=rtol, t_eval=t, linsolver=path)
            for path in ("embedded", "schur", "sparse")}
    if direct is not None:
        assert rel_err(direct.response, sols["sparse"].response) <= 100 * rtol
    emb, schur = sols["embedded"], sols["schur"]
    assert emb.stats.extra["linsolver"] == "embedded"
    print(f"steps {emb.stats.steps} {schur.stats.steps}; against schur "
          f"{rel_err(emb.response, schur.response):.1e}, sparse "
          f"{rel_err(emb.response, sols['sparse'].response):.1e}")
    assert abs(emb.stats.steps - schur.stats.steps) <= 0.01 * schur.stats.steps + 1
    for name in ("response", "displacement", "strain", "stress"):
        assert rel_err(getattr(emb, name), getattr(schur, name)) <= 10 * rtol, name
    assert rel_err(emb.response, sols["sparse"].response) <= 100 * rtol


@dataclass(frozen=True)
class _CosineFromOne(Load):
    """Zero up to t = 1, then a harmonic: the first piece the loads' own cfunc evaluates
    comes after an affine one."""

    amplitude: float = 0.02

    @property
    def time_scale(self) -> float:
        return 0.5

    def _pieces(self, t_end):
        return [(0.0, *_constant(0.0)), (1.0, *_formula(Harmonic(self.amplitude, 2.0)))]


def test_the_loads_cfunc_is_requested_at_set_up_and_only_by_a_scene_that_needs_it(monkeypatch):
    """Affine loads never ask for the loads' own cfunc (its compile is what they save);
    a scene with a harmonic piece asks for it before IDA integrates its first piece,
    even when that piece is affine, so that no compile falls between two pieces."""
    from kelvinnet.solvers.sundials import embedded, entry

    events = []
    address, run_piece = entry.other_load_address, embedded.EmbeddedIDA.run_piece
    monkeypatch.setattr(entry, "other_load_address", lambda: events.append("load") or address())

    def running(self, *args, **kwargs):
        events.append("run")
        return run_piece(self, *args, **kwargs)

    monkeypatch.setattr(embedded.EmbeddedIDA, "run_piece", running)
    net = kn.lattice(3, 3)
    affine = kn.solve(kn.Scene(net, kn.Prony.paper(), kn.OnOff(0.02, 0.0, 1.0), t_end=2.0),
                      rtol=1e-6)
    assert affine.stats.extra["linsolver"] == "embedded"
    assert "run" in events and "load" not in events
    events.clear()
    late = kn.solve(kn.Scene(net, kn.Prony.paper(), _CosineFromOne(), t_end=2.0), rtol=1e-6)
    assert late.stats.extra["linsolver"] == "embedded"
    assert events[0] == "load" and "run" in events
