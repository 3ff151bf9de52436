"""The floor benchmark's pieces (benchmarks/floor.py) run and are what they claim to be;
no time is asserted."""

import numpy as np
import pytest

from benchmarks import floor


@pytest.fixture(params=["linear", "green"])
def pieces(request):
    fp = floor.FloorPieces(floor.build(request.param, size=5))
    yield fp
    fp.close()


def _view(fp, v):
    return fp.ida._view(v).copy()


def test_every_piece_runs_through_the_drivers_addresses(pieces):
    for name in ("residual", "solve", "setup", "vector_op", "numpy_vector_op", "norm",
                 "combination"):
        getattr(pieces, "run_" + name)(3)
    for v in (pieces.rr, pieces.x, pieces.z):
        assert np.all(np.isfinite(_view(pieces, v)))


def test_the_residual_piece_is_the_drivers_residual(pieces):
    """The callback called by address writes the assembly's residual at the state the
    driver reached."""
    fp = pieces
    fp.run_residual(1)
    asm = fp.asm
    y, yp = fp.ida.y.copy(), fp.ida.ydot.copy()
    ref = np.zeros(asm.n_y)
    asm.residual(y, yp, 0.02, ref)  # OnOff(0.02, 0, 40) at t = 20
    np.testing.assert_allclose(_view(fp, fp.rr), ref, rtol=1e-12, atol=1e-15)


def test_the_affine_solve_piece_inverts_the_newton_matrix():
    """Linear strain: the residual is affine in (y, y'), so J(cj) x = R(y + x, y' + cj x)
    - R(y, y') exactly but for round-off; the solve piece must return x = J^-1 b."""
    fp = floor.FloorPieces(floor.build("linear", size=5))
    try:
        assert fp.affine
        fp.run_solve(1)
        asm = fp.asm
        x, b = _view(fp, fp.x), _view(fp, fp.b)
        y, yp = fp.ida.y.copy(), fp.ida.ydot.copy()
        r0, r1 = np.zeros(asm.n_y), np.zeros(asm.n_y)
        asm.residual(y, yp, 0.02, r0)
        asm.residual(y + x, yp + fp.cj * x, 0.02, r1)
        np.testing.assert_allclose(r1 - r0, b, rtol=0, atol=1e-9 * np.max(np.abs(b)))
    finally:
        fp.close()


def test_floor_combines_the_pieces_as_stated():
    pieces = {"residual": (3.0, 1.0), "solve": (5.0, 2.0), "vector_op": (0.5, 0.1),
              "setup": (100.0, 50.0)}
    counts = {"residuals": 1.5, "solves": 1.0, "setups": 0.1}
    wall = floor.floors(pieces, counts, 0)
    assert wall["issue"] == pytest.approx(2 * 5.0 + 30 * 0.5 + 3 * 3.0)
    assert wall["measured"] == pytest.approx(1.5 * 3.0 + 1.0 * 5.0 + 30 * 0.5 + 0.1 * 100.0)
    assert floor.floors(pieces, counts, 1)["issue"] == pytest.approx(2 * 2.0 + 30 * 0.1 + 3.0)


def test_step_counts_come_from_the_default_path():
    c = floor.measure_steps(floor.build("linear", size=4), 1e-4, repeats=1)
    assert c["path"] == "embedded" and c["steps"] > 0
    assert c["residuals"] >= 1.0 and c["solves"] >= 1.0 and c["setups"] == 0.0


def test_direct_solve_setups_are_counted():
    """Green strain on the embedded driver's direct solve: its setups (and refreshes)
    per step enter the counted floor, and a solve is one per Newton iteration."""
    sol = floor.build("green", size=4)
    c = floor.measure_steps(sol, 1e-4, repeats=1)
    assert c["path"] == "embedded" and c["linear_solver"] == "direct"
    assert c["setups"] > 0.0 and c["solves"] >= 1.0
    assert c["wall_min"] <= c["wall"] and c["cpu_min"] <= c["cpu"]


def test_rounds_merge_medians_and_minima():
    a = {"solve": (4.0, 3.0, 2.0, 1.5)}
    b = {"solve": (6.0, 5.0, 1.0, 2.5)}
    assert floor._merge_pieces([a, b]) == {"solve": (5.0, 4.0, 1.0, 1.5)}
    keys = ("wall", "cpu", "loop_wall", "loop_cpu")
    r1 = {"steps": 7, **{k: 2.0 for k in keys}, **{k + "_min": 1.0 for k in keys}}
    r2 = {"steps": 7, **{k: 4.0 for k in keys}, **{k + "_min": 0.5 for k in keys}}
    m = floor._merge_counts([r1, r2])
    assert m["wall"] == 3.0 and m["cpu_min"] == 0.5 and m["steps"] == 7
    with pytest.raises(RuntimeError, match="other steps"):
        floor._merge_counts([r1, {**r2, "steps": 8}])


def test_two_trees_compared_in_one_run():
    """``--trees``: each tree measured in its own processes (this tree twice here), one
    row per scene, rtol and tree, with the steps its solves took."""
    from pathlib import Path

    tree = str(Path(floor.__file__).resolve().parents[1])
    text = floor.compare_trees([tree, tree], [1e-6], repeats=1, size=3, rounds=1)
    rows = [line.split("|")[1:-1] for line in text.splitlines() if line.startswith("| M")]
    assert [(r[0].strip(), r[2].strip()) for r in rows] == [("M2", tree), ("M2", tree),
                                                            ("M3", tree), ("M3", tree)]
    for r in rows:
        assert r[1].strip() == "1e-06" and int(r[3]) > 0 and float(r[6]) > 0
    assert rows[0][3] == rows[1][3] and rows[2][3] == rows[3][3]  # the same solves
