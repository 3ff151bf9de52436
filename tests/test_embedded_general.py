"""The embedded IDA driver on the general model: several materials (one compiled link
loop per block) and load groups (one load value per group, mixed control).

The references are the independent ones of test_materials.py, test_load_groups.py and
test_combined.py (networks assembled there with numpy from positions and links,
integrated by the matrix exponential), reused here: the embedded driver must reach them
over a tolerance series, take about the steps the Krylov path takes, and leave the
compiled callbacks' Newton-matrix inverse exact against the CSC Jacobian.
"""

import ctypes as C

import numpy as np
import pytest

import kelvinnet as kn
from kelvinnet.assembly import Assembly
from kelvinnet.solvers.schur import SchurPreconditioner
from kelvinnet.solvers.sundials import binding as sundials

from test_materials import PAPER, SOFT, reference_response, two_material_scene

try:
    sundials.load()
except sundials.SundialsUnavailable as exc:  # pragma: no cover - the wheel ships them
    pytest.skip(f"no usable SUNDIALS libraries: {exc}", allow_module_level=True)


def _rel(a, b):
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


def _same_steps(a, b, share=0.02):
    assert a.stats.extra["linsolver"] == "embedded" and b.stats.extra["linsolver"] == "schur"
    assert abs(a.stats.steps - b.stats.steps) <= share * b.stats.steps, (a.stats.steps,
                                                                          b.stats.steps)


# -- several materials ------------------------------------------------------------------
@pytest.fixture(scope="module")
def two_materials():
    scene = two_material_scene(kn.lattice(6, 6))
    t = np.linspace(0.0, 30.0, 31)
    ref, _ = reference_response(scene, 0.02, 12.0, t)
    return scene, t, ref


def test_two_materials_embedded_tolerance_series_reaches_the_independent_assembly(
        two_materials):
    """Arms that differ between the blocks: beta(cj) per link, the Schur complement
    refactorized at each setup.  The error falls with rtol and stays within a small
    multiple of it; the steps are the Krylov path's."""
    scene, t, ref = two_materials
    errs = []
    for rtol in (1e-6, 1e-8, 1e-9):
        a = kn.solve(scene, rtol=rtol, t_eval=t, linsolver="embedded")
        b = kn.solve(scene, rtol=rtol, t_eval=t, linsolver="schur")
        _same_steps(a, b)
        assert a.stats.extra["preconditioner_setups"] > 0  # refactorizing
        errs.append(_rel(a.response, ref))
        assert errs[-1] <= 10 * rtol, (rtol, errs[-1])
        assert _rel(a.displacement, b.displacement) <= 100 * rtol
    assert errs[0] > errs[1] > errs[2]


def test_auto_runs_two_materials_embedded(two_materials):
    scene, t, ref = two_materials
    sol = kn.solve(scene, rtol=1e-9, t_eval=t)
    assert sol.stats.method == "ida/embedded"
    assert "embedded_unavailable" not in sol.stats.extra
    assert _rel(sol.response, ref) <= 1e-8


def test_shared_arms_affine_blocks_factorize_once():
    """Same spectrum in both blocks, linear strain: the matrix-embedded mode, exact at
    every cj from one factorization of K_xx (no setup at all)."""
    scene = two_material_scene(kn.lattice(6, 6), mat_a=kn.Material(PAPER, modulus=1.0),
                               mat_b=kn.Material(PAPER, modulus=3.0))
    t = np.linspace(0.0, 30.0, 31)
    ref, _ = reference_response(scene, 0.02, 12.0, t)
    assert SchurPreconditioner(Assembly(scene)).exact_for_any_cj
    errs = []
    for rtol in (1e-6, 1e-8, 1e-10):
        a = kn.solve(scene, rtol=rtol, t_eval=t, linsolver="embedded")
        b = kn.solve(scene, rtol=rtol, t_eval=t, linsolver="schur")
        _same_steps(a, b)
        assert a.stats.extra["preconditioner_setups"] == 0 and a.stats.extra["linear_iterations"] == 0
        errs.append(_rel(a.response, ref))
        assert errs[-1] <= 10 * rtol, (rtol, errs[-1])
    assert errs[0] > errs[1] > errs[2]


@pytest.mark.parametrize("dims", [(8, 7), (3, 3, 3)], ids=["2d", "3d"])
def test_green_fung_blocks_and_an_elastic_block_take_the_krylov_paths_steps(dims):
    """Non-affine links in two laws (green strain, a Fung energy in one), and a third
    material with no arm (a block without internal variables): every field agrees with
    the Krylov path to the accuracy asked for, in about its steps."""
    net = kn.lattice(*dims) if len(dims) == 2 else kn.lattice3d(*dims)
    mid = net.positions[net.links].mean(axis=1)[:, 0]
    lo, hi = np.quantile(mid, [0.33, 0.66])
    mats = [(mid < lo, kn.Material(PAPER, modulus=1.0, energy="fung", b=3.0)),
            ((mid >= lo) & (mid < hi), kn.Material(SOFT, modulus=2.0)),
            (mid >= hi, kn.Material(kn.Prony([], gamma0=1.0), modulus=0.7))]
    scene = kn.Scene(net, mats, kn.OnOff(0.1, 0.0, 8.0), strain="green", t_end=16.0)
    assert sorted(b.N for b in Assembly(scene).blocks) == [0, 2, 6]
    t = np.linspace(0.0, 16.0, 33)
    a = kn.solve(scene, rtol=1e-8, t_eval=t, linsolver="embedded")
    b = kn.solve(scene, rtol=1e-8, t_eval=t, linsolver="schur")
    _same_steps(a, b)
    assert np.max(np.abs(a.response)) > 1e-2
    for name in ("response", "displacement", "strain", "stress", "reactions"):
        assert _rel(getattr(a, name), getattr(b, name)) <= 1e-6, name


@pytest.mark.parametrize("strain", ["linear", "green"])
def test_block_callbacks_invert_the_newton_matrix(strain):
    """After the compiled setup at ``(y, cj)`` the compiled solve applies the inverse of
    the CSC Newton matrix ``dR/dy + cj dR/dy'`` (assembled by the Python path, which
    test_materials.py checks against finite differences), and the compiled residual is
    the Python one."""
    scene = two_material_scene(kn.lattice(6, 5), strain=strain, load=kn.Step(0.02))
    asm = Assembly(scene)
    pre = SchurPreconditioner(asm)
    assert not pre.exact_for_any_cj
    from kelvinnet.solvers.sundials import callbacks, embedded
    rng = np.random.default_rng(8)
    lib = sundials.load()
    with embedded.EmbeddedIDA(asm, pre, 1e-8, np.full(asm.n_y, 1e-10)) as ida:
        residual, psetup, psolve, _ = ida._callbacks
        rv, zv, out = (lib.nvec.N_VNew_Serial(asm.n_y, ida.ctx) for _ in range(3))
        try:
            ida.floats[callbacks._C0], ida.floats[callbacks._C1] = 0.02, 0.0
            ud = C.c_void_p(ida.P.ctypes.data)
            for cj in (0.01, 3.0, 400.0):
                y = np.concatenate([0.006 * rng.standard_normal(asm.n_free),
                                    2e-4 * rng.standard_normal(asm.n_q)])
                yp = rng.standard_normal(asm.n_y)
                ida.y[:], ida.ydot[:] = y, yp
                assert residual.ctypes(0.0, ida.yy, ida.yp, out, ud) == 0
                R = np.empty(asm.n_y)
                asm.residual(y, yp, 0.02, R)
                assert np.max(np.abs(ida._view(out) - R)) <= 1e-14 * np.max(np.abs(R))
                assert psetup.ctypes(0.0, ida.yy, ida.yp, ida.yp, cj, ud) == 0
                r = rng.standard_normal(asm.n_y)
                ida._view(rv)[:] = r
                assert psolve.ctypes(0.0, ida.yy, ida.yp, ida.yp, rv, zv, cj, 0.0, ud) == 0
                J = asm.jacobian(y, cj, 0.02)
                assert np.max(np.abs(J @ ida._view(zv) - r)) <= 1e-10 * np.max(np.abs(r)), cj
        finally:
            for v in (rv, zv, out):
                lib.core.N_VDestroy(v)


# -- load groups ------------------------------------------------------------------------
@pytest.fixture(scope="module")
def groups_case():
    import test_load_groups as tg
    t = np.linspace(0.0, tg.T_END, 61)
    return tg, (t, tg.reference(t))


def test_group_piece_affine_is_its_value_at_the_piece_start(groups_case):
    """A group whose own affine piece started before the combined piece: the combined
    piece's (value(start), slope) is the groups' values at *its* start."""
    tg, _ = groups_case
    pieces = tg._scene().load.pieces(tg.T_END)
    assert len(pieces) > 3
    for p in pieces:
        v0, slope = p.affine
        assert np.array_equal(v0, p.value(p.start))
        assert np.allclose(p.value(p.start + 0.01), v0 + 0.01 * slope, rtol=0, atol=1e-15)


def test_mixed_groups_embedded_tolerance_series_reaches_the_independent_reference(
        groups_case):
    """Two force groups and two displacement groups (one per-node vector of length 2):
    displacements, reactions and each group's response against the matrix exponential,
    the error falling with rtol, in the Krylov path's steps."""
    tg, ref = groups_case
    t, (U, held_dofs, R, F) = ref
    errs = []
    for rtol in (1e-7, 1e-9, 1e-11):
        a = kn.solve(tg._scene(), rtol=rtol, t_eval=t, linsolver="embedded")
        b = kn.solve(tg._scene(), rtol=rtol, t_eval=t, linsolver="schur")
        _same_steps(a, b)
        assert a.load.shape == (t.size, 4)
        errs.append(max(_rel(a.displacement.reshape(t.size, -1), U), _rel(a.reactions, R)))
        assert errs[-1] <= 10 * rtol, (rtol, errs[-1])
    assert errs[0] > errs[1] > errs[2]
    tg._check_against_reference(a, ref, 1e-9)


def test_auto_runs_load_groups_embedded(groups_case):
    tg, ref = groups_case
    sol = kn.solve(tg._scene(), rtol=1e-11, t_eval=ref[0])
    assert sol.stats.method == "ida/embedded"
    assert "embedded_unavailable" not in sol.stats.extra
    tg._check_against_reference(sol, ref, 1e-8)


def test_materials_and_groups_embedded_match_the_matrix_exponential():
    """Two materials (different arms) with a force group and two displacement groups:
    the massless reference of test_combined.py."""
    import test_combined as tc
    t = np.linspace(0.0, tc.T_END, 61)
    ref = tc.reference(t, None, None)
    errs = []
    for rtol in (1e-7, 1e-9, 1e-11):
        a = kn.solve(tc.combined_scene(mass=False), rtol=rtol, t_eval=t, linsolver="embedded")
        b = kn.solve(tc.combined_scene(mass=False), rtol=rtol, t_eval=t, linsolver="schur")
        _same_steps(a, b, share=0.03)  # 602 against 588 at 1e-11
        errs.append(tc._rel(a.displacement.reshape(t.size, -1), ref[0]))
        assert errs[-1] <= 10 * rtol, (rtol, errs[-1])
    assert errs[0] > errs[1] > errs[2]
    tc.check_fields(a, ref, 1e-9, velocity=False)
    assert kn.solve(tc.combined_scene(mass=False), rtol=1e-6, t_eval=t).stats.method == \
        "ida/embedded"


@pytest.mark.parametrize("strain", ["linear", "green"])
def test_groups_of_every_compiled_formula_take_the_krylov_paths_steps(monkeypatch, strain):
    """A cosine force group, a pchip-tabulated displacement group and an affine one,
    each evaluated by its own compiled formula: the Krylov path's steps and fields.
    Green strain runs the embedded GMRES here, the Krylov path's own linear solve, so
    that the steps compare; the default direct solve's fields are checked against the
    same Krylov solution to the tolerance."""
    from kelvinnet.solvers.sundials import embedded
    net = kn.lattice(6, 6)
    top = np.flatnonzero(net.positions[:, 1] == net.positions[:, 1].max())
    right = np.flatnonzero((net.positions[:, 0] == net.positions[:, 0].max())
                           & (net.positions[:, 1] > 0) & (net.positions[:, 1] < 5))
    groups = [kn.LoadGroup(top[:3], kn.Cosine(0.05, 1.3), direction=(0.0, 1.0)),
              kn.LoadGroup(right, kn.Table([0.0, 1.0, 3.0, 6.0], [0.0, 0.01, -0.005, 0.0],
                                           kind="pchip"),
                           direction=(1.0, 0.0), control="displacement"),
              kn.LoadGroup(top[3:], kn.OnOff(0.04, 1.0, 4.0), direction=(0.0, -1.0))]
    scene = kn.Scene(net, PAPER, groups, strain=strain, t_end=8.0)
    t = np.linspace(0.0, 8.0, 81)
    b = kn.solve(scene, rtol=1e-8, t_eval=t, linsolver="schur")
    if strain == "green":
        direct = kn.solve(scene, rtol=1e-8, t_eval=t, linsolver="embedded")
        assert direct.stats.extra["embedded_linear_solver"] == "direct"
        for name in ("responses", "displacement", "reactions"):
            assert _rel(getattr(direct, name), getattr(b, name)) <= 1e-6, name
        monkeypatch.setattr(embedded, "NONAFFINE_SOLVER", "gmres")
    a = kn.solve(scene, rtol=1e-8, t_eval=t, linsolver="embedded")
    _same_steps(a, b)
    assert np.max(np.abs(a.responses), axis=0).min() > 1e-3  # every group moves
    for name in ("responses", "displacement", "strain", "stress", "reactions"):
        assert _rel(getattr(a, name), getattr(b, name)) <= 1e-6, name


# -- the Stepper on load groups -----------------------------------------------------------
def _group_frames(tg, t):
    """Frames between the outputs, each group's load linear over the frame (its value
    at the frame's two ends, from the written-out affine histories)."""
    tt = np.round(t, 12)
    for i in range(t.size - 1):
        s0, s1 = tt[i], tt[i + 1]
        load = {}
        for g, h in enumerate(tg.HISTORIES):
            start, v, slope = [p for p in h if p[0] <= s0][-1]
            load[g] = (v + slope * (s0 - start), v + slope * (s1 - start))
        yield i + 1, s1 - s0, load


@pytest.mark.parametrize("linsolver", ["embedded", "schur"])
def test_stepper_with_load_groups_reaches_the_independent_reference(groups_case, linsolver):
    """Frames of 0.1 s with every group's load given per frame (jumps where a history
    jumps): the stepped displacements and group-0 response against the matrix
    exponential at every frame end (but the three jump times, where a frame ends on the
    left limit and the reference gives the right one), over a tolerance series."""
    tg, (t, (U, _, _, _)) = groups_case
    scale = np.max(np.abs(U))
    jumps = {0.5, 2.5, 4.0}
    errs = []
    for rtol in (1e-6, 1e-8, 1e-10):
        with kn.Stepper(tg._scene(), rtol=rtol, linsolver=linsolver) as st:
            assert st.path == linsolver and st.embedded_unavailable is None
            err = 0.0
            for i, dt, load in _group_frames(tg, t):
                s = st.advance(dt, load=load)
                assert s.load.shape == (4,) and s.responses.shape == (4,)
                if round(t[i], 12) in jumps:
                    continue
                err = max(err, np.max(np.abs(s.displacement.reshape(-1) - U[i])),
                          abs(s.response - U[i, [41, 43, 45]].mean()))
            assert st.restarts >= 4  # the first frame and the three jumps
        errs.append(err / scale)
        assert errs[-1] <= 10 * rtol, (rtol, errs[-1])
    assert errs[0] > errs[1] > errs[2]


def test_stepper_with_load_groups_holds_unnamed_groups_and_refuses_bad_loads(groups_case):
    tg, _ = groups_case
    with kn.Stepper(tg._scene(), rtol=1e-6) as st:
        with pytest.raises(ValueError, match="load: this scene has 4 load groups"):
            st.advance(0.1, load=0.01)
        with pytest.raises(ValueError, match="load: keys are load-group indices 0..3"):
            st.advance(0.1, load={4: 0.01})
        with pytest.raises(ValueError, match="load"):
            st.advance(0.1, load={0: (0.01, 0.02, 0.03)})
        assert st.t == 0.0
        a = st.advance(0.1, load={0: 0.05, 2: (0.0, 0.002)})
        assert np.array_equal(a.load, [0.05, 0.0, 0.002, 0.0])
        b = st.advance(0.1, load={2: 0.002})  # the rest hold: no jump, no restart
        assert np.array_equal(b.load, a.load) and st.restarts == 1
        assert "load=[0.05, 0, 0.002, 0]" in repr(b)
