"""The README's result tables, from the committed sweep results (``python -m
taichi_dem.tools.readme_results [--check] [README.md]``).

A block of the README between ``<!-- taichi-dem ensemble ARGS -->`` and ``<!-- end -->`` is the
output of ``taichi-dem ensemble ARGS`` (paths relative to the README's folder). Without
``--check`` every block is rewritten from the data; with it nothing is written and the exit
status is 1 when a block differs from what the command prints now (tests/test_readme.py runs
it), so no number of those tables is typed by hand.
"""

from __future__ import annotations

import os
import re
import shlex
import sys
from pathlib import Path

from taichi_dem.storage.durable import atomic_write_bytes

BLOCK = re.compile(r"(<!-- taichi-dem ensemble (?P<args>[^>]*?) -->\n)(?P<body>.*?)(<!-- end -->)", re.S)


def blocks(text: str) -> list[tuple[str, str]]:
    """(arguments, body) of every result block of ``text``."""
    return [(m["args"], m["body"]) for m in BLOCK.finditer(text)]


def render(args: str, root: Path) -> str:
    """The output of ``taichi-dem ensemble ARGS`` run in ``root``."""
    from taichi_dem.cli import _parser
    from taichi_dem.tools.ensemble import ensemble_text

    ns = _parser().parse_args(["ensemble", *shlex.split(args)])
    if ns.out:
        raise ValueError(f"README block 'taichi-dem ensemble {args}': --out writes a file; "
                         "a README block holds printed tables only")
    here = os.getcwd()
    os.chdir(root)
    try:
        return ensemble_text(ns)
    finally:
        os.chdir(here)


def update(readme: Path, check: bool) -> list[str]:
    """Rewrite (or, with ``check``, compare) every block; returns the arguments of the blocks
    that differed."""
    text = readme.read_text(encoding="utf-8")
    stale = []

    def fresh(m: re.Match) -> str:
        body = render(m["args"], readme.parent)
        if body != m["body"]:
            stale.append(m["args"])
        return m.group(1) + body + m.group(4)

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
        print(f"{readme}: no '<!-- taichi-dem ensemble ARGS -->' block", file=sys.stderr)
        return 1
    stale = update(readme, check)
    for args in stale:
        print(f"{readme}: the block of 'taichi-dem ensemble {args}' "
              + ("differs from the data" if check else "was rewritten"), file=sys.stderr)
    return 1 if check and stale else 0


if __name__ == "__main__":
    raise SystemExit(main())
