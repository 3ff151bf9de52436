"""With the installed package read-only (a system or container install), a solve runs
on the compiled path and a second process reuses every compiled callback from the
user's cache directory (``KELVINNET_CACHE_DIR``): it compiles nothing, rewrites no
cache file, and imports neither sympy (the printed link-law code is kept there too)
nor numba (the compiled code is kept as shared libraries).

The package, and the site-packages holding numba and scikit-sundae, are made
read-only for the child processes by read-only bind mounts in a private mount
namespace (``unshare -m``; being root, file modes would not stop a write).  The test
skips only where that mechanism is not available, saying why."""

import json
import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

import kelvinnet

PACKAGE_ROOT = Path(kelvinnet.__file__).resolve().parent.parent  # src/ or site-packages
SITE = Path(sysconfig.get_paths()["purelib"]).resolve()

CHILD = r"""
import json, sys
from pathlib import Path
import kelvinnet as kn

pkg = Path(kn.__file__).parent
try:
    (pkg / "write-probe").write_text("x")
    writable = True
except OSError:
    writable = False
scene = kn.Scene(kn.lattice(6, 6), kn.Prony.paper(), kn.OnOff(0.01, 0.0, 20.0),
                 strain="green", t_end=40.0)
sol = kn.solve(scene, rtol=1e-6)
numba_imported = "numba" in sys.modules
from numba.core.ccallback import CFunc
from numba.core.registry import CPUDispatcher
compiled = hits = 0
for name, mod in list(sys.modules.items()):
    if not name.startswith("kelvinnet"):
        continue
    for value in list(vars(mod).values()):
        if isinstance(value, CPUDispatcher):
            compiled += sum(value.stats.cache_misses.values())
            hits += sum(value.stats.cache_hits.values())
        elif isinstance(value, CFunc):
            hits += value.cache_hits
            compiled += value.cache_hits == 0
print(json.dumps({"linsolver": sol.stats.extra["linsolver"], "writable": writable,
                  "fallback": sol.stats.extra.get("embedded_unavailable"),
                  "compiled": compiled, "hits": hits, "response": sol.response.tolist(),
                  "sympy": "sympy" in sys.modules, "numba": numba_imported,
                  "compiled_code": sol.stats.extra.get("compiled_code")}))
"""


def _read_only_runner():
    """A command prefix running a shell line with PACKAGE_ROOT and SITE read-only,
    or the reason it cannot be had here."""
    if shutil.which("unshare") is None:
        return None, "unshare is not installed"
    mounts = " && ".join(f"mount --bind {d} {d} && mount -o remount,bind,ro {d}"
                         for d in sorted({PACKAGE_ROOT, SITE}))
    probe = subprocess.run(["unshare", "-m", "--propagation", "private", "sh", "-c",
                            f"{mounts} && ! touch {PACKAGE_ROOT}/.ro-probe 2>/dev/null"],
                           capture_output=True, text=True)
    if probe.returncode != 0:
        return None, f"no read-only bind mounts here: {probe.stderr.strip() or 'touch succeeded'}"
    return mounts, None


def _snapshot(cache: Path):
    return {str(p): (p.stat().st_mtime_ns, p.stat().st_size) for p in cache.rglob("*") if p.is_file()}


def test_read_only_install_solves_and_reuses_its_compiled_callbacks(tmp_path):
    mounts, why = _read_only_runner()
    if mounts is None:
        pytest.skip(why)
    cache = tmp_path / "cache"
    env = {k: v for k, v in os.environ.items()
           if k not in ("NUMBA_CACHE_DIR", "XDG_CACHE_HOME", "KELVINNET_CACHE_DIR")}
    # numba's own fallbacks (__pycache__ beside the source, ~/.cache/numba) all unusable
    env.update(KELVINNET_CACHE_DIR=str(cache), HOME=str(SITE / "no-such-home"))
    script = tmp_path / "child.py"
    script.write_text(CHILD)

    def run():
        line = f"{mounts} && exec {sys.executable} {script}"
        out = subprocess.run(["unshare", "-m", "--propagation", "private", "sh", "-c", line],
                             capture_output=True, text=True, env=env, timeout=600)
        assert out.returncode == 0, out.stderr[-3000:]
        return json.loads(out.stdout.strip().splitlines()[-1])

    first = run()
    assert not first["writable"]
    assert first["linsolver"] == "embedded", first["fallback"]
    assert first["compiled"] > 0  # an empty cache: the first process compiles
    files = _snapshot(cache)
    assert any(p.endswith(".nbc") for p in files) and any(p.endswith(".so") for p in files)
    second = run()
    assert second["linsolver"] == "embedded"
    # the compiled code from its shared libraries (kelvinnet.native): no numba at all
    assert second["compiled_code"] == "native" and not second["numba"]
    assert second["compiled"] == 0
    assert first["sympy"] and not second["sympy"]  # the printed code came from the cache
    assert _snapshot(cache) == files  # nothing recompiled, nothing rewritten
    assert second["response"] == first["response"]


def test_cache_directory_follows_the_environment(monkeypatch, tmp_path):
    from kelvinnet.cache import cache_dir

    monkeypatch.delenv("KELVINNET_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_dir() == tmp_path / "xdg" / "kelvinnet"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert cache_dir() == tmp_path / "home" / ".cache" / "kelvinnet"
    monkeypatch.setenv("KELVINNET_CACHE_DIR", str(tmp_path / "mine"))
    assert cache_dir() == tmp_path / "mine"
