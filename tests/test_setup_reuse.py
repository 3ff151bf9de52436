"""A scene solved again reuses its assembly (Assembly.shared) with the same results and
counts as a first solve; small set-ups leave their freed memory in the allocator."""

import numpy as np
import pytest

import kelvinnet as kn
from kelvinnet.assembly import Assembly, memory, system

FIELDS = ("response", "displacement", "strain", "stress", "reactions")


def small_scene(strain: str, control: str = "force") -> kn.Scene:
    amp = 0.02 if control == "force" else 0.01
    return kn.Scene(kn.lattice(5, 4), kn.Prony.paper(), kn.OnOff(amp, 0.0, 20.0),
                    strain=strain, control=control, t_end=40.0)


def counts(sol) -> tuple:
    st = sol.stats
    return (st.method, st.steps, st.residual_evals, st.jacobian_evals, st.factorizations,
            st.restarts, {k: v for k, v in st.extra.items()})


@pytest.mark.parametrize("atol", [None, 1e-9])
@pytest.mark.parametrize("linsolver", ["auto", "schur", "sparse"])
@pytest.mark.parametrize("strain,control", [("linear", "force"), ("green", "force"),
                                            ("linear", "displacement")])
def test_second_solve_equals_a_first_solve_of_an_equal_scene(strain, control, linsolver,
                                                              atol):
    """The reference is a first solve of another scene object built the same way (its
    own new assembly): every field and every counter equal, bit for bit, for the first
    and the repeated solve of one scene, also after another scene was solved between.
    (With ``atol`` given, the restart's Newton is the first to use the constant
    factorization on the sparse path and counts it.)"""
    t_eval = np.linspace(0.0, 40.0, 81)
    scene = small_scene(strain, control)
    opts = dict(rtol=1e-7, atol=atol, t_eval=t_eval, linsolver=linsolver)
    runs = [kn.solve(scene, **opts)]
    kn.solve(small_scene("green"), rtol=1e-5, t_eval=t_eval)  # another scene in between
    runs += [kn.solve(scene, **opts) for _ in range(2)]
    fresh = kn.solve(small_scene(strain, control), **opts)
    for sol in runs:
        assert counts(sol) == counts(fresh)
        for name in FIELDS:
            np.testing.assert_array_equal(getattr(sol, name), getattr(fresh, name))


def test_shared_assembly_reuses_the_scene_structure_and_not_across_scenes(monkeypatch):
    monkeypatch.setattr(system, "_shared", type(system._shared)())
    scene, other = small_scene("linear"), small_scene("linear")
    first = Assembly.shared(scene)
    lu = first.constant_tangent_lu
    again = Assembly.shared(scene)
    assert again is not first and again.scene is scene
    assert again._displacement_map is first._displacement_map
    assert again._factorizer is first._factorizer
    # held apart, so a solve's first use of it is counted as in a first solve
    assert "constant_tangent_lu" not in again.__dict__ and again.constant_tangent_lu is lu
    assert Assembly.shared(other)._displacement_map is not first._displacement_map
    # a cached property added to one copy is not seen by the kept one
    again.__dict__["_probe"] = 1
    assert "_probe" not in Assembly.shared(scene).__dict__


def test_shared_assemblies_are_bounded(monkeypatch):
    monkeypatch.setattr(system, "_shared", type(system._shared)())
    scenes = [small_scene("linear") for _ in range(system.SHARED_SCENES + 2)]
    for s in scenes:
        Assembly.shared(s)
    assert len(system._shared) == system.SHARED_SCENES
    kept = {id(a.scene) for a in system._shared.values()}
    assert kept == {id(s) for s in scenes[-system.SHARED_SCENES:]}
    monkeypatch.setattr(system, "SHARED_MAX_UNKNOWNS", 0)  # every scene "large"
    big = small_scene("linear")
    Assembly.shared(big)
    assert id(big) not in system._shared


def test_free_memory_released_only_after_a_large_set_up(monkeypatch):
    calls = []
    monkeypatch.setattr(memory, "_TRIM", lambda pad: calls.append(pad))
    memory.release_free_memory(memory.TRIM_MIN_BYTES - 1)
    assert calls == []
    memory.release_free_memory(memory.TRIM_MIN_BYTES)
    memory.release_free_memory()
    assert calls == [0, 0]


def test_tangents_at_rest_are_remembered_for_the_next_solve(monkeypatch):
    """Green strain: the next solve of a scene factorizes none of its first restart's
    tangents (from rest, the same iterates) and all of the later restart's; its
    results and counts are those of the first solve (the test above)."""
    monkeypatch.setattr(system, "_shared", type(system._shared)())
    made = []
    for name in ("factorize", "factorize_data"):  # of a scipy matrix, or of its data
        real = getattr(Assembly, name)
        monkeypatch.setattr(Assembly, name, lambda self, K, ldlt=False, real=real:
                            made.append(1) or real(self, K, ldlt))
    scene = small_scene("green")
    t_eval = np.linspace(0.0, 40.0, 81)
    per_solve = []
    for rtol in (1e-6, 1e-8):  # another tolerance: the same start from rest
        made.clear()
        sol = kn.solve(scene, rtol=rtol, t_eval=t_eval, linsolver="schur")
        per_solve.append(len(made) - sol.stats.extra["preconditioner_setups"])
    first_restart = 1 + 1  # at least one Newton iterate and the tolerance scales' tangent
    assert per_solve[1] <= per_solve[0] - first_restart
    memo = Assembly.shared(scene).tangent_memo
    assert 0 < len(memo) <= system.TANGENT_MEMO_SIZE
    assert all(not np.frombuffer(q).any() for _, q, _ in memo._items)


def test_restart_from_rest_is_remembered_for_the_next_solve(monkeypatch):
    """Green strain: the next solve of a scene takes its first restart (from rest) from
    the kept assembly, evaluating no equilibrium residual there, and its state equals
    one computed afresh on a new assembly bit for bit (counts and fields: the test
    above).  Affine links remember none (their one factorization is counted where a
    solve first uses it)."""
    monkeypatch.setattr(system, "_shared", type(system._shared)())
    from kelvinnet.solvers import ida

    starts, evaluated = [], []
    real_restart, real_residual = ida._restart, Assembly.equilibrium_residual

    def restart(asm, x, Q, piece, *args, **kwargs):
        before = len(evaluated)
        out = real_restart(asm, x, Q, piece, *args, **kwargs)
        starts.append((piece.start, len(evaluated) - before, out))
        return out

    monkeypatch.setattr(ida, "_restart", restart)
    monkeypatch.setattr(Assembly, "equilibrium_residual",
                        lambda self, *a: evaluated.append(1) or real_residual(self, *a))
    t_eval = np.linspace(0.0, 40.0, 81)
    scene = small_scene("green")
    for rtol in (1e-6, 1e-8):  # another tolerance: the same start from rest
        kn.solve(scene, rtol=rtol, t_eval=t_eval)
    (t0, n0, first), (t1, n1, _), (t2, n2, again), (t3, n3, _) = starts
    assert t0 == t2 == 0.0 and t1 == t3 == 20.0
    assert n0 > 0 and n2 == 0 and n3 > 0
    np.testing.assert_array_equal(again[0], first[0])
    np.testing.assert_array_equal(again[2], first[2])
    assert len(Assembly.shared(scene).restart_memo) == 1
    # a new assembly (no memo) computes the same state
    asm = Assembly(scene)
    piece = scene.load.pieces(scene.t_end)[0]
    atol = ida._atol_vector(asm, 1e-6, None)
    x, _, yp0, _ = real_restart(asm, np.zeros(asm.n_free), asm.q_zeros(), piece, 1e-6, atol,
                                ida.NewtonCounts())
    np.testing.assert_array_equal(x, first[0])
    np.testing.assert_array_equal(yp0, first[2])
    linear = small_scene("linear")
    kn.solve(linear, rtol=1e-6, t_eval=t_eval)
    kn.solve(linear, rtol=1e-6, t_eval=t_eval)
    assert len(Assembly.shared(linear).restart_memo) == 0


def test_tolerance_scales_are_remembered_with_the_zero_states_step(monkeypatch):
    """The next solve of a scene takes its tolerance scales, and the zero state's step
    that its first restart starts from, from the kept assembly without solving for them
    again; they equal those of a new assembly bit for bit."""
    monkeypatch.setattr(system, "_shared", type(system._shared)())
    from kelvinnet.solvers import common

    made = []
    real = common._tolerance_scales
    monkeypatch.setattr(common, "_tolerance_scales", lambda *a: made.append(1) or real(*a))
    scene = small_scene("green")
    for _ in range(2):
        asm = Assembly.shared(scene)
        u, q = common.tolerance_scales(asm, keep_step=True)
        step = asm.__dict__.pop(common.ZERO_STATE_STEP)
    assert len(made) == 1
    fresh = Assembly(scene)
    u0, q0 = real(fresh, True)
    step0 = fresh.__dict__[common.ZERO_STATE_STEP]
    assert u == u0
    np.testing.assert_array_equal(q, q0)
    assert step[0] == step0[0]
    np.testing.assert_array_equal(step[1], step0[1])
