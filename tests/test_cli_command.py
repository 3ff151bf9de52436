"""The installed ``kelvinnet`` command, driven in subprocesses: options that do not apply
are refused, the command line overrides scene files (and the summary says so), scene
files give solver options and output times, leftovers of killed runs are cleaned, and
bad output targets name the file."""

import json
import os
import resource
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import kelvinnet as kn

KELVINNET = Path(sys.executable).with_name("kelvinnet")


def run(*argv, cwd, env=None, preexec_fn=None, timeout=300):
    assert KELVINNET.exists(), "the kelvinnet console script is not installed"
    return subprocess.run([str(KELVINNET), *map(str, argv)], capture_output=True, text=True,
                          cwd=cwd, env=env, preexec_fn=preexec_fn, timeout=timeout)


def refused(r, *needles):
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    for needle in needles:
        assert needle in r.stderr, (needle, r.stderr)


def test_version(tmp_path):
    r = run("--version", cwd=tmp_path)
    assert r.returncode == 0 and r.stdout.strip() == f"kelvinnet {kn.__version__}"


@pytest.mark.parametrize("argv, flag", [
    (["creep", "--omega", "1"], "--omega"),
    (["creep", "--period", "5"], "--period"),
    (["creep", "--cycles", "2"], "--cycles"),
    (["hysteresis", "--control", "displacement"], "--control"),
    (["creep", "--workers", "3"], "--workers"),
    (["moduli", "--period", "5"], "--period"),
    (["moduli", "--amplitude", "2"], "--amplitude"),
    (["hysteresis", "--omega", "1"], "--omega"),
    (["hysteresis", "--amplitude", "1"], "--amplitude"),
    (["strainmap", "--control", "force"], "--control"),
])
def test_option_that_does_not_apply_is_refused(argv, flag, tmp_path):
    r = run("run", *argv, "--out", tmp_path / "o", cwd=tmp_path)
    refused(r, flag, "does not apply to scene")
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("argv, needle", [
    (["--dt", "0.1"], "option 'dt' does not apply to method 'ida'"),
    (["--method", "volterra"], "method 'volterra' needs option 'dt'"),
    (["--method", "volterra", "--dt", "0.5", "--rtol", "1e-6"],
     "option 'rtol' does not apply to method 'volterra'"),
    (["--method", "nosuch"], "unknown method 'nosuch'"),
])
def test_solver_options_checked_against_the_method(argv, needle, tmp_path):
    r = run("run", "creep", "--size", "3", "--quick", *argv, "--out", tmp_path / "o",
            cwd=tmp_path)
    refused(r, needle)


def test_volterra_from_the_command_line(tmp_path):
    r = run("run", "creep", "--size", "3", "--quick", "--method", "volterra", "--dt", "0.25",
            "--json", "--quiet", "--out", tmp_path / "o", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    assert s["options"]["method"] == {"value": "volterra", "from": "command line"}
    assert s["options"]["dt"] == {"value": 0.25, "from": "command line"}
    assert "rtol" not in s["options"]
    # Second order in dt against the exact creep response (the scene's reference).
    assert 1e-7 < s["numbers"]["max_rel_err_vs_exact"] < 1e-3


def test_creep_under_displacement_control_is_a_relaxation_test(tmp_path):
    r = run("run", "creep", "--control", "displacement", "--size", "3", "--quick", "--json",
            "--quiet", "--out", tmp_path / "o", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    assert s["options"]["control"] == {"value": "displacement", "from": "command line"}
    names = (tmp_path / "o" / "creep.csv").read_text().splitlines()[0].split(",")
    assert names[:3] == ["t", "load", "response"]
    t, u, R = np.loadtxt(tmp_path / "o" / "creep.csv", delimiter=",", skiprows=1,
                         usecols=(0, 1, 2)).T
    # A linear network with one spectrum relaxes as g = G / K~: R(t) / R(0) is
    # g(t) while held and g(t) - g(t - 40) after release, whatever its stiffness.
    spec = kn.Prony.paper()
    g = spec.relaxation(t) / spec.modulus
    g40 = np.where(t >= 40.0, spec.relaxation(np.maximum(t - 40.0, 0.0)) / spec.modulus, 0.0)
    np.testing.assert_allclose(R / R[0], g - g40, rtol=0, atol=1e-7)
    assert np.all(u[t < 40.0] == 6e-4) and np.all(u[t >= 40.0] == 0.0)


def test_command_line_overrides_a_builtin_scene_file(tmp_path):
    f = tmp_path / "creep.toml"
    f.write_text('scene = "creep"\nsize = 3\nquick = true\nreading = "3n"\n')
    r = run("run", f, "--size", "4", "--json", "--quiet", "--out", tmp_path / "o", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    assert s["numbers"]["lattice"] == "4x4"
    assert s["options"]["size"] == {"value": 4, "from": "command line"}
    assert s["options"]["reading"] == {"value": "3n", "from": "scene file"}
    assert s["options"]["energy"]["from"] == "default"
    human = run("run", f, "--size", "4", "--quiet", "--out", tmp_path / "p", cwd=tmp_path)
    assert "option size = 4 (command line)" in human.stdout
    assert "option reading = 3n (scene file)" in human.stdout


CUSTOM = """scene = "custom"
t_end = 20.0
[network]
type = "lattice"
nx = 3
ny = 3
[spectrum]
reading = "3^n"
[load]
type = "onoff"
amplitude = 0.01
t_on = 0.0
t_off = 10.0
"""


def test_size_on_a_custom_scene_file_is_refused(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text(CUSTOM)
    for flag in (["--size", "4"], ["--period", "3"], ["--quick"]):
        r = run("run", f, *flag, "--out", tmp_path / "o", cwd=tmp_path)
        refused(r, flag[0], "does not apply to scene file", str(f))


def _response_csv(path):
    tab = np.loadtxt(path, delimiter=",", skiprows=1)
    return tab[:, 0], tab[:, 2]


def test_scene_file_solver_table_and_command_line_method(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text(CUSTOM + '[solver]\nmethod = "volterra"\ndt = 0.05\n[output]\nn = 41\n')
    r = run("run", f, "--json", "--quiet", "--out", tmp_path / "v", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    assert s["numbers"]["method"].startswith("volterra")
    assert s["options"]["dt"] == {"value": 0.05, "from": "scene file"}
    t, u_volterra = _response_csv(tmp_path / "v" / "response.csv")
    # The command line switches the same file to IDA: its dt no longer applies.
    r = run("run", f, "--method", "ida", "--out", tmp_path / "i", cwd=tmp_path)
    refused(r, "option 'dt' does not apply to method 'ida'", str(f))
    f.write_text(CUSTOM + '[solver]\nmethod = "ida"\nrtol = 1e-6\n[output]\nn = 41\n')
    r = run("run", f, "--rtol", "1e-10", "--json", "--quiet", "--out", tmp_path / "i",
            cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    assert s["options"]["rtol"] == {"value": 1e-10, "from": "command line"}
    t2, u_ida = _response_csv(tmp_path / "i" / "response.csv")
    assert np.array_equal(t, t2)
    # Two independent integrators agree to the Volterra scheme's O(dt^2).
    assert np.max(np.abs(u_volterra - u_ida)) / np.max(np.abs(u_ida)) < 1e-3


def test_volterra_without_dt_in_a_scene_file(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text('method = "volterra"\n' + CUSTOM)
    refused(run("run", f, "--out", tmp_path / "o", cwd=tmp_path),
            str(f), "method 'volterra' needs option 'dt'")


@pytest.mark.parametrize("output, expected", [
    ('[output]\nspacing = "log"\nn = 9\nt_first = 0.01\n',
     np.concatenate([[0.0], np.geomspace(0.01, 20.0, 8)])),
    ('[output]\ntimes = [0.0, 0.5, 3.0, 10.0, 19.0]\n', np.array([0.0, 0.5, 3.0, 10.0, 19.0])),
    ('[output]\nspacing = "uniform"\nn = 5\n', np.linspace(0.0, 20.0, 5)),
])
def test_output_times(output, expected, tmp_path):
    f = tmp_path / "s.toml"
    f.write_text(CUSTOM + output)
    r = run("run", f, "--quiet", "--out", tmp_path / "o", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    t, _ = _response_csv(tmp_path / "o" / "response.csv")
    np.testing.assert_allclose(t, expected, rtol=1e-15, atol=0)


@pytest.mark.parametrize("output, needle", [
    ('[output]\nspacing = "log"\nn = 9\n', "needs t_first"),
    ('[output]\ntimes = [0.0, 1.0]\nn = 3\n', "'output.times' lists the times"),
    ('[output]\ntimes = [0.0, 30.0]\n', "[0, t_end=20]"),
    ('[output]\nspacing = "cubic"\n', "spacing must be 'uniform' or 'log'"),
    ('[output]\nevery = 2\n', "unknown key 'output.every'"),
])
def test_bad_output_times(output, needle, tmp_path):
    f = tmp_path / "s.toml"
    f.write_text(CUSTOM + output)
    refused(run("run", f, "--out", tmp_path / "o", cwd=tmp_path), str(f), needle)


def test_run_writes_per_node_and_per_link_fields(tmp_path):
    r = run("run", "creep", "--size", "3", "--quick", "--quiet", "--json", "--out",
            tmp_path / "o", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    files = json.loads(r.stdout)["files"]
    assert "solution.npz" in files
    with np.load(tmp_path / "o" / "solution.npz") as z:
        disp, strain, response = z["displacement"], z["strain"], z["response"]
    net = kn.lattice(3, 3)
    assert disp.shape[1:] == (net.n_nodes, 2) and strain.shape[1] == net.n_links
    _, _, u = np.loadtxt(tmp_path / "o" / "creep.csv", delimiter=",", skiprows=1,
                         usecols=(0, 1, 2)).T
    assert np.array_equal(response, u)
    # The response is the mean top displacement along +y: the fields hold it.
    assert np.allclose(disp[:, net.loaded, 1].mean(axis=1), u, rtol=1e-12, atol=0)


def test_empty_out_is_refused_and_nothing_written_here(tmp_path):
    refused(run("run", "creep", "--size", "3", "--out", "", cwd=tmp_path), "--out", "empty")
    assert list(tmp_path.iterdir()) == []


def test_binary_scene_file_is_named(tmp_path):
    f = tmp_path / "scene.toml"
    f.write_bytes(b"\x89PNG\r\n\x1a\n\x00\xff\xfe\x00binary")
    refused(run("run", f, "--out", tmp_path / "o", cwd=tmp_path), str(f), "not a text file")


def _limit_file_size():
    # A file-size limit makes writes fail as a full disk does (EFBIG instead of ENOSPC);
    # SIGXFSZ ignored so the write returns the error instead of killing the process.
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (20_000, 20_000))


def test_full_disk_names_the_file_and_leaves_nothing(tmp_path):
    # The same run once without the limit first: numba's on-disk cache of the compiled
    # callbacks (files larger than the limit) is then warm, and the limited run's only
    # writes are its results, which is what this test is about.
    warm = run("run", "creep", "--size", "3", "--quiet", "--out", tmp_path / "warm",
               cwd=tmp_path)
    assert warm.returncode == 0, warm.stderr
    out = tmp_path / "o"
    r = run("run", "creep", "--size", "3", "--quiet", "--out", out, cwd=tmp_path,
            preexec_fn=_limit_file_size)
    refused(r, "cannot write", str(out / "creep.csv"), "too large")
    assert list(out.iterdir()) == []


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def _partials(out: Path) -> list[Path]:
    return sorted(out.glob(".kelvinnet-partial-*"))


def test_stale_partial_directories_are_cleaned_only_when_ours_and_dead(tmp_path):
    import socket
    out = tmp_path / "o"
    out.mkdir()
    host = socket.gethostname()
    stale, live, foreign, other_host = (out / f".kelvinnet-partial-{k}" for k in
                                        ("stale", "live", "foreign", "host"))
    for d in (stale, live, foreign, other_host):
        d.mkdir()
        (d / "response.csv").write_text("t\n0\n")
    (stale / "kelvinnet-owner.json").write_text(json.dumps({"pid": _dead_pid(), "host": host}))
    (live / "kelvinnet-owner.json").write_text(json.dumps({"pid": os.getpid(), "host": host}))
    (other_host / "kelvinnet-owner.json").write_text(
        json.dumps({"pid": _dead_pid(), "host": host + "-elsewhere"}))
    r = run("run", "creep", "--size", "3", "--quick", "--quiet", "--out", out, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert _partials(out) == sorted([live, foreign, other_host])


def test_sigkill_leftover_is_cleaned_by_the_next_run(tmp_path):
    out = tmp_path / "o"
    p = subprocess.Popen([str(KELVINNET), "run", "creep", "--size", "30", "--quiet",
                          "--out", str(out)], cwd=tmp_path, stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while not (out.exists() and any((d / "kelvinnet-owner.json").exists()
                                    for d in _partials(out))):
        assert time.monotonic() < deadline and p.poll() is None, "no staging directory seen"
        time.sleep(0.05)
    p.send_signal(signal.SIGKILL)
    p.wait()
    assert len(_partials(out)) == 1  # what SIGKILL leaves behind
    r = run("run", "creep", "--size", "3", "--quick", "--quiet", "--out", out, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert _partials(out) == []
    assert (out / "creep.csv").exists()


def _without_matplotlib(tmp_path) -> dict:
    shadow = tmp_path / "shadow"
    shadow.mkdir()
    (shadow / "matplotlib.py").write_text("raise ImportError(\"No module named 'matplotlib'\")\n")
    return dict(os.environ, PYTHONPATH=str(shadow))


def test_without_matplotlib_run_writes_data_and_says_so(tmp_path):
    env = _without_matplotlib(tmp_path)
    r = run("run", "creep", "--size", "3", "--quick", "--out", tmp_path / "o", cwd=tmp_path,
            env=env)
    assert r.returncode == 0, r.stderr
    assert "no figures" in r.stderr and "pip install 'kelvinnet[plot]'" in r.stderr
    names = {p.name for p in (tmp_path / "o").iterdir()}
    assert "creep.csv" in names and not any(n.endswith(".png") for n in names)
    r = run("paper", "--size", "3", "--quick", "--out", tmp_path / "p", cwd=tmp_path, env=env)
    refused(r, "needs matplotlib", "kelvinnet[plot]")
    assert not (tmp_path / "p").exists()


def test_an_oversized_lattice_is_refused_before_it_is_built(tmp_path):
    """From the command line: --size 5000 (25 million nodes, tens of
    seconds to build) is refused from its size alone, naming the estimate and the
    machine's available memory; the lattice pre-check's own wording shows it never
    reached the network builder or the solve's estimate."""
    r = run("run", "creep", "--size", "5000", "--out", tmp_path / "o", cwd=tmp_path)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    errors = [line for line in r.stderr.splitlines() if "error" in line]
    assert len(errors) == 1, r.stderr
    assert "a 5000 x 5000 lattice needs about" in errors[0] and "GiB" in errors[0]
    assert "available" in errors[0]
    assert not any((tmp_path / "o").rglob("*"))  # nothing written, not even a staging dir
