"""Shared fixtures.  The independent exact references live in ``references.py`` next to
this file (pytest puts this directory on ``sys.path``: ``from references import ...``)."""

import shutil
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


def _git(*args: str) -> str:
    return subprocess.run(["git", "-C", str(REPO), *args], capture_output=True, text=True,
                          check=True).stdout


@pytest.fixture(scope="session")
def repo_root() -> Path:
    """The source checkout the tests run from (holds benchmarks/ and src/)."""
    return REPO


@pytest.fixture
def git_status():
    """``git status --porcelain --ignored=no`` of the checkout, as a callable; skips the test
    when the tests do not run from a git checkout (an sdist, a copied tree)."""
    if shutil.which("git") is None or not (REPO / ".git").exists():
        pytest.skip("not a git checkout")
    return lambda: _git("status", "--porcelain", "--untracked-files=all")
