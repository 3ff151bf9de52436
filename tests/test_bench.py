"""The benchmark harness end to end in its --quick form (small scenes, short sweeps)."""

import csv

from benchmarks.harness import CSV_COLUMNS, SCENES, bench_main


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
    for key in ("M1", "M3", "S1"):
        assert (out / f"wp_{key}.png").stat().st_size > 1000
    assert (out / "scaling.png").exists()
    text = md.read_text()
    assert "Model name" in text and "t(err 1e-6)" in text and "Targets from issue 5" in text
    assert text.index("hand-written text") < text.index("## Machine")
    # every figure the report links resolves from the report's own directory
    import re
    links = re.findall(r"!\[[^]]*\]\(([^)]+)\)", text)
    assert len(links) == 4 and all((md.parent / link).exists() for link in links)


def test_bad_scene_is_exit_status_2(capsys):
    assert bench_main(["--quick", "--scenes", "M9"]) == 2
    assert "unknown scene" in capsys.readouterr().err
    assert "M1" in SCENES
