#!/usr/bin/env python
"""The paper's Figs. 2, 4, 5 and 12 with 95 % error bars from sweep results:
``viz/ensemble_figures.py DIR [DIR ...] --out FIGDIR`` (DIR: a sweep directory or its committed
results/, i.e. its manifest.json and sweep.csv; several are pooled as in taichi-dem ensemble)."""
import argparse
import sys
from pathlib import Path

from taichi_dem.storage.durable import atomic_write_bytes
from taichi_dem.tools.ensemble import group_runs, load_runs
from taichi_dem.tools.ensemble_report import figures


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dirs", nargs="+", metavar="DIR")
    ap.add_argument("--by", nargs="+", default=None, metavar="KEY")
    ap.add_argument("--out", required=True, help="folder for fig2.png, fig4.png, fig5.png, fig12.png")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for title, png in figures(group_runs(load_runs(args.dirs), args.by)).items():
        path = out / (title.lower().replace(". ", "").replace(" ", "") + ".png")
        atomic_write_bytes(path, png)
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
