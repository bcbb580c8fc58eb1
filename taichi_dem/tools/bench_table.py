"""Markdown tables of saved ``taichi-dem bench --json`` rows (a report, nothing is measured).

``python -m taichi_dem.tools.bench_table ROWS.jsonl [ROWS2.jsonl ...]``

Lines that are not JSON objects (Taichi's banner on stdout) are skipped. Engine rows give one
table per scene: a row per N, a column per (threads, kernel) in M particle-steps/s, and the
fastest kernel on each thread count with its speed over the serial kernel on one thread (where
each kernel wins). Estimate rows (``bench --what estimate``) give the measured cost per step of
the start of a real run against the step cost model and the run-time estimate.
"""

from __future__ import annotations

import argparse
import json
import sys

from taichi_dem.tools.markdown import table as markdown_table

ORDER = ("serial", "persistent", "parallel")


def read_rows(paths) -> list[dict]:
    """The JSON objects of the files at ``paths``, one per line; other lines skipped."""
    rows = []
    for path in paths:
        with open(path, encoding="utf-8") as f:
            for number, line in enumerate(f, 1):
                if line.startswith("{"):
                    try:
                        rows.append(json.loads(line))
                    except json.JSONDecodeError as exc:
                        raise ValueError(f"{path}:{number}: not a JSON row ({exc})") from None
    return rows


def engine_table(rows: list[dict], scene: str) -> str:
    """Markdown: N x (threads, kernel) particle-steps/s of the engine rows of ``scene``."""
    rows = [r for r in rows if r.get("what") == "engine" and r["scene"] == scene]
    cols = sorted({(r["threads"], r["kernel"]) for r in rows}, key=lambda c: (c[0], ORDER.index(c[1])))
    threads = sorted({t for t, _ in cols})
    cell = {(r["n"], r["threads"], r["kernel"]): r["particle_steps_per_s"] for r in rows}
    head = ["N", "listed pairs / disc"] + [f"{k}, {t}" for t, k in cols] + \
           [f"fastest on {t} (x serial on 1)" for t in threads]
    lines = []
    for n in sorted({r["n"] for r in rows}):
        ppd = next(r["pairs_listed"] / n for r in rows if r["n"] == n)
        out = [f"{n:,}", f"{ppd:.2f}"]
        out += [f"{cell[(n, t, k)] / 1e6:.2f} M" if (n, t, k) in cell else "" for t, k in cols]
        base = cell.get((n, 1, "serial"))
        for t in threads:
            mine = {k: v for (m, th, k), v in cell.items() if m == n and th == t}
            best = max(mine, key=mine.get)
            out.append(f"{best} ({mine[best] / base:.2f})" if base else best)
        lines.append(out)
    return markdown_table(head, lines)


def estimate_table(rows: list[dict]) -> str:
    """Markdown: the estimate rows (measured, model and estimate microseconds per step)."""
    rows = sorted((r for r in rows if r.get("what") == "estimate"),
                  key=lambda r: (r["n"], r["threads"], ORDER.index(r["kernel"])))
    head = ["N", "kernel, threads", "listed pairs / disc", "measured (us/step)",
            "model (us/step)", "measured / model", "measured / estimate", "start-up (s)"]
    lines = []
    for r in rows:
        lines.append([
            f"{r['n']:,}", f"{r['kernel']}, {r['threads']}", f"{r['pairs_per_disc']:.2f}",
            f"{r['us_per_step_measured']:.1f}", f"{r['us_per_step_model']:.1f}",
            f"{r['ratio_to_model']:.2f}", f"{r['ratio_to_estimate']:.2f}",
            f"{r['start_up_s']:.1f}"])
    return markdown_table(head, lines)


def tables(rows: list[dict]) -> str:
    """Every table the rows hold, each under a heading line."""
    out = []
    for scene in sorted({r["scene"] for r in rows if r.get("what") == "engine"}):
        out.append(f"engine, {scene} scene (particle-steps/s; columns: kernel, threads)\n\n"
                   + engine_table(rows, scene))
    if any(r.get("what") == "estimate" for r in rows):
        out.append("estimate against the start of real runs\n\n" + estimate_table(rows))
    if not out:
        raise ValueError("no engine or estimate rows in the files")
    return "\n".join(out)  # each table ends in a newline


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m taichi_dem.tools.bench_table",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("files", nargs="+", help="saved `taichi-dem bench --json` output")
    args = ap.parse_args(argv)
    try:
        sys.stdout.write(tables(read_rows(args.files)))
    except (OSError, ValueError) as exc:
        print(f"bench_table: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
