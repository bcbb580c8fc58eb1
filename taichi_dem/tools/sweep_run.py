"""``taichi-dem sweep SWEEP.toml --out DIR``: the runs of a sweep file (:mod:`.sweep`) on Dask
(:mod:`.executor`), restartable, with their results written as they finish (docs/sweeps.md).

``DIR/runs/<name>/`` is a normal run folder (``config.toml``, ``run.h5``, ``log.txt``, frames
and figures as the run's config says) plus ``sweep.log`` (the run command's output, one block per
attempt). Each run is one Dask task that starts ``python -m taichi_dem.cli run`` as a child
process (:func:`~.executor.run_process`), with ``--resume`` when the run file exists; after a
run whose config does not render, the task writes its cells file (``run.cells.h5``, which
``taichi-dem ensemble`` reads).

Restart: a run whose file holds every load step of its program (and its cells file, and its
report when it renders) is done and not submitted again; any other run with a file is resumed
from its last snapshot (a worker killed mid-run loses the steps since then). A run whose process
was killed or crashed is tried again up to ``--retries`` times; exit codes 2 (refused: e.g. its
file holds a different config), 3 (blow-up) and 4 (write failed, e.g. a full disk:
``failed-resumable``) are final for this invocation, the sweep goes on with the others.

Written as runs start and finish (each atomically): ``DIR/manifest.json`` (the sweep file text,
the base config, per run: status, attempts, steps, load steps, wall time, host, the last line of
a failure), ``DIR/sweep.csv`` (one row per run and load step: the run name, the value of every
key the sweep sets, then every ``summary`` column, the union over the runs, then the cell
quantities of ``taichi-dem ensemble`` once a run's cells file is written), ``DIR/sweep.log``
and a progress line (runs done / running / failed, ETA).
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from taichi_dem import exitcodes
from taichi_dem.analysis.results import read_cells
from taichi_dem.analysis.run_cells import write_run_cells
from taichi_dem import config as config_mod
from taichi_dem.engine.model import build_model
from taichi_dem.protocol.estimate import estimate_run
from taichi_dem.protocol.program import pressure_program
from taichi_dem.protocol.progress import Progress
from taichi_dem.protocol.resume import resume_config
from taichi_dem.protocol.table import summary_columns
from taichi_dem.storage import locks
from taichi_dem.storage.attrs import flatten
from taichi_dem.storage.cellfile import analysed_steps
from taichi_dem.storage.durable import atomic_write, atomic_write_bytes
from taichi_dem.storage.reader import RunReader
from taichi_dem.tools.ensemble import cell_columns
from taichi_dem.tools.executor import Executor, TaskFailed, announce, run_process, security
from taichi_dem.tools.sweep import Run, Sweep, load_sweep, run_toml

RUN_FILE = "run.h5"
MANIFEST = "manifest.json"
CSV_FILE = "sweep.csv"
FINAL = {exitcodes.OK: "done", exitcodes.WRITE_FAILED: "failed-resumable",
         exitcodes.BAD_INPUT: "failed", exitcodes.SIMULATION: "failed"}
LOCK_WAIT_S = 60.0  # how long a task waits for a killed attempt's writer to be gone, s


# ----------------------------------------------------------------------------- one run
def run_state(run: Run, run_dir: Path) -> str:
    """"done", "partial" (a run file to resume, or a finished run without its cells or report)
    or "new"."""
    path = run_dir / RUN_FILE
    if not path.exists():
        return "new"
    try:
        with RunReader(path) as reader:
            stored = config_mod.from_dict(reader.config)
            recorded = reader.n_load_steps
        resume_config(stored, run.config, str(path))
    except (ValueError, OSError):  # the task's resume reports what is wrong with it
        return "partial"
    cfg = run.config
    if recorded < len(pressure_program(cfg, build_model(cfg, warn=lambda *a: None).pull_off)):
        return "partial"
    if analysed_steps(path) != recorded:
        return "partial"
    if cfg.output.render and not (run_dir / "report.html").exists():
        return "partial"
    return "done"


def _wait_no_writer(path: Path) -> None:
    """Wait (bounded) until no live process holds the run file's writer lock: a retried task may
    start while the killed attempt's child is still being reaped."""
    deadline = time.monotonic() + LOCK_WAIT_S
    while True:
        try:
            locks.check_not_live(path)
            return
        except ValueError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)


def run_task(spec: dict) -> dict:
    """The Dask task of one run (runs on a worker). ``spec``: name, dir, config (path of its
    config.toml), threads, render. Returns {name, status, rc, wall_s, host, steps, load_steps,
    message}; raises TaskFailed for an exit that a retry may mend (killed, crashed)."""
    announce("start", name=spec["name"])
    run_dir = Path(spec["dir"])
    path = run_dir / RUN_FILE
    _wait_no_writer(path)
    argv = [sys.executable, "-m", "taichi_dem.cli", "run", spec["config"], "--out", str(run_dir),
            "--quiet", "--threads", str(spec["threads"])]
    if path.exists():
        argv.append("--resume")
    rc, wall, last = run_process(argv, run_dir / "sweep.log")
    if rc not in FINAL:
        raise TaskFailed(f"run {spec['name']}: exit {rc}: {last}")
    out = dict(name=spec["name"], status=FINAL[rc], rc=rc, wall_s=wall,
               host=os.uname().nodename, message="" if rc == exitcodes.OK else last)
    if rc == exitcodes.OK and not spec["render"]:
        try:
            write_run_cells(path)
        except (ValueError, OSError) as exc:
            out.update(status="failed", message=f"cells: {exc}")
    if path.exists():
        with RunReader(path) as reader:
            frames = reader.frames()
            out.update(steps=int(frames["step"][-1]) if len(frames["step"]) else 0,
                       load_steps=reader.n_load_steps)
    return out


# ----------------------------------------------------------------------------- results
def _csv_value(v) -> str:
    if isinstance(v, (bool, np.bool_)):
        return "true" if v else "false"
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_csv_value(x) for x in v) + "]"
    return str(v)


def sweep_csv(sweep: Sweep, tables: dict[str, dict]) -> str:
    """The text of ``sweep.csv`` (module docstring) from {run name: load-step table}."""
    keys = sweep.override_keys
    cols: list[str] = []
    for run in sweep.runs:
        if run.name in tables:
            cols += [c for c in summary_columns(tables[run.name]) if c not in cols]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["run", *keys, *cols])
    for run in sweep.runs:
        table = tables.get(run.name)
        if table is None:
            continue
        flat = flatten(run.config.to_dict())
        for i in range(len(table["index"])):
            w.writerow([run.name, *(_csv_value(flat[k]) for k in keys),
                        *(_csv_value(table[c][i]) if c in table else "" for c in cols)])
    return buf.getvalue()


def _read_table(run_dir: Path) -> dict | None:
    """The run's load-step table and, once its cells file exists, the ensemble's cell quantities
    as more columns (:func:`~taichi_dem.tools.ensemble.cell_columns`); None without a run file."""
    path = run_dir / RUN_FILE
    if not path.exists():
        return None
    with RunReader(path) as reader:
        table = reader.load_steps()
    try:
        cells = read_cells(path)
    except FileNotFoundError:  # not analysed yet (a partial run)
        return table
    return {**table, **cell_columns(cells, len(table["index"]))}


class Manifest:
    """``DIR/manifest.json``: the sweep and the state of each run (written atomically)."""

    def __init__(self, out: Path, sweep: Sweep):
        self.path = out / MANIFEST
        old = json.loads(self.path.read_text()) if self.path.exists() else {}
        before = {r["name"]: r for r in old.get("runs", [])}
        self.data = {
            "schema": "taichi-dem-sweep", "version": 1, "sweep_file": str(sweep.path.resolve()),
            "sweep_text": sweep.text, "base_file": str(sweep.base_path),
            "base_text": sweep.base_text, "base_config": sweep.base.to_dict(),
            "grid": sweep.grid, "set": sweep.set, "case": sweep.cases, "where": sweep.where,
            "cluster": sweep.cluster,
            "invocations": old.get("invocations", []),
            "runs": [{"name": r.name, "dir": f"runs/{r.name}",
                      "overrides": {k: flatten(r.config.to_dict())[k] for k in sweep.override_keys},
                      "status": "pending", "attempts": 0, "wall_s": 0.0, "host": "", "rc": None,
                      "steps": 0, "load_steps": 0, "message": "",
                      **{k: v for k, v in before.get(r.name, {}).items()
                         if k in ("attempts", "wall_s", "host", "rc", "steps", "load_steps")}}
                     for r in sweep.runs]}
        self.runs = {r["name"]: r for r in self.data["runs"]}

    def write(self) -> None:
        atomic_write_bytes(self.path, (json.dumps(self.data, indent=1, default=list) + "\n").encode())


# ----------------------------------------------------------------------------- the command
def _estimates(sweep: Sweep) -> dict[str, dict]:
    return {r.name: estimate_run(r.config) for r in sweep.runs}


def _duration(s: float) -> str:
    return f"{s:.0f} s" if s < 120 else f"{s / 60:.1f} min" if s < 7200 else f"{s / 3600:.1f} h"


def dry_run(sweep: Sweep, out: Path, workers: int, as_json: bool, stdout) -> int:
    """Print the runs, their state in ``out`` and the a-priori estimate on ``stdout``; run
    nothing."""
    est = _estimates(sweep)
    states = {r.name: run_state(r, out / "runs" / r.name) for r in sweep.runs}
    lines = []
    if as_json:
        lines = [json.dumps({"name": r.name, "grid": r.grid, "state": states[r.name],
                             "estimated_steps": est[r.name]["steps"],
                             "estimated_s": est[r.name]["seconds"]}, default=list)
                 for r in sweep.runs]
    else:
        width = max(len(r.name) for r in sweep.runs)
        lines.append(f"sweep {sweep.path}: {len(sweep.runs)} runs from {sweep.base_path.name} "
                     f"into {out}")
        lines.append(f"{'run':<{width}}  {'state':<8} {'est. steps':>10}  est. time")
        lines += [f"{r.name:<{width}}  {states[r.name]:<8} {est[r.name]['steps']:>10.3g}  "
                  f"{_duration(est[r.name]['seconds'])}" for r in sweep.runs]
        todo = sum(est[r.name]["seconds"] for r in sweep.runs if states[r.name] != "done")
        lines.append(f"to do: {sum(s != 'done' for s in states.values())} runs, ~{_duration(todo)} "
                     f"of one core (the measured step cost of each run's kernel), ~{_duration(todo / workers)} "
                     f"on {workers} workers (a-priori estimate, good to a factor ~2)")
    print("\n".join(lines), file=stdout)
    return exitcodes.OK


class _Status:
    """The progress line: runs done / running / failed and the ETA (a-priori estimates scaled by
    the measured/estimated wall time of the finished runs, over the workers)."""

    def __init__(self, manifest: Manifest, est: dict, progress: Progress, workers: int):
        self.m, self.est, self.progress, self.workers = manifest, est, progress, workers
        self.started: dict[str, float] = {}

    def show(self) -> None:
        runs = self.m.runs.values()
        n = {s: sum(r["status"] == s for r in runs) for s in ("done", "running")}
        failed = sum(r["status"].startswith("failed") for r in runs)
        fin = [r for r in runs if r["status"] == "done" and r["wall_s"] > 0]
        scale = (sum(r["wall_s"] for r in fin) / sum(self.est[r["name"]]["seconds"] for r in fin)
                 if fin else 1.0)
        now = time.monotonic()
        left = sum(max(0.0, self.est[r["name"]]["seconds"] * scale
                       - (now - self.started.get(r["name"], now)))
                   for r in runs if r["status"] in ("pending", "running"))
        self.progress.line(f"sweep: {n['done']}/{len(self.m.runs)} done, {n['running']} running, "
                           f"{failed} failed, ETA {_duration(left / max(1, self.workers))}",
                           fraction=n["done"] / len(self.m.runs))


def check_only(sweep: Sweep, only) -> set[str] | None:
    """The run names of ``--only`` (None: all runs); ValueError naming the unknown ones."""
    if only is None:
        return None
    names = [r.name for r in sweep.runs]
    unknown = [n for n in only if n not in names]
    if unknown:
        raise ValueError(f"--only {unknown}: not runs of {sweep.path}; its runs are {names}")
    return set(only)


def run_sweep(sweep: Sweep, out: Path, scheduler=None, workers=None, threads: int = 1,
              retries: int = 2, tls=None, quiet: bool = False, as_json: bool = False,
              stdout=None, only: set[str] | None = None) -> int:
    """Run (or finish) every run of ``sweep`` into ``out``, or only the runs named in ``only``
    (the others are left as they are; module docstring; ``as_json``: one JSON object per run on
    ``stdout`` at the end); returns the exit code: OK when every run is done, FAILED
    otherwise."""
    out.mkdir(parents=True, exist_ok=True)
    manifest = Manifest(out, sweep)
    tables, specs = {}, {}
    for run in sweep.runs:
        run_dir = out / "runs" / run.name
        config_path = run_dir / "config.toml"
        atomic_write_bytes(config_path, run_toml(sweep, run).encode())
        entry = manifest.runs[run.name]
        if run_state(run, run_dir) == "done":
            entry["status"] = "done"
            tables[run.name] = _read_table(run_dir)
        elif only is None or run.name in only:
            specs[run.name] = dict(name=run.name, dir=str(run_dir.resolve()), threads=threads,
                                   config=str(config_path.resolve()),
                                   render=run.config.output.render)
    invocation = {"started": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "submitted": len(specs),
                  "skipped_done": len(tables)}
    manifest.data["invocations"].append(invocation)
    progress = Progress(out / "sweep.log", quiet)

    def publish():
        manifest.write()
        atomic_write(out / CSV_FILE, lambda tmp: tmp.write_text(sweep_csv(sweep, tables)))

    publish()
    progress.event(f"sweep {sweep.path}: {len(sweep.runs)} runs, {len(specs)} to run, "
                   f"{len(tables)} already done"
                   + (f", {len(sweep.runs) - len(specs) - len(tables)} left out by --only"
                      if only is not None else ""))
    try:
        if specs:
            _execute(sweep, out, specs, manifest, tables, progress, publish, invocation,
                     dict(scheduler=scheduler, workers=workers, cluster=sweep.cluster, security=tls,
                          threads_per_task=threads), retries)
    except BaseException:
        for entry in manifest.runs.values():
            if entry["status"] == "running":
                entry["status"] = "interrupted"
        manifest.write()
        raise
    finally:
        invocation["finished"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
        publish()
        progress.close()
    entries = [manifest.runs[r.name] for r in sweep.runs]
    bad = [e["name"] for e in entries if e["status"] != "done" and (only is None or e["name"] in only)]
    left = [e["name"] for e in entries if e["status"] != "done" and e["name"] not in bad]
    if as_json:
        for e in entries:
            print(json.dumps(e, default=list), file=stdout or sys.stdout)
    if not quiet:
        print(f"sweep: {len(entries) - len(bad) - len(left)}/{len(entries)} runs done in {out}"
              + (f"; not done: {', '.join(bad)} (see {out / MANIFEST})" if bad else "")
              + (f"; left out by --only: {', '.join(left)}" if left else ""),
              file=sys.stderr)
    return exitcodes.FAILED if bad else exitcodes.OK


def _execute(sweep, out, specs, manifest, tables, progress, publish, invocation, where,
             retries) -> None:
    est = _estimates(sweep)
    with Executor(**where) as ex:
        invocation.update(executor=ex.describe(), executor_start_s=ex.started_s)
        progress.event(f"running on {invocation['executor']} (started in {ex.started_s:.1f} s)")
        status = _Status(manifest, est, progress, ex.n_workers())
        finished: set[str] = set()

        def on_event(msg):
            if msg.get("kind") == "start" and msg.get("name") in set(specs) - finished:
                entry = manifest.runs[msg["name"]]
                entry.update(status="running", host=msg["host"], attempts=entry["attempts"] + 1)
                status.started[msg["name"]] = time.monotonic()
                manifest.write()
                status.show()

        for res in ex.map(run_task, specs, retries=retries, on_event=on_event):
            finished.add(res.key)
            entry = manifest.runs[res.key]
            if res.error is not None:
                entry.update(status="failed", message=res.error.splitlines()[0][:500], rc=None)
            else:
                r = res.result
                entry.update(status=r["status"], rc=r["rc"], host=r["host"], message=r["message"],
                             wall_s=entry["wall_s"] + r["wall_s"], steps=r.get("steps", 0),
                             load_steps=r.get("load_steps", 0))
            table = _read_table(out / "runs" / res.key)
            if table is not None:
                tables[res.key] = table
            publish()
            progress.event(f"run {res.key}: {entry['status']} (attempt {entry['attempts']}, "
                           f"{entry['load_steps']} load steps, {entry['wall_s']:.1f} s on "
                           f"{entry['host'] or '?'})" + (f": {entry['message']}" if entry["message"] else ""))
            status.show()


def sweep_command(args) -> int:
    """``taichi-dem sweep SWEEP.toml --out DIR [...]`` (cli.py parses the arguments)."""
    sweep = load_sweep(args.sweep_file)  # every run validated: nothing written before
    only = check_only(sweep, args.only)
    tls = security(args.tls_ca_file, args.tls_cert, args.tls_key)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise FileExistsError(f"--out {out} exists and is not a directory")
    stdout = sys.stdout
    # stdout is for the tables and JSON lines only: Taichi prints its banner there when the
    # engine's numpy twins (the pull-off force of the estimate) are first imported
    with contextlib.redirect_stdout(sys.stderr):
        if args.dry_run:
            workers = args.workers or (sweep.cluster or {}).get("jobs") or max(
                1, (os.cpu_count() or 1) // args.threads_per_run)
            return dry_run(sweep, out, workers, args.json, stdout)
        return run_sweep(sweep, out, scheduler=args.scheduler, workers=args.workers,
                         threads=args.threads_per_run, retries=args.retries, tls=tls,
                         quiet=args.quiet, as_json=args.json, stdout=stdout, only=only)
