"""Run every derivations/*.py script; each exits non-zero if a symbolic check fails."""
import pathlib
import subprocess
import sys

import pytest

DERIVATIONS = pathlib.Path(__file__).resolve().parent.parent / "derivations"
SCRIPTS = sorted(DERIVATIONS.glob("*.py"))


def test_derivation_scripts_exist():
    assert SCRIPTS, f"no scripts found in {DERIVATIONS}"


@pytest.mark.parametrize("script", SCRIPTS, ids=[p.name for p in SCRIPTS])
def test_derivation_script_passes(script):
    proc = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                          cwd=str(DERIVATIONS.parent), timeout=900)
    print(proc.stdout)
    assert proc.returncode == 0, (
        f"{script.name} exited {proc.returncode}\n--- stdout ---\n{proc.stdout}"
        f"\n--- stderr ---\n{proc.stderr}")
