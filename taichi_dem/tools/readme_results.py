"""The README's result tables, from the committed sweep results (``python -m
taichi_dem.tools.readme_results [--check] [README.md]``).

A block of the README between ``<!-- taichi-dem ensemble ARGS -->`` and ``<!-- end -->`` is the
output of ``taichi-dem ensemble ARGS``; one between ``<!-- taichi-dem bench-table ARGS -->`` and
``<!-- end -->`` that of ``python -m taichi_dem.tools.bench_table ARGS`` (the tables of saved
benchmark rows); paths relative to the README's folder. Without ``--check`` every block is
rewritten from the data; with it nothing is written and the exit status is 1 when a block differs
from what the command prints now (tests/test_readme.py runs it), so no number of those tables is
typed by hand.
"""

from __future__ import annotations

import argparse
import os
import re
import shlex
import sys
from pathlib import Path

from taichi_dem.storage.durable import atomic_write_bytes

BLOCK = re.compile(r"(?P<head><!-- taichi-dem (?P<command>(?:ensemble|bench-table) [^>]*?) -->\n)"
                   r"(?P<body>.*?)(?P<end><!-- end -->)", re.S)


def blocks(text: str) -> list[tuple[str, str]]:
    """(command, body) of every result block of ``text``; command is "ensemble ARGS" or
    "bench-table ARGS"."""
    return [(m["command"], m["body"]) for m in BLOCK.finditer(text)]


def render(command: str, root: Path) -> str:
    """The output of the block's command (module docstring) run in ``root``."""
    from taichi_dem.cli import _parser
    from taichi_dem.tools import bench_table
    from taichi_dem.tools.ensemble import ensemble_text

    tool, *args = shlex.split(command)
    here = os.getcwd()
    os.chdir(root)
    try:
        if tool == "bench-table":
            ap = argparse.ArgumentParser(prog="bench-table", add_help=False)
            ap.add_argument("files", nargs="+")
            ap.add_argument("--table", choices=bench_table.KINDS)
            ns = ap.parse_args(args)
            return bench_table.tables(bench_table.read_rows(ns.files), ns.table)
        ns = _parser().parse_args(["ensemble", *args])
        if ns.out:
            raise ValueError(f"README block 'taichi-dem {command}': --out writes a file; "
                             "a README block holds printed tables only")
        return ensemble_text(ns)
    finally:
        os.chdir(here)


def update(readme: Path, check: bool) -> list[str]:
    """Rewrite (or, with ``check``, compare) every block; returns the arguments of the blocks
    that differed."""
    text = readme.read_text(encoding="utf-8")
    stale = []

    def fresh(m: re.Match) -> str:
        body = render(m["command"], readme.parent)
        if body != m["body"]:
            stale.append(m["command"])
        return m["head"] + body + m["end"]

    new = BLOCK.sub(fresh, text)
    if not check and new != text:
        atomic_write_bytes(readme, new.encode("utf-8"))
    return stale


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    check = "--check" in argv
    paths = [a for a in argv if a != "--check"] or ["README.md"]
    readme = Path(paths[0])
    if not BLOCK.search(readme.read_text(encoding="utf-8")):
        print(f"{readme}: no '<!-- taichi-dem ensemble|bench-table ARGS -->' block", file=sys.stderr)
        return 1
    stale = update(readme, check)
    for command in stale:
        print(f"{readme}: the block of 'taichi-dem {command}' "
              + ("differs from the data" if check else "was rewritten"), file=sys.stderr)
    return 1 if check and stale else 0


if __name__ == "__main__":
    raise SystemExit(main())
