"""Every command writes its outputs under its --out and nowhere else: not in the current
directory, not in the checkout (its git status is unchanged)."""

import subprocess
import sys

import pytest

CLI = [sys.executable, "-c", "import sys; from kelvinnet.app.cli import main; "
       "sys.exit(main(sys.argv[1:]))"]


@pytest.mark.parametrize("argv", [
    ["run", "creep", "--size", "3", "--quick", "--quiet"],
    ["paper", "--size", "3", "--quick", "--quiet"],
], ids=["run", "paper"])
def test_command_writes_only_under_out(argv, tmp_path, git_status):
    before = git_status()
    cwd, out = tmp_path / "cwd", tmp_path / "out"
    cwd.mkdir()
    run = subprocess.run(CLI + argv + ["--out", str(out)], cwd=cwd, capture_output=True,
                         text=True, timeout=600)
    assert run.returncode == 0, run.stderr
    assert list(cwd.iterdir()) == []
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cwd", "out"]
    assert any(out.iterdir())
    assert git_status() == before
