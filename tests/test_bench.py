"""The benchmark harness end to end in its --quick form (small scenes, short sweeps), its
references against the tests' own, and its outputs staying under --out."""

import csv
import json
import re
import subprocess
import sys

import numpy as np
import pytest

import kelvinnet as kn
from benchmarks import references as bench_refs
from benchmarks.harness import (CSV_COLUMNS, SCENES, Reference, bench_main, check_independent,
                                reference_for)
from references import creep_recovery, lattice_geometry, rel_err, static_response


def test_quick_bench_writes_csv_png_and_markdown(tmp_path):
    out, md = tmp_path / "res", tmp_path / "BENCHMARKS.md"
    notes = tmp_path / "analysis.md"
    notes.write_text("## Reading of this run\n\nhand-written text\n")
    assert bench_main(["--quick", "--out", str(out), "--markdown", str(md),
                       "--scenes", "M1,M3,S1", "--analysis", str(notes)]) == 0
    with open(out / "bench.csv") as f:
        rows = list(csv.DictReader(f))
    assert rows and list(rows[0]) == CSV_COLUMNS
    assert {r["scene"] for r in rows} == {"M1", "M3", "S1"}
    assert {r["method"] for r in rows} >= {"ida", "recursion", "reduced", "volterra"}
    # the paper's method runs on the stiff scene too, on its own geometric grid
    stiff_volterra = [r for r in rows if r["scene"] == "S1" and r["method"] == "volterra"]
    assert stiff_volterra and all(r["status"] == "ok" for r in stiff_volterra)
    ok = [r for r in rows if r["status"] == "ok"]
    assert all(float(r["error"]) >= 0 and float(r["wall_time"]) > 0 for r in ok)
    # no series is its own reference: every IDA path on M3 has a nonzero error
    m3_ida = [r for r in ok if r["scene"] == "M3" and r["method"] == "ida"]
    assert {r["variant"] for r in m3_ida} >= {"embedded", "schur", "sparse"}
    assert all(float(r["error"]) > 0 for r in m3_ida)
    for key in ("M1", "M3", "S1"):
        assert (out / f"wp_{key}.png").stat().st_size > 1000
    assert (out / "scaling.png").exists()
    text = md.read_text()
    assert "Model name" in text and "t(err 1e-6)" in text and "## Targets" in text
    assert "issue" not in text.lower()
    assert "Reference: IDA linsolver=sparse at rtol=1e-13 for every series but ida/sparse" in text
    assert text.index("hand-written text") < text.index("## Machine")
    # every figure the report links resolves from the report's own directory
    links = re.findall(r"!\[[^]]*\]\(([^)]+)\)", text)
    assert len(links) == 4 and all((md.parent / link).exists() for link in links)


def test_bad_scene_is_exit_status_2(capsys):
    assert bench_main(["--quick", "--scenes", "M9"]) == 2
    assert "unknown scene" in capsys.readouterr().err
    assert "M1" in SCENES


def test_a_series_is_never_measured_against_its_own_reference():
    r = np.ones(3)
    ida_sparse = Reference(r, "ida/sparse", "IDA linsolver=sparse")
    ida_schur = Reference(r, "ida/schur", "IDA linsolver=schur")
    with pytest.raises(RuntimeError, match="never its own reference"):
        check_independent(ida_sparse, "ida/sparse")
    check_independent(ida_sparse, "ida/embedded")
    assert reference_for([ida_sparse, ida_schur], "ida/embedded") is ida_sparse
    assert reference_for([ida_sparse, ida_schur], "ida/sparse") is ida_schur
    assert reference_for([ida_sparse], "ida/sparse") is None


@pytest.mark.parametrize("nx, ny", [(1, 2), (5, 4), (3, 6)])
def test_benchmark_references_agree_with_the_tests_own(nx, ny):
    """The benchmark's exact lattice reference (sparse assembly from kn.lattice's geometry,
    Prony.creep_compliance) against the tests' (dense assembly from the documented
    geometry, creep compliance by residues)."""
    spec = kn.Prony.paper()
    if nx == 1:  # the device: its static compliance is 1/K~
        c = 1.0 / spec.modulus
    else:
        c, _ = bench_refs.elastic_lattice(kn.lattice(nx, ny), spec.modulus)
        assert c == pytest.approx(static_response(*lattice_geometry(nx, ny), spec.modulus),
                                  rel=1e-12)
    t = np.linspace(0.0, 80.0, 161)
    ours = creep_recovery(spec.taus, spec.gamma0, spec.gammas, spec.modulus, 0.02, c, 40.0, t)
    assert rel_err(bench_refs.creep_recovery(spec, 0.02, c, 40.0, t), ours) < 1e-12


def test_bench_writes_nothing_outside_out(repo_root, git_status, tmp_path):
    """`kelvinnet bench --quick --out DIR`, run from the checkout, leaves its git status
    unchanged; so does the harness run as a script from another directory."""
    before = git_status()
    out = tmp_path / "res"
    cmd = [sys.executable, "-c", "import sys; from kelvinnet.app.cli import main; "
           "sys.exit(main(sys.argv[1:]))", "bench", "--quick", "--scenes", "M1",
           "--no-scaling", "--out", str(out)]
    run = subprocess.run(cmd, cwd=repo_root, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr
    assert git_status() == before
    assert {p.name for p in out.iterdir()} == {"bench.csv", "wp_M1.png", "BENCHMARKS.md"}
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    script = [sys.executable, str(repo_root / "benchmarks" / "harness.py"), "--quick", "--scenes",
              "M1", "--no-scaling", "--out", "res2"]
    run = subprocess.run(script, cwd=elsewhere, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr
    assert git_status() == before
    assert [p.name for p in elsewhere.iterdir()] == ["res2"]
    assert (elsewhere / "res2" / "BENCHMARKS.md").exists()


def test_kelvinnet_bench_outside_a_checkout_says_where_the_benchmark_is(tmp_path, monkeypatch,
                                                                       capsys):
    from kelvinnet.app import cli
    monkeypatch.setattr(cli, "_source_checkout", lambda: None)
    assert cli.main(["bench", "--quick"]) == 2
    err = capsys.readouterr().err
    assert "source checkout" in err and len(err.strip().splitlines()) == 1


def test_compare_scenes_are_the_harness_scenes():
    from benchmarks.compare import scene_for
    from benchmarks.harness import build_scene
    for key in ("M2", "M3"):
        ours, t = scene_for(kn, key, 3)
        theirs, t_h, _, _ = build_scene(key, quick=True)
        assert np.array_equal(t, t_h)
        assert (repr(ours.load), ours.strain, ours.t_end, repr(ours.spec)) == \
            (repr(theirs.load), theirs.strain, theirs.t_end, repr(theirs.spec))
        assert np.array_equal(ours.net.positions, theirs.net.positions)


def test_compare_tiny_mode_writes_a_side_by_side_table(repo_root, tmp_path):
    """Both trees the checkout itself: same steps, identical responses, ratios near 1."""
    from benchmarks.compare import QUICK_RTOLS, main as compare_main
    out = tmp_path / "cmp"
    assert compare_main([str(repo_root), str(repo_root), "--out", str(out), "--quick",
                         "--scenes", "M2", "--labels", "this,same"]) == 0
    text = (out / "compare.md").read_text()
    assert "this (A) against same (B)" in text and "| rtol | A (s) | B (s) | B/A |" in text
    import json
    res = json.loads((out / "compare.json").read_text())
    rows = res["scenes"]["M2"]["rows"]
    assert [r["rtol"] for r in rows] == list(QUICK_RTOLS)
    for r in rows:
        assert r["A"]["steps"] == r["B"]["steps"] and r["agreement"] == 0.0
        assert 0 < r["A"]["error"] < 10 * r["rtol"] and r["A"]["wall"] > 0
        assert 0 < r["A"]["cpu"] and 0 < r["B"]["cpu"]
    assert res["trees"]["A"]["kelvinnet"] == str(repo_root / "src" / "kelvinnet")


def test_compare_refuses_a_tree_without_the_package(tmp_path, capsys):
    from benchmarks.compare import main as compare_main
    assert compare_main([str(tmp_path), str(tmp_path), "--out", str(tmp_path / "o"),
                         "--quick"]) == 2
    assert "holds no src/kelvinnet" in capsys.readouterr().err


def test_compile_floor_measures_both_technologies(tmp_path):
    """benchmarks/compile_floor.py: one fresh process per technology, both rows reported
    with a time, and the JSON beside them."""
    from benchmarks.compile_floor import main as floor_main
    out = tmp_path / "floor.json"
    assert floor_main(["--runs", "1", "--out", str(out)]) == 0
    result = json.loads(out.read_text())
    assert set(result["runs"]) == {"numba", "C"}
    for rows in result["runs"].values():
        assert len(rows) == 1 and rows[0]["wall"] > 0.0 and rows[0]["cpu"] > 0.0


def test_stepper_steps_study_traces_the_steppers_own_steps():
    """benchmarks/stepper_steps.py replaces the compiled frame loop by the same IDA calls
    in Python to read IDA after every step: on a few frames it must take exactly the
    compiled stepper's steps (else its breakdown describes another integration), and put
    the original loop back."""
    import warnings

    from benchmarks.stepper_steps import by_kink, traced
    from kelvinnet.solvers.sundials.embedded import EmbeddedIDA

    original = EmbeddedIDA.continue_to
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # the means of empty kink bins
        trace = traced(frames=6)
        compiled = by_kink(frames=6)
    assert EmbeddedIDA.continue_to is original
    assert trace["steps"] == compiled["steps"] > 6
    assert sum(trace["steps_per_frame_histogram"]) == 5  # frames 1 .. 5 (the first restarts)
    assert sum(trace["order_histogram"]) <= trace["steps"]
