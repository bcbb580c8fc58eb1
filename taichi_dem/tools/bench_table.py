"""Markdown tables of saved ``taichi-dem bench --json`` rows (a report, nothing is measured).

``python -m taichi_dem.tools.bench_table ROWS.jsonl [ROWS2.jsonl ...]``

Lines that are not JSON objects (Taichi's banner on stdout) are skipped. Engine rows give one
table per scene, arch and precision: a row per N, a column per (threads, kernel) in M particle-steps/s, and the
fastest kernel on each thread count with its speed over the serial kernel on one thread (where
each kernel wins). Estimate rows (``bench --what estimate``) give the measured cost per step of
the start of a real run against the step cost model and the run-time estimate. LAMMPS rows
(``bench --what lammps``) give one line per bench invocation: our fastest kernel on each thread
count beside LAMMPS on as many MPI ranks, and how far the two codes' forces on the same state
are apart. Phase rows (``bench --what phases``) give where each team member's step goes.
Profile rows (``bench --what profile``) give a line per step kernel: the wall time a step, the
tasks' time in it (the rest is launches, Python and the thread pool's dispatch), the task
launches a step and the three costliest tasks. Load-step rows of whole runs (``taichi-dem summary RUN.h5 --json``, a file per run) give the
runs end to end: a line per load step with each run's wall time and the first run's over it.
``--table`` picks one kind (engine rows saved with LAMMPS rows repeat an N per
invocation, so their engine table would keep only the last).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys

import numpy as np

from taichi_dem.tools.markdown import table as markdown_table

ORDER = ("serial", "persistent", "parallel")
KINDS = ("engine", "estimate", "lammps", "phases", "profile", "runs")


def read_rows(paths) -> list[dict]:
    """The JSON objects of the files at ``paths``, one per line, in order, each with the file's
    name under "source"; other lines skipped."""
    rows = []
    for path in paths:
        with open(path, encoding="utf-8") as f:
            for number, line in enumerate(f, 1):
                if line.startswith("{"):
                    try:
                        row = json.loads(line)
                    except json.JSONDecodeError as exc:
                        raise ValueError(f"{path}:{number}: not a JSON row ({exc})") from None
                    row.setdefault("source", os.path.basename(path))
                    rows.append(row)
    return rows


def _setting(row: dict) -> tuple[str, str, str, str]:
    """(scene, arch, precision, sums) of an engine row: rows from before the arch and precision
    keys ran on the CPU in f64; sums is "" but for a parallel-kernel row whose backend.sums is
    not the arch's default (blocks on a GPU, serial on the CPU)."""
    arch = row.get("arch", "cpu")
    default = "serial" if arch == "cpu" else "blocks"
    sums = row.get("sums", default) if row.get("kernel") == "parallel" else default
    return (row["scene"], arch, row.get("precision", "f64"), "" if sums == default else sums)


def engine_table(rows: list[dict], scene: str, arch: str = "cpu", precision: str = "f64",
                 sums: str = "") -> str:
    """Markdown: N x (threads, kernel) particle-steps/s of the engine rows of ``scene`` on
    ``arch`` in ``precision`` (with the parallel kernel's ``sums`` where not the default)."""
    rows = [r for r in rows if r.get("what") == "engine"
            and _setting(r) == (scene, arch, precision, sums)]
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


def invocations(rows: list[dict]) -> list[list[dict]]:
    """The rows split into bench invocations: ``bench --what lammps`` writes its engine rows,
    then its LAMMPS rows, so a new invocation starts at an engine row after a LAMMPS row (or
    at a new file)."""
    groups: list[list[dict]] = []
    for r in rows:
        if r.get("what") not in ("engine", "lammps"):
            continue
        last = groups[-1][-1] if groups else None
        if (last is None or r["source"] != last["source"]
                or (r["what"] == "engine" and last["what"] == "lammps")):
            groups.append([])
        groups[-1].append(r)
    return [g for g in groups if any(r["what"] == "lammps" for r in g)]


def _side_by_side(rows: list[dict]) -> tuple[list[int], list[dict]]:
    """The MPI rank counts measured, and per bench invocation with LAMMPS rows: its file,
    commit, machine and N, our fastest kernel per thread count t (``ours[t] = (rate,
    kernel)``), LAMMPS per rank count (``lammps[t] = rate``), in particle-steps/s, the largest
    per-disc force difference (F0) and the relative pressure difference of the same state."""
    groups = invocations(rows)
    counts = sorted({r["ranks"] for g in groups for r in g if r["what"] == "lammps"})
    found = []
    for g in groups:
        lmp = {r["ranks"]: r for r in g if r["what"] == "lammps"}
        first = next(iter(lmp.values()))
        ours = [r for r in g if r["what"] == "engine" and r["n"] == first["n"]]
        best = {}
        for t in counts:
            mine = [r for r in ours if r["threads"] == t]
            if mine:
                top = max(mine, key=lambda r: r["particle_steps_per_s"])
                best[t] = (top["particle_steps_per_s"], top["kernel"])
        p_l, p_t = first["pressure_lammps"], first["pressure_taichi_dem"]
        found.append({"source": first["source"], "commit": first.get("commit") or "–",
                      "machine": next((r.get("machine", "") for r in ours), ""),
                      "n": first["n"], "ours": best,
                      "lammps": {t: r["particle_steps_per_s"] for t, r in lmp.items()},
                      "force_diff_max": max(r["force_diff_max"] for r in lmp.values()),
                      "pressure_diff": abs(p_t - p_l) / abs(p_l)})
    return counts, found


def lammps_table(rows: list[dict]) -> str:
    """Markdown: one line per bench invocation with LAMMPS rows: our fastest kernel on t
    threads and LAMMPS on t ranks (particle-steps/s), their ratio, ours on t threads over ours
    on the fewest, the largest per-disc force difference (in F0) and the relative difference of
    the pressures of the same state."""
    counts, found = _side_by_side(rows)
    head = ["file, commit", "machine", "N"]
    for t in counts:
        head += [f"ours, {t} (fastest kernel)", f"LAMMPS, {t}", f"ours / LAMMPS, {t}"]
    head += [f"ours, {t} / ours, {counts[0]}" for t in counts[1:]]
    head += ["force difference max (F0)", "pressure difference (relative)"]
    lines = []
    for f in found:
        out = [f"{f['source']}, {f['commit']}", f["machine"], f"{f['n']:,}"]
        for t in counts:
            best, theirs = f["ours"].get(t), f["lammps"].get(t)
            out.append(f"{best[0] / 1e6:.2f} M ({best[1]})" if best else "")
            out.append(f"{theirs / 1e6:.2f} M" if theirs else "")
            out.append(f"{best[0] / theirs:.1f}" if best and theirs else "")
        out += [f"{f['ours'][t][0] / f['ours'][counts[0]][0]:.2f}"
                if t in f["ours"] and counts[0] in f["ours"] else "" for t in counts[1:]]
        out += [f"{f['force_diff_max']:.1e}", f"{f['pressure_diff']:.1e}"]
        lines.append(out)
    return markdown_table(head, lines)


def lammps_summary(rows: list[dict]) -> str:
    """Markdown: per machine, over its invocations, the range and median of ours over LAMMPS
    on t threads / ranks and of ours on t threads over ours on the fewest."""
    counts, found = _side_by_side(rows)
    head = ["machine", "invocations"] + [f"ours / LAMMPS, {t}" for t in counts]
    head += [f"ours, {t} / ours, {counts[0]}" for t in counts[1:]]

    def spread(values: list[float], digits: int) -> str:
        if len(values) < 2:
            return "".join(f"{v:.{digits}f}" for v in values)
        return (f"{min(values):.{digits}f}–{max(values):.{digits}f} "
                f"(median {float(np.median(values)):.{digits}f})")

    lines = []
    for machine in sorted({f["machine"] for f in found}):
        mine = [f for f in found if f["machine"] == machine]
        out = [machine, str(len(mine))]
        out += [spread([f["ours"][t][0] / f["lammps"][t] for f in mine
                        if t in f["ours"] and t in f["lammps"]], 1) for t in counts]
        out += [spread([f["ours"][t][0] / f["ours"][counts[0]][0] for f in mine
                        if t in f["ours"] and counts[0] in f["ours"]], 2) for t in counts[1:]]
        lines.append(out)
    return markdown_table(head, lines)


def phases_table(rows: list[dict]) -> str:
    """Markdown: a line per (N, threads, member) of the phase rows, microseconds a step."""
    from taichi_dem.engine.phase_clock import PHASES

    rows = sorted((r for r in rows if r.get("what") == "phases"),
                  key=lambda r: (r.get("scene", "dense"), r["n"], r["threads"],
                                 r.get("balance", "equal"), r["member"]))
    head = ["scene", "N", "threads", "balance", "member"] + list(PHASES) + ["team", "wall",
                                                                           "split"]
    lines = [[r.get("scene", "dense"), f"{r['n']:,}", str(r["threads"]),
              r.get("balance", "equal"), str(r["member"])]
             + [f"{r[p + '_us']:.1f}" for p in PHASES]
             + [f"{r['us_per_step_team']:.1f}", f"{r['us_per_step_wall']:.1f}",
                " / ".join(f"{f:.3f}" for f in r["split"]) if r.get("split") else ""]
             for r in rows]
    return markdown_table(head, lines)


def task_label(name: str) -> str:
    """A Taichi profiler task name without its compile counters:
    ``_step_parallel_c128_3_kernel_3_range_for`` -> ``_step_parallel #3 range_for``."""
    m = re.fullmatch(r"(.+?)_c\d+_\d+_kernel_(\d+)_(\w+)", name)
    return f"{m[1]} #{m[2]} {m[3]}" if m else name


def profile_table(rows: list[dict]) -> str:
    """Markdown: a line per (scene, arch, precision, N, threads, kernel, sums) of the profile
    rows (rows from before ``backend.sums`` summed serially)."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        if r.get("what") == "profile":
            key = (r.get("scene", "dense"), r["arch"], r["precision"], r["n"], r["threads"],
                   ORDER.index(r["kernel"]), r.get("sums", "serial"))
            groups.setdefault(key, []).append(r)
    head = ["scene", "arch", "precision", "N", "threads", "kernel", "sums", "wall (us a step)",
            "tasks (us a step)", "tasks / wall", "task launches a step", "costliest tasks (us a step)"]
    lines = []
    for key in sorted(groups):
        wall = next(r for r in groups[key] if r["task"] == "(wall)")
        tasks = sorted((r for r in groups[key] if r["task"] != "(wall)"),
                       key=lambda r: -r["us_per_step"])
        top = "; ".join(f"{task_label(r['task'])} {r['us_per_step']:.1f}" for r in tasks[:3])
        lines.append([key[0], key[1], key[2], f"{key[3]:,}", str(key[4]), ORDER[key[5]], key[6],
                      f"{wall['us_per_step']:.1f}", f"{wall['tasks_us_per_step']:.1f}",
                      f"{wall['tasks_us_per_step'] / wall['us_per_step']:.2f}",
                      f"{sum(r['launches_per_step'] for r in tasks):.2f}", top])
    return markdown_table(head, lines)


def _is_load_step(row: dict) -> bool:
    return "what" not in row and {"index", "steps", "wall_s"} <= row.keys()


def runs_table(rows: list[dict]) -> str:
    """Markdown: runs end to end from their load-step rows (``taichi-dem summary RUN --json``,
    one file a run): a line per load step and a total, with the steps of the first run, whether
    every run took the same steps, each run's wall seconds and the first run's wall over it."""
    runs: dict[str, list[dict]] = {}
    for r in rows:
        if _is_load_step(r):
            runs.setdefault(r["source"], []).append(r)
    names = list(runs)
    first = runs[names[0]]
    label = {name: name.removesuffix(".jsonl") for name in names}
    if any(len(runs[name]) != len(first) for name in names):
        raise ValueError("runs table: the runs have different numbers of load steps "
                         + str({name: len(runs[name]) for name in names}))
    head = (["load step", "steps", "same steps"] + [f"wall (s), {label[name]}" for name in names]
            + [f"{label[names[0]]} / {label[name]}" for name in names[1:]])
    lines = []
    for k in range(len(first) + 1):
        if k < len(first):
            steps = [runs[name][k]["steps"] for name in names]
            walls = [runs[name][k]["wall_s"] for name in names]
            step = str(first[k]["index"] + 1)
        else:
            steps = [sum(r["steps"] for r in runs[name]) for name in names]
            walls = [sum(r["wall_s"] for r in runs[name]) for name in names]
            step = "all"
        lines.append([step, f"{steps[0]:,}", "yes" if len(set(steps)) == 1 else "no"]
                     + [f"{w:.1f}" for w in walls] + [f"{walls[0] / w:.2f}" for w in walls[1:]])
    return markdown_table(head, lines)


def tables(rows: list[dict], kind: str | None = None) -> str:
    """Every table the rows hold (or those of ``kind``: one of :data:`KINDS`), each under a
    heading line."""
    if kind is not None and kind not in KINDS:
        raise ValueError(f"table kind {kind!r}: allowed {KINDS}")
    out = []
    if kind in (None, "engine"):
        settings = {_setting(r) for r in rows if r.get("what") == "engine"}
        for scene, arch, precision, sums in sorted(
                settings, key=lambda s: (s[0], s[1] != "cpu", s[1], s[2] != "f64", s[3])):
            where = "" if (arch, precision) == ("cpu", "f64") else f", {arch}, {precision}"
            where += f", parallel kernel's sums {sums}" if sums else ""
            out.append(f"engine, {scene} scene{where} (particle-steps/s; columns: kernel, "
                       "threads)\n\n" + engine_table(rows, scene, arch, precision, sums))
    if kind in (None, "estimate") and any(r.get("what") == "estimate" for r in rows):
        out.append("estimate against the start of real runs\n\n" + estimate_table(rows))
    if kind in (None, "lammps") and any(r.get("what") == "lammps" for r in rows):
        out.append("side by side with LAMMPS (particle-steps/s; t = our threads = LAMMPS's MPI "
                   "ranks)\n\n" + lammps_table(rows) + "\nover the invocations above, per "
                   "machine\n\n" + lammps_summary(rows))
    if kind in (None, "phases") and any(r.get("what") == "phases" for r in rows):
        out.append("where the persistent kernel's step goes (us a step; a wait is the barrier "
                   "after the phase before it)\n\n" + phases_table(rows))
    if kind in (None, "profile") and any(r.get("what") == "profile" for r in rows):
        out.append("where a step kernel's time goes (Taichi's kernel profiler; its timers slow "
                   "the step)\n\n" + profile_table(rows))
    if kind in (None, "runs") and any(_is_load_step(r) for r in rows):
        out.append("runs end to end (wall seconds of each load step; steps of the first run)\n\n"
                   + runs_table(rows))
    if not out:
        raise ValueError(f"no {kind or 'engine, estimate, lammps, phases, profile or load-step'} rows in "
                         "the files")
    return "\n".join(out)  # each table ends in a newline


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m taichi_dem.tools.bench_table",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("files", nargs="+", help="saved `taichi-dem bench --json` output")
    ap.add_argument("--table", choices=KINDS, help="only the tables of this kind of row")
    args = ap.parse_args(argv)
    try:
        sys.stdout.write(tables(read_rows(args.files), args.table))
    except (OSError, ValueError) as exc:
        print(f"bench_table: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
