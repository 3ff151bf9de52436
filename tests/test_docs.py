"""The documentation runs: every code block of README.md and docs/*.md, its shown output,
its links, and the README's size.

Conventions the pages follow (and this test enforces):

- ```python blocks of one page run in order in one fresh interpreter and share one
  namespace (a block may use names from earlier blocks of the same page), in a
  temporary working directory, so nothing is written into the checkout.
- A fenced block whose first line is ``# file: NAME`` is a file: it is written to
  ``NAME`` in that directory before anything runs.  A ``# file: NAME.py`` python block
  is a script of its own: it runs as ``python NAME.py`` (not in the shared namespace),
  which is what a script that starts worker processes needs.
- A ```text block right after a python block is the output that block prints.  It must
  match line for line; ``...`` inside a line matches any text, and a line that is only
  ``...`` matches any number of lines (as doctest's ELLIPSIS).  Numbers shown are the
  numbers printed, to the digits printed.
- In ```console / ```bash blocks, every command that starts with ``kelvinnet`` (after an
  optional ``$`` prompt) runs with the installed command, in order, in a temporary
  directory holding the page's ``# file:`` blocks.  With a ``$`` prompt, the lines up
  to the next prompt are its output (stdout and stderr, as a terminal shows them),
  matched as above.  Other commands (``pip``, ``python -m pytest``) are shown, not run.
- Relative links resolve (files, and ``#anchors`` to headings); a link to one of
  :data:`PENDING` is skipped while that file does not exist yet.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import textwrap
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
README_LIMIT = 8000  # bytes

#: Pages that other work writes; links to them are checked once they exist.
PENDING = {
    "docs/data.md": "meshes, tables, Prony fits, ParaView/pandas output (the data work)",
    "docs/cli.md": "command line and scene files (the cli work)",
}

#: While ``Solution.stats`` is still a dict (before the driver work), blocks that read it
#: by attribute fail with exactly this; such a page is an expected failure, nothing else.
_STATS_NOT_TYPED = "'dict' object has no attribute"

_TIMEOUT = 300


@dataclass
class Block:
    info: str
    text: str
    line: int  # 1-based line of the opening fence

    @property
    def file_name(self) -> str | None:
        first = self.text.split("\n", 1)[0].strip()
        m = re.fullmatch(r"#\s*file:\s*(\S+)", first)
        return m.group(1) if m else None


def blocks(page: Path) -> list[Block]:
    """The fenced code blocks of a Markdown page, in order."""
    out, lines = [], page.read_text().splitlines()
    i = 0
    while i < len(lines):
        m = re.match(r"^(\s*)(```+)\s*([\w+-]*)", lines[i])
        if not m:
            i += 1
            continue
        indent, fence, info = m.groups()
        body, j = [], i + 1
        while j < len(lines) and not lines[j].strip().startswith(fence):
            body.append(lines[j][len(indent):] if lines[j].startswith(indent) else lines[j])
            j += 1
        out.append(Block(info.lower(), "\n".join(body) + "\n", i + 1))
        i = j + 1
    return out


def _rel(page: Path) -> str:
    return str(page.relative_to(ROOT))


def _shown_output(bs: list[Block], k: int) -> str | None:
    """The ```text block right after block ``k``, if any."""
    if k + 1 < len(bs) and bs[k + 1].info == "text":
        return bs[k + 1].text
    return None


def _line_matches(pattern: str, line: str) -> bool:
    parts = [re.escape(p) for p in pattern.strip().split("...")]
    return re.fullmatch(".*".join(parts), line.strip()) is not None


def output_matches(expected: str, actual: str) -> bool:
    """``actual`` matches ``expected`` line by line, blank lines ignored, with ``...``."""
    exp = [line for line in expected.splitlines() if line.strip()]
    act = [line for line in actual.splitlines() if line.strip()]

    def match(i: int, j: int) -> bool:
        if i == len(exp):
            return j == len(act)
        if exp[i].strip() == "...":
            return any(match(i + 1, jj) for jj in range(j, len(act) + 1))
        return j < len(act) and _line_matches(exp[i], act[j]) and match(i + 1, j + 1)

    return match(0, 0)


def _check_output(where: str, expected: str | None, actual: str) -> None:
    if expected is not None and not output_matches(expected, actual):
        pytest.fail(f"{where}: the output shown is not what it prints.\n--- shown ---\n"
                    f"{expected}--- printed ---\n{actual}")


def _write_files(page: Path, cwd: Path) -> None:
    for b in blocks(page):
        if b.file_name:
            (cwd / b.file_name).write_text(b.text)


def _env() -> dict:
    env = dict(os.environ)
    # The installed command and interpreter of this test run come first on PATH.
    env["PATH"] = str(Path(sys.executable).parent) + os.pathsep + env.get("PATH", "")
    env["MPLBACKEND"] = "Agg"
    return env


_RUNNER = textwrap.dedent('''
    import contextlib, io, json, sys, traceback
    blocks = json.load(open(sys.argv[1]))
    namespace = {"__name__": "__main__"}
    results = []
    for code, line in blocks:
        out = io.StringIO()
        err = None
        try:
            with contextlib.redirect_stdout(out):
                exec(compile(code, f"<block at line {line}>", "exec"), namespace)
        except BaseException:
            err = traceback.format_exc()
        results.append({"line": line, "stdout": out.getvalue(), "error": err})
    json.dump(results, open(sys.argv[2], "w"))
''')


def _xfail_if_stats_untyped(failures: list[tuple[str, str]]) -> None:
    """``failures``: (code, traceback) pairs.  An expected failure only if every one is a
    block that reads ``stats`` and fails on exactly the dict's missing attribute."""
    if failures and all(_STATS_NOT_TYPED in tb and "stats" in code for code, tb in failures):
        pytest.xfail("reads sol.stats by attribute: passes once Solution.stats is a "
                     "SolveStats (the driver work)")


# -- the tests ----------------------------------------------------------------------------

def test_the_pages_have_runnable_blocks():
    """Guard against a vacuous pass: the README has python code and a kelvinnet command,
    and every page the user guide promises exists."""
    readme = blocks(ROOT / "README.md")
    assert any(b.info == "python" for b in readme)
    assert any(_commands(b) for b in readme)
    for name in ("user-guide.md", "theory.md", "developer.md"):
        assert (ROOT / "docs" / name).exists(), name


def test_readme_is_short():
    size = len((ROOT / "README.md").read_bytes())
    assert size < README_LIMIT, f"README.md is {size} bytes; keep it under {README_LIMIT}"


def test_readme_test_command_is_what_ci_runs():
    """.ci/run installs the project and runs the tests as the README says, word for word."""
    shown = [line.strip() for b in blocks(ROOT / "README.md") if b.info == "console"
             for line in b.text.splitlines() if "pytest" in line]
    assert shown, "the README shows no test command"
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    for line in shown:
        assert line in [c.strip() for c in ci], f"{line!r} is not what .ci/run runs"


@pytest.mark.parametrize("page", PAGES, ids=_rel)
def test_python_blocks_run(page, tmp_path):
    bs = blocks(page)
    shared = [(k, b) for k, b in enumerate(bs) if b.info == "python" and not b.file_name]
    if not shared:
        pytest.skip("no python blocks")
    _write_files(page, tmp_path)
    (tmp_path / "_blocks.json").write_text(json.dumps([(b.text, b.line) for _, b in shared]))
    (tmp_path / "_runner.py").write_text(_RUNNER)
    done = subprocess.run([sys.executable, "_runner.py", "_blocks.json", "_results.json"],
                          cwd=tmp_path, env=_env(), capture_output=True, text=True,
                          timeout=_TIMEOUT)
    assert done.returncode == 0, done.stderr
    results = json.loads((tmp_path / "_results.json").read_text())
    for (k, b), r in zip(shared, results):
        if not r["error"]:
            _check_output(f"{_rel(page)}:{b.line}", _shown_output(bs, k), r["stdout"])
    failures = [(b.text, r["error"]) for (_, b), r in zip(shared, results) if r["error"]]
    _xfail_if_stats_untyped(failures)
    assert not failures, "\n".join(f"{_rel(page)}:{b.line}:\n{r['error']}"
                                    for (_, b), r in zip(shared, results) if r["error"])


def _scripts():
    for page in PAGES:
        for k, b in enumerate(blocks(page)):
            if b.info == "python" and b.file_name:
                yield pytest.param(page, k, id=f"{_rel(page)}:{b.file_name}")


@pytest.mark.parametrize("page, k", list(_scripts()))
def test_python_scripts_run(page, k, tmp_path):
    b = blocks(page)[k]
    _write_files(page, tmp_path)
    done = subprocess.run([sys.executable, b.file_name], cwd=tmp_path, env=_env(),
                          capture_output=True, text=True, timeout=_TIMEOUT)
    if done.returncode != 0:
        _xfail_if_stats_untyped([(b.text, done.stderr)])
    assert done.returncode == 0, f"{_rel(page)}:{b.line}: {b.file_name}\n{done.stderr}"
    _check_output(f"{_rel(page)}:{b.line}", _shown_output(blocks(page), k), done.stdout)


def _commands(b: Block) -> list[tuple[str, str | None]]:
    """``(command, shown output or None)`` for each kelvinnet command of a shell block."""
    if b.info not in ("console", "bash", "sh", "shell"):
        return []
    lines = b.text.splitlines()
    prompted = any(line.startswith("$ ") for line in lines)
    out = []
    for i, line in enumerate(lines):
        cmd = line[2:] if prompted and line.startswith("$ ") else (None if prompted else line)
        if cmd is None or not cmd.strip().startswith("kelvinnet"):
            continue
        shown = None
        if prompted:
            j = i + 1
            while j < len(lines) and not lines[j].startswith("$ "):
                j += 1
            shown = "\n".join(lines[i + 1: j]) if j > i + 1 else None
        out.append((cmd.strip(), shown))
    return out


@pytest.mark.parametrize("page", PAGES, ids=_rel)
def test_commands_run(page, tmp_path):
    cmds = [c for b in blocks(page) for c in _commands(b)]
    if not cmds:
        pytest.skip("no kelvinnet commands")
    assert shutil.which("kelvinnet", path=_env()["PATH"]), "the kelvinnet command is not installed"
    _write_files(page, tmp_path)  # a command may read a ``# file:`` block (a scene file)
    for cmd, shown in cmds:
        done = subprocess.run(cmd, shell=True, cwd=tmp_path, env=_env(), text=True,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                              timeout=_TIMEOUT)
        assert done.returncode == 0, f"{_rel(page)}: $ {cmd}\n{done.stdout}"
        _check_output(f"{_rel(page)}: $ {cmd}", shown, done.stdout)


def _anchors(page: Path) -> set[str]:
    """GitHub's heading anchors of a page."""
    out = set()
    in_code = False
    for line in page.read_text().splitlines():
        if line.lstrip().startswith("```"):
            in_code = not in_code
        m = re.match(r"^#{1,6}\s+(.*?)\s*#*\s*$", line)
        if m and not in_code:
            slug = re.sub(r"[^\w\- ]", "", m.group(1).lower().replace("`", "")).replace(" ", "-")
            out.add(slug)
    return out


def _links(page: Path) -> list[str]:
    """The link targets of a page's prose (not inside code blocks or code spans)."""
    prose, in_code = [], False
    for line in page.read_text().splitlines():
        if line.lstrip().startswith("```"):
            in_code = not in_code
        elif not in_code:
            prose.append(re.sub(r"`[^`]*`", "", line))
    return re.findall(r"\]\(([^)\s]+)\)", "\n".join(prose))


@pytest.mark.parametrize("page", PAGES, ids=_rel)
def test_relative_links_resolve(page):
    broken = []
    for link in _links(page):
        if re.match(r"^[a-z]+:", link):  # http:, https:, mailto:
            continue
        path, _, anchor = link.partition("#")
        target = (page.parent / path).resolve() if path else page
        rel = os.path.relpath(target, ROOT)
        if not target.exists():
            if rel not in PENDING:
                broken.append(link)
            continue
        if anchor and target.suffix == ".md" and anchor not in _anchors(target):
            broken.append(link)
    assert not broken, f"{_rel(page)}: links that do not resolve: {broken}"


def test_output_matching_is_strict():
    """The matcher the output checks rely on: digits count, ``...`` is the only slack."""
    assert output_matches("a = 1.25\n", "a = 1.25\n")
    assert not output_matches("a = 1.25\n", "a = 1.26\n")
    assert not output_matches("a = 1.25\n", "a = 1.25\nb = 2\n")
    assert output_matches("wall ... s\n", "wall 0.31 s\n")
    assert output_matches("first\n...\nlast\n", "first\nx\ny\nlast\n")
    assert not output_matches("first\n...\nlast\n", "first\nx\n")


def test_commands_are_found():
    """The shell-block parser: prompts, outputs, and commands that are not run."""
    b = Block("console", "$ pip install .\n$ kelvinnet run creep --quick\nwrote 3 files\n", 1)
    assert _commands(b) == [("kelvinnet run creep --quick", "wrote 3 files")]
    b = Block("bash", "pip install .\nkelvinnet paper --quick\n", 1)
    assert _commands(b) == [("kelvinnet paper --quick", None)]
