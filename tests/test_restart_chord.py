"""The consistent restart for links whose tangent changes with the state: a chord Newton
that keeps its tangent while it contracts (against full Newton and the equilibrium
residual), the consistent rates by iterative refinement with the kept tangent (against a
fresh factorization, and its fallback), the tolerance scales' solve reused as the first
restart's first update, on the supernodal sparse Cholesky (3-D) and on the band (the
paper's 20 x 20 Green scene, M3), and whole solves on both against the full-Newton
restarts and against IDA at a tight tolerance."""

import dataclasses

import numpy as np
import pytest

import kelvinnet as kn
from kelvinnet.assembly import Assembly, factor
from kelvinnet.model.loads import Affine
from kelvinnet.solvers import ida
from kelvinnet.solvers.common import ZERO_STATE_STEP, tolerance_scales
from kelvinnet.solvers.newton import (NewtonCounts, damped_newton, equilibrium, stiffness,
                                      tangent_lu)


def _scene(n=5, amp=0.05, strain="green"):
    return kn.Scene(kn.lattice3d(n, n, n), kn.Prony.paper(), kn.OnOff(amp, 0.0, 40.0),
                    strain=strain, t_end=80.0)


@pytest.mark.parametrize("amp", [0.02, 0.1])
def test_chord_newton_matches_newton_with_fewer_factorizations(amp):
    """From the zero state to the loaded equilibrium (a large strain at 0.1): the chord
    iteration's displacements equal full Newton's to round-off, its residual is at the
    round-off of the link-force sums, and it factorizes fewer tangents."""
    asm = Assembly(_scene(amp=amp))
    Q, x0 = asm.q_zeros(), np.zeros(asm.n_free)
    full, chord = NewtonCounts(), NewtonCounts()
    xa = equilibrium(asm, x0, Q, amp, 0.0, full)
    xb = equilibrium(asm, x0, Q, amp, 0.0, chord, keep=0.1)
    print(full, chord)
    assert np.max(np.abs(xb - xa)) <= 1e-12 * np.max(np.abs(xa))
    R = asm.equilibrium_residual(xb, Q, amp)
    assert np.max(np.abs(R)) <= 1e-12 * asm.force_scale(amp)
    assert chord.factorizations < full.factorizations
    assert chord.iterations >= full.iterations


def test_chord_newton_refreshes_a_tangent_that_does_not_contract():
    """A kept tangent that is far off (the first factorization scaled by 4: updates a
    quarter of Newton's, contraction 0.75) is refactorized at the current iterate, and
    the iteration still converges to Newton's solution."""
    asm = Assembly(_scene(amp=0.05))
    Q, x0 = asm.q_zeros(), np.zeros(asm.n_free)
    made = []

    class Off:
        def __init__(self, lu, scale):
            self.lu, self.scale = lu, scale

        def solve(self, b):
            return self.lu.solve(b) * self.scale

    def factor(x):
        made.append(x.copy())
        return Off(tangent_lu(asm, x, Q, 0.05), 1.0 if len(made) > 1 else 0.25)

    def residual(x):
        return asm.equilibrium_residual(x, Q, 0.05)

    xa = equilibrium(asm, x0, Q, 0.05, 0.0)
    xb = damped_newton(residual, factor, x0, 0.0, tol=1e-13, scale=1e-300,
                       r_ref=asm.force_scale(0.05), counts=NewtonCounts(), max_iter=50,
                       keep=0.1)
    assert len(made) >= 2
    assert np.max(np.abs(xb - xa)) <= 1e-12 * np.max(np.abs(xa))


@pytest.mark.parametrize("keep", [-0.1, 1.0, np.nan])
def test_keep_out_of_range_is_refused(keep):
    with pytest.raises(ValueError, match="keep"):
        damped_newton(lambda x: x, lambda x: None, np.ones(2), 0.0, tol=1e-13, scale=1.0,
                      r_ref=1.0, counts=NewtonCounts(), max_iter=5, keep=keep)


def test_refined_rates_equal_a_fresh_factorization_and_fall_back():
    """``y'`` at the loaded equilibrium from the zero state's tangent by iterative
    refinement equals the one from a fresh factorization at ``x`` to round-off; with a
    tangent too far off to converge in the allowed steps (scaled by 2: contraction 1/2)
    it factorizes instead, and gives the same."""
    scene = _scene(amp=0.05)
    asm = Assembly(scene)
    piece = scene.load.pieces(scene.t_end)[0]
    Q = asm.q_zeros()
    x = equilibrium(asm, np.zeros(asm.n_free), Q, 0.05, 0.0)
    fresh = ida._consistent_rates(asm, x, Q, piece, 0.0)
    near = tangent_lu(asm, np.zeros(asm.n_free), Q, 0.05)
    refined = ida._consistent_rates(asm, x, Q, piece, 0.0, lu=near)
    scale = np.max(np.abs(fresh[: asm.n_free]))
    assert scale > 0
    assert np.max(np.abs(refined - fresh)) <= 1e-11 * scale

    class Half:
        def solve(self, b):
            return 0.5 * near.solve(b)

    assert ida._refined_solve(Half(), stiffness(asm, x, Q, 0.05), np.ones(asm.n_free)) is None
    fallback = ida._consistent_rates(asm, x, Q, piece, 0.0, lu=Half())
    assert np.max(np.abs(fallback - fresh)) <= 1e-11 * scale


def test_restart_keep_wherever_the_tangent_changes(monkeypatch):
    """The chord iteration for Green strain on the band and on the sparse Cholesky;
    Newton for affine links, whose one tangent is factorized once."""
    asm = Assembly(_scene(n=4))
    assert not asm._factorizer.sparse_cholesky
    assert ida.restart_keep(asm) == ida.RESTART_KEEP > 0.0
    assert ida.restart_keep(Assembly(_scene(n=4, strain="linear"))) == 0.0
    monkeypatch.setattr(factor, "BAND_FILL_LIMIT", 0.0)
    asm = Assembly(_scene(n=4))
    assert asm._factorizer.sparse_cholesky
    assert ida.restart_keep(asm) == ida.RESTART_KEEP
    assert ida.restart_keep(Assembly(_scene(n=4, strain="linear"))) == 0.0


def _m3():
    """The paper's 20 x 20 Green scene (``python -m benchmarks``' M3)."""
    return kn.Scene(kn.lattice(20, 20), kn.Prony.paper(), kn.OnOff(0.02, 0.0, 40.0),
                    strain="green", t_end=80.0)


@pytest.fixture(scope="module")
def m3_unloading_state():
    """M3's state where the load comes off (``t = 40``), as IDA reached it at rtol 1e-6:
    ``(scene, piece, x, Q)``."""
    scene, seen = _m3(), {}
    real = ida._restart

    def spy(asm, x, Q, piece, *args, **kwargs):
        if piece.start == 40.0:
            seen["state"] = (piece, x.copy(), Q.copy())
        return real(asm, x, Q, piece, *args, **kwargs)

    mp = pytest.MonkeyPatch()
    mp.setattr(ida, "_restart", spy)
    try:
        sol = kn.solve(scene, rtol=1e-6, t_eval=np.linspace(0.0, 80.0, 81))
    finally:
        mp.undo()
    assert sol.stats.extra["schur_factorization"] == "banded-cholesky"
    return (scene, *seen["state"])


def test_band_chord_restart_where_the_load_comes_off_matches_newton(m3_unloading_state):
    """On the band (M3 at t = 40, from the loaded state to the unloaded one): the chord
    iteration's displacements equal full Newton's to round-off, its residual is at the
    round-off of the link-force sums, it factorizes fewer tangents, and the rates refined
    with its tangent equal those from a fresh factorization at the converged state."""
    scene, piece, x0, Q = m3_unloading_state
    asm = Assembly(scene)
    assert not asm._factorizer.sparse_cholesky
    value = ida.load_at(piece, 40.0)
    full, chord = NewtonCounts(), NewtonCounts()
    xa = equilibrium(asm, x0, Q, value, 40.0, full)
    xb, lu, contraction = equilibrium(asm, x0, Q, value, 40.0, chord, keep=ida.RESTART_KEEP,
                                      return_tangent=True)
    print(full, chord)
    scale = np.max(np.abs(xa))
    assert np.max(np.abs(xb - x0)) > 0.1 * scale  # a large step: not a trivial restart
    assert np.max(np.abs(xb - xa)) <= 1e-12 * scale
    R = asm.equilibrium_residual(xb, Q, value)
    assert np.max(np.abs(R)) <= 1e-12 * asm.force_scale(0.02)  # the load that came off
    assert chord.factorizations < full.factorizations
    fresh = ida._consistent_rates(asm, xa, Q, piece, 40.0)
    refined = ida._consistent_rates(asm, xb, Q, piece, 40.0, lu=lu)
    rate_scale = np.max(np.abs(fresh[: asm.n_free]))
    assert rate_scale > 0
    assert np.max(np.abs(refined - fresh)) <= 1e-10 * rate_scale
    # the chord contracts by about 0.02 a step: refining y' would take about 8 steps
    assert 0.005 < contraction < 0.05
    assert not ida._refinement_pays(lu, contraction)


@pytest.mark.parametrize("rtol", [1e-6, 1e-8])
def test_m3_with_chord_restarts_takes_newtons_steps(monkeypatch, rtol):
    """M3 (the band) with chord restarts against the full-Newton restarts: the same
    steps and the same response to round-off (the restart states differ in their last
    bits), fewer factorizations, and within the tolerance of IDA with full-Newton
    restarts at rtol 1e-10."""
    t_eval = np.linspace(0.0, 80.0, 161)
    chord = kn.solve(_m3(), rtol=rtol, t_eval=t_eval)
    assert chord.stats.extra["schur_factorization"] == "banded-cholesky"
    monkeypatch.setattr(ida, "RESTART_KEEP", 0.0)
    newton = kn.solve(_m3(), rtol=rtol, t_eval=t_eval)
    ref = kn.solve(_m3(), rtol=1e-10, t_eval=t_eval).response
    print(chord.stats.steps, newton.stats.steps, chord.stats.factorizations,
          newton.stats.factorizations)
    assert chord.stats.steps == newton.stats.steps
    assert chord.stats.factorizations < newton.stats.factorizations
    scale = np.max(np.abs(ref))
    assert np.max(np.abs(chord.response - newton.response)) <= 1e-12 * scale
    assert np.max(np.abs(chord.response - ref)) <= 3 * rtol * scale  # 0.64-0.67 rtol


def test_tolerance_scales_solve_is_the_first_restarts_first_update(monkeypatch):
    """The linear response the tolerance scales solve for is the first restart's first
    Newton update (one factorization fewer), dropped after it; the restart's state is
    the one without it to round-off."""
    monkeypatch.setattr(factor, "BAND_FILL_LIMIT", 0.0)
    scene = _scene(n=4, amp=0.05)
    piece = scene.load.pieces(scene.t_end)[0]
    rtol, out = 1e-6, {}
    for reuse in (False, True):
        asm = Assembly(scene)
        tolerance_scales(asm, keep_step=reuse)
        assert (ZERO_STATE_STEP in asm.__dict__) == reuse
        counts = NewtonCounts()
        x, y0, yp0, h0 = ida._restart(asm, np.zeros(asm.n_free), asm.q_zeros(), piece, rtol,
                                      np.full(asm.n_y, 1e-9), counts)
        assert ZERO_STATE_STEP not in asm.__dict__
        out[reuse] = (x, yp0, counts.factorizations)
    assert out[True][2] == out[False][2] - 1
    assert np.max(np.abs(out[True][0] - out[False][0])) <= 1e-12 * np.max(np.abs(out[False][0]))
    assert np.max(np.abs(out[True][1] - out[False][1])) <= 1e-10 * np.max(np.abs(out[False][1]))


def test_solve_on_the_sparse_cholesky_with_chord_restarts(monkeypatch):
    """A 3-D green creep-recovery off the band everywhere: the chord restarts give the
    full-Newton restarts' solution (IDA's steps from states equal to round-off) and
    agree with IDA on the whole-system sparse Jacobian at rtol 1e-10."""
    monkeypatch.setattr(factor, "BAND_FILL_LIMIT", 0.0)
    scene = _scene(n=4, amp=0.05)
    t_eval = np.linspace(0.0, 80.0, 41)
    chord = kn.solve(scene, rtol=1e-6, t_eval=t_eval, linsolver="embedded")
    assert chord.stats.extra["schur_factorization"] == "compiled-cholesky"
    ref = kn.solve(scene, rtol=1e-10, t_eval=t_eval, linsolver="sparse").response
    monkeypatch.setattr(ida, "RESTART_KEEP", 0.0)
    newton = kn.solve(scene, rtol=1e-6, t_eval=t_eval, linsolver="embedded")
    print(chord.stats.steps, newton.stats.steps, chord.stats.factorizations,
          newton.stats.factorizations)
    assert chord.stats.factorizations < newton.stats.factorizations
    assert abs(chord.stats.steps - newton.stats.steps) <= 2
    scale = np.max(np.abs(ref))
    assert np.max(np.abs(chord.response - newton.response)) <= 1e-7 * scale
    assert np.max(np.abs(chord.response - ref)) <= 30 * 1e-6 * scale


class _LinearResidual:
    """``R(x; value) = K x - f value`` for a random positive definite ``K``: the
    instantaneous response to a jump in ``value`` is ``K^-1 f`` times the jump, whatever
    the state."""

    def __init__(self, n, rng):
        A = rng.standard_normal((n, n))
        self.K, self.f = A @ A.T + n * np.eye(n), rng.standard_normal(n)

    def equilibrium_residual(self, x, Q, value):
        return self.K @ x - self.f * value


def test_jump_guess_is_superposition_and_is_refused_when_it_does_not_help():
    """On a linear residual the guess from the last jump (0 -> 0.3 from rest) is the
    exact equilibrium after the next one (0.3 -> -0.5 from the state it reached), to
    round-off; a recorded jump that raises the residual is not taken; and a restart
    with nothing recorded starts where it is and records its residual."""
    rng = np.random.default_rng(11)
    asm = _LinearResidual(30, rng)
    exact = lambda v: np.linalg.solve(asm.K, asm.f * v)  # noqa: E731
    x1 = exact(0.3)
    jumps = {}
    assert ida._jump_guess(asm, np.zeros(30), None, 0.3, jumps) is not None
    assert "start" in jumps and "dx" not in jumps
    jumps["R0"], jumps["dx"] = jumps.pop("start"), x1  # what _restart records
    guess = ida._jump_guess(asm, x1, None, -0.5, jumps)
    assert np.max(np.abs(guess - exact(-0.5))) <= 1e-12 * np.max(np.abs(exact(-0.5)))
    jumps.pop("start")
    jumps["dx"] = -50.0 * x1  # a wrong jump: its start is worse than staying
    x = ida._jump_guess(asm, x1, None, -0.5, jumps)
    assert np.array_equal(x, x1)
    assert np.array_equal(ida._jump_guess(asm, x1, None, -0.5, jumps, guess=False), x1)


@pytest.mark.parametrize("where", ["sparse", "band"])
def test_jump_guess_keeps_the_steps_with_one_factorization_less(monkeypatch, where):
    """A green creep-recovery, 3-D on the sparse Cholesky or M3 on the band: the
    unloading restart started from the loading restart's jump takes the same IDA steps
    and gives the response to round-off of the restart started from the state before
    the jump, with one factorization fewer (the tangent factorized at the guess is kept
    to convergence)."""
    if where == "sparse":
        monkeypatch.setattr(factor, "BAND_FILL_LIMIT", 0.0)
        make, t_eval, kind = (lambda: _scene(n=5, amp=0.05)), np.linspace(0.0, 80.0, 41), \
            "compiled-cholesky"
    else:
        make, t_eval, kind = _m3, np.linspace(0.0, 80.0, 81), "banded-cholesky"
    guessed = kn.solve(make(), rtol=1e-6, t_eval=t_eval, linsolver="embedded")
    assert guessed.stats.extra["schur_factorization"] == kind
    seen = []

    def no_guess(asm, x, Q, value, jumps, guess=True, counts=None):
        seen.append(guess)
        return x

    monkeypatch.setattr(ida, "_jump_guess", no_guess)
    plain = kn.solve(make(), rtol=1e-6, t_eval=t_eval, linsolver="embedded")
    assert seen == [False, True]  # from rest: recorded only; at 40 s: guessed
    print(guessed.stats.factorizations, plain.stats.factorizations)
    assert guessed.stats.steps == plain.stats.steps
    assert guessed.stats.factorizations == plain.stats.factorizations - 1
    scale = np.max(np.abs(plain.response))
    assert np.max(np.abs(guessed.response - plain.response)) <= 1e-12 * scale


@pytest.mark.parametrize("band", [True, False])
def test_rates_are_refined_off_the_band_and_factorized_on_it(monkeypatch, band):
    """The consistent rates after a chord restart: iterative refinement with the kept
    tangent where a factorization costs many solves (the supernodal Cholesky, 3-D), a
    tangent factorized at the converged state on the band (M3), where that costs less
    than the refinement; the two agree to round-off (the tests above), and the band's
    factorization is counted."""
    if not band:
        monkeypatch.setattr(factor, "BAND_FILL_LIMIT", 0.0)
    refined = []
    real = ida._refined_solve
    monkeypatch.setattr(ida, "_refined_solve",
                        lambda *a: refined.append(1) or real(*a))
    scene = _m3() if band else _scene(n=4, amp=0.05)
    sol = kn.solve(scene, rtol=1e-6, t_eval=np.linspace(0.0, 80.0, 41), linsolver="embedded")
    kind = sol.stats.extra["schur_factorization"]
    assert kind == ("banded-cholesky" if band else "compiled-cholesky")
    assert len(refined) == (0 if band else 2)  # both restarts (from rest and at 40 s)


def test_a_small_jump_on_the_band_refines_the_rates(m3_unloading_state, monkeypatch):
    """M3's loaded state, the load lowered by 1 % instead of taken off: the chord's
    kept tangent is close, the refinement of ``y'`` pays (fewer steps than one band
    factorization costs) and gives the rates of a fresh factorization to round-off."""
    scene, piece, x0, Q = m3_unloading_state
    asm = Assembly(scene)
    lowered = Affine(40.0, 0.0198, 0.0)
    small = dataclasses.replace(piece, value=lowered, rate=lowered.rate)
    value = ida.load_at(small, 40.0)
    assert value == 0.0198
    refined = []
    real = ida._refined_solve
    monkeypatch.setattr(ida, "_refined_solve", lambda *a: refined.append(1) or real(*a))
    counts = NewtonCounts()
    x, yp = ida._equilibrium_and_rates(asm, x0, Q, small, value, ida.RESTART_KEEP, None,
                                       counts)
    assert refined == [1]
    fresh = ida._consistent_rates(asm, x, Q, small, 40.0)
    scale = np.max(np.abs(fresh[: asm.n_free]))
    assert np.max(np.abs(yp - fresh)) <= 1e-10 * scale
