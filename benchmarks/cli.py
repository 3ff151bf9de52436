"""The command line the per-step benchmarks share (:mod:`benchmarks.floor`,
:mod:`benchmarks.per_step`): ``--repeats`` first, the benchmark's own options, then
``--markdown``; the report printed and, with ``--markdown``, written to that file."""

from __future__ import annotations

import argparse
from pathlib import Path

__all__ = ["parser", "parse", "emit"]


def parser(doc: str) -> argparse.ArgumentParser:
    """A parser described by the first line of ``doc``, with ``--repeats`` (default 7)."""
    ap = argparse.ArgumentParser(description=doc.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    return ap


def parse(ap: argparse.ArgumentParser, argv, markdown_help: str) -> argparse.Namespace:
    """``--markdown`` added last, the arguments parsed, and ``--repeats`` checked."""
    ap.add_argument("--markdown", type=Path, help=markdown_help)
    args = ap.parse_args(argv)
    if args.repeats < 1:
        ap.error("--repeats must be at least 1")
    return args


def emit(text: str, markdown: Path | None) -> int:
    """Print the report and, with ``markdown``, write it there too; the exit status."""
    print(text)
    if markdown:
        markdown.write_text(text + "\n", encoding="utf-8")
    return 0
