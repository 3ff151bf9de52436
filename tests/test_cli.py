"""The kelvinnet command line: the paper at reduced size, scene files, bad input."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from kelvinnet.app.cli import main

FIGURES = ["fig2_moduli.png", "fig2_creep.png", "fig3_hysteresis.png", "fig3_strainmap.png"]


def test_paper_reduced(tmp_path, capsys):
    out = tmp_path / "paper"
    assert main(["paper", "--size", "5", "--quick", "--quiet", "--json", "--out", str(out)]) == 0
    summary = json.loads(capsys.readouterr().out)
    for name in FIGURES + ["report.md", "summary.json", "moduli_device.csv", "creep.csv",
                           "hysteresis.csv", "hysteresis_cycles.csv", "strainmap.csv"]:
        assert (out / name).stat().st_size > 0, name
        assert name in summary["files"]
    assert [p.name for p in out.iterdir() if p.name.startswith(".")] == []
    for fig in FIGURES:
        assert (out / fig).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert f"({fig})" in (out / "report.md").read_text()
    m = summary["numbers"]["moduli"]
    assert m["max_rel_err_1e-4_to_1e1"] < 1e-6
    assert m["lattice_max_rel_err_tan_delta"] < 1e-6
    c = summary["numbers"]["creep"]
    assert abs(c["instantaneous_deformation"] / 6e-4 - 1) < 1e-9
    assert c["max_rel_err_vs_exact"] < 1e-5
    cols = np.loadtxt(out / "moduli_device.csv", delimiter=",", skiprows=1)
    assert cols.shape[1] == 10
    # The report's energy of the last cycle is the area of the last plotted loop.
    h = summary["numbers"]["hysteresis_strainmap"]
    t, F, u = np.loadtxt(out / "hysteresis.csv", delimiter=",", skiprows=1).T
    last = t >= (h["cycles"] - 1) * h["period_s"] * (1 - 1e-12)
    area = 5 * 0.5 * np.sum(F[last] * np.roll(u[last], -1) - np.roll(F[last], -1) * u[last])
    report = (out / "report.md").read_text()
    assert f"the work of the top forces over that cycle is {h['energy_per_cycle'][-1]:.6g}" \
        in report
    assert area == pytest.approx(h["energy_per_cycle"][-1], rel=1e-3)
    assert report.count("What to see:") == 4


def test_run_builtin_and_toml(tmp_path, capsys):
    out = tmp_path / "creep"
    assert main(["run", "creep", "--size", "3", "--quick", "--quiet", "--out", str(out)]) == 0
    assert {"creep.csv", "fig2_creep.png", "summary.json"} <= {p.name for p in out.iterdir()}
    f = tmp_path / "scene.toml"
    f.write_text('scene = "custom"\nt_end = 20.0\nn_out = 51\n'
                 '[network]\ntype = "chain"\nn = 3\n'
                 '[spectrum]\nreading = "3n"\n'
                 '[load]\ntype = "onoff"\namplitude = 1.0\nt_on = 0.0\nt_off = 10.0\n')
    capsys.readouterr()
    assert main(["run", str(f), "--quiet", "--json", "--out", str(tmp_path / "c")]) == 0
    s = json.loads(capsys.readouterr().out)
    # Three unit devices in series: the instantaneous jump is 3 / K~.
    tab = np.loadtxt(tmp_path / "c" / "response.csv", delimiter=",", skiprows=1)
    assert tab[0, 2] == pytest.approx(3.0, rel=1e-9)
    assert s["kind"] == "custom"
    g = tmp_path / "h.toml"
    g.write_text('scene = "hysteresis"\nsize = 3\nquick = true\ncycles = 1\n')
    assert main(["run", str(g), "--quiet", "--out", str(tmp_path / "h")]) == 0
    assert (tmp_path / "h" / "fig3_hysteresis.png").exists()


@pytest.mark.parametrize("argv, needle", [
    (["run", "nosuchscene"], "unknown scene 'nosuchscene'"),
    (["run", "creep", "--size", "0"], "--size"),
    (["run", "creep", "--reading", "4n"], "--reading"),
    (["run", "moduli", "--strain", "green"], "linear scenes only"),
])
def test_bad_arguments(argv, needle, tmp_path, capsys):
    assert main(argv + ["--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())


@pytest.mark.parametrize("text, needle", [
    ('scene = "creep"\nsize = [1\n', "not valid TOML"),
    ('scene = "creep"\nsizee = 4\n', "unknown key 'sizee'"),
    ('scene = "creep"\nperiod = 5.0\n', "key 'period' does not apply to scene 'creep'"),
    ('scene = "hysteresis"\nomegas = [1.0]\n', "key 'omegas' does not apply"),
    ('scene = "creep"\nsize = "big"\n', "key 'size' must be int"),
    ('size = 4\n', "missing key 'scene'"),
    ('scene = "custom"\n[network]\ntype = "lattice"\nnx = 3\n[spectrum]\n[load]\ntype = "step"\n'
     'amplitude = 1.0\n', "missing key 'network.ny'"),
    ('scene = "custom"\n[network]\ntype = "device"\n[spectrum]\ngamma0 = 2.0\ntaus = [1.0]\n'
     '[load]\ntype = "step"\namplitude = 1.0\n', "[spectrum]"),
    ('scene = "custom"\n[network]\ntype = "device"\n[spectrum]\n[load]\ntype = "step"\n'
     'omega = 1.0\n', "key 'load.omega'"),
])
def test_malformed_toml(text, needle, tmp_path, capsys):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    assert main(["run", str(f), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert str(f) in err and needle in err and "Traceback" not in err


def test_unwritable_output_and_no_partial_files(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert main(["run", "creep", "--size", "3", "--out", str(blocker / "sub")]) == 2
    err = capsys.readouterr().err
    assert "cannot write to output directory" in err and "Traceback" not in err
    # A failure after work started leaves nothing behind in the output directory: a
    # zero-mean triangle compresses a tall green-strain lattice until it buckles.
    out = tmp_path / "o"
    f = tmp_path / "buckle.toml"
    f.write_text('scene = "custom"\nstrain = "green"\nt_end = 8.0\n'
                 '[network]\ntype = "lattice"\nnx = 20\nny = 20\n[spectrum]\n'
                 '[load]\ntype = "triangle"\nslope = 0.15915494309189535\nperiod = 8.0\n')
    assert main(["run", str(f), "--quiet", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "failed" in err and "t=" in err
    assert list(out.iterdir()) == []


def test_console_script_entry_point(tmp_path):
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).parents[1] / "src"))
    r = subprocess.run([sys.executable, "-c", "import sys; from kelvinnet.app.cli import main; "
                        "sys.exit(main())", "run", "bogus"], capture_output=True, text=True,
                       env=env, cwd=tmp_path)
    assert r.returncode == 2 and "unknown scene" in r.stderr and "Traceback" not in r.stderr


def test_crosscheck_subcommand(capsys):
    """``kelvinnet crosscheck``: IDA against Richardson-extrapolated Volterra, and bad
    input as a one-line error with status 2."""
    assert main(["crosscheck", "--net", "device", "--dts", "0.4,0.2,0.1", "--t-end", "8",
                 "--t-off", "4"]) == 0
    assert "Richardson" in capsys.readouterr().out
    assert main(["crosscheck", "--dts", "x"]) == 2
    err = capsys.readouterr().err
    assert "dts must be comma-separated" in err and "Traceback" not in err


# -- --keep: what the solve keeps ---------------------------------------------------------
def test_keep_on_the_command_line_and_in_scene_files(tmp_path, capsys):
    """--keep response and a spec reach kn.solve: the run writes the same response table
    as a full run, and solution.npz holds only what was kept."""
    from kelvinnet import Solution
    base = ["run", "creep", "--size", "3", "--quick", "--quiet"]
    assert main(base + ["--out", str(tmp_path / "full")]) == 0
    capsys.readouterr()
    assert main(base + ["--keep", "response", "--json", "--out", str(tmp_path / "r")]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["options"]["keep"] == {"value": "response", "from": "command line"}
    full = np.loadtxt(tmp_path / "full" / "creep.csv", delimiter=",", skiprows=1)
    np.testing.assert_array_equal(
        np.loadtxt(tmp_path / "r" / "creep.csv", delimiter=",", skiprows=1), full)
    data = Solution.load_npz(tmp_path / "r" / "solution.npz")
    assert "displacement" not in data and "response only" in str(data["kept"])
    every = Solution.load_npz(tmp_path / "full" / "solution.npz")
    assert main(base + ["--keep", "times=0,40; nodes=0-2,7; links=3", "--out",
                        str(tmp_path / "s")]) == 0
    data = Solution.load_npz(tmp_path / "s" / "solution.npz")
    np.testing.assert_array_equal(data["kept_nodes"], [0, 1, 2, 7])
    np.testing.assert_array_equal(data["t"][data["kept_times"]], [0.0, 40.0])
    k = np.searchsorted(every["t"], [0.0, 40.0])
    np.testing.assert_array_equal(data["displacement"], every["displacement"][k][:, [0, 1, 2, 7]])
    np.testing.assert_array_equal(data["strain"], every["strain"][k][:, [3]])
    # a custom scene file: [solver] keep, as a string or a table; --keep overrides it
    f = tmp_path / "c.toml"
    text = ('scene = "custom"\nt_end = 20.0\nn_out = 21\n[network]\ntype = "chain"\nn = 3\n'
            '[spectrum]\nreading = "3n"\n[load]\ntype = "onoff"\namplitude = 1.0\n'
            't_on = 0.0\nt_off = 10.0\n[solver]\n')
    f.write_text(text + '[solver.keep]\ntimes = [5.0, 20.0]\nlinks = [0, 2]\n')
    assert main(["run", str(f), "--quiet", "--out", str(tmp_path / "c")]) == 0
    data = Solution.load_npz(tmp_path / "c" / "solution.npz")
    assert data["strain"].shape == (2, 2) and "displacement" not in data
    assert main(["run", str(f), "--quiet", "--keep", "all", "--out", str(tmp_path / "c2")]) == 0
    assert Solution.load_npz(tmp_path / "c2" / "solution.npz")["strain"].shape == (21, 3)
    f.write_text(text + 'keep = "response"\n')
    assert main(["run", str(f), "--quiet", "--out", str(tmp_path / "c3")]) == 0
    assert "strain" not in Solution.load_npz(tmp_path / "c3" / "solution.npz")
    g = tmp_path / "h.toml"
    g.write_text('scene = "creep"\nsize = 3\nquick = true\nkeep = "response"\n')
    assert main(["run", str(g), "--quiet", "--out", str(tmp_path / "h")]) == 0
    assert "strain" not in Solution.load_npz(tmp_path / "h" / "solution.npz")


@pytest.mark.parametrize("argv, needle", [
    (["--keep", "everything"], "argument --keep: 'everything' is not one of all, response"),
    (["--keep", "nodes=-1"], "argument --keep: nodes must be indices"),
    (["--keep", "times=soon"], "argument --keep: times must be finite numbers"),
    (["--keep", "colour=red"], "argument --keep: 'colour=red' is not key=value"),
    (["--keep", "links=3;links=4"], "argument --keep: 'links' is given twice"),
    (["--keep", "times=1.234"], "--keep: times [1.234] are not output times"),
    (["--keep", "nodes=999"], "--keep: nodes indices [999] lie outside 0..8"),
])
def test_a_bad_keep_names_the_option_without_a_traceback(argv, needle, tmp_path, capsys):
    assert main(["run", "creep", "--size", "3", "--quick", "--quiet", *argv,
                 "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())


@pytest.mark.parametrize("argv, needle", [
    (["run", "strainmap", "--keep", "response"], "--keep does not apply to scene 'strainmap'"),
    (["run", "moduli", "--keep", "response"], "--keep does not apply to scene 'moduli'"),
    (["paper", "--keep", "response"], "--keep does not apply"),
])
def test_keep_is_refused_where_the_scene_needs_every_field(argv, needle, tmp_path, capsys):
    assert main(argv + ["--size", "3", "--quick", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err


def test_a_bad_keep_in_a_scene_file_names_the_file_and_key(tmp_path, capsys):
    f = tmp_path / "k.toml"
    f.write_text('scene = "creep"\nsize = 3\nquick = true\nkeep = "times=x"\n')
    assert main(["run", str(f), "--quiet", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert str(f) in err and "key 'keep': times must be finite" in err
    f.write_text('scene = "creep"\nsize = 3\nquick = true\nkeep = "times=3.3"\n')
    assert main(["run", str(f), "--quiet", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert f"{f}: key 'keep': times [3.3] are not output times" in err
    f.write_text('scene = "strainmap"\nsize = 3\nkeep = "response"\n')
    assert main(["run", str(f), "--quiet", "--out", str(tmp_path / "o")]) == 2
    assert "key 'keep' does not apply to scene 'strainmap'" in capsys.readouterr().err
