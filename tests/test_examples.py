"""Every example runs to completion (at reduced size where it takes a size)."""

import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = sorted((Path(__file__).parent.parent / "examples").glob("*.py"))
REDUCED = {"creep_recovery.py": ["--size", "6", "--repeats", "1"]}


def test_there_are_examples():
    assert EXAMPLES


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.name)
def test_example_runs(path, tmp_path):
    args = REDUCED.get(path.name, [])
    if "--size" in args:
        args = args + ["--out", str(tmp_path)]
    done = subprocess.run([sys.executable, str(path), *args], cwd=tmp_path,
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip()
