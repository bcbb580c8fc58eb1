"""Sweep throughput (a measurement, not a test): ``python -m taichi_dem.tools.bench_sweep --out DIR``.

The same ``runs`` runs of ``runs/quick.toml`` (seeds 1..runs) twice: one after another, each
``taichi-dem run`` alone, then as one ``taichi-dem sweep`` on a local cluster of ``workers``
workers. Reported: the wall time of each, the speed-up (sequential total / sweep wall), the
cluster start time, and the scheduler overhead per run: the time the sweep spends outside the
simulation processes. The processes' own walls (``run_process_s``, from the manifest) are laid
out as the sweep hands them out, in order, each to the worker that frees first; the longest
worker chain of that schedule is what the processes alone need, and the overhead per run is
(sweep wall - cluster start - that chain) / (runs on that chain). ``overhead_upper_s`` is the
simpler (sweep wall - cluster start - sum of the process walls / workers) / (runs / workers),
which also counts the load imbalance of unequal runs. ``ideal_speedup`` is the speed-up with no
overhead at all (sequential total / the chain): what the two processes running side by side,
slower than alone on a shared machine, allow.

Between the two, the same runs as bare ``taichi-dem run`` processes, ``workers`` at a time (the
next starts when one ends; no Dask): ``bare_speedup`` (sequential total / that wall) is what the
machine gives side by side without any scheduler, and ``sweep_vs_bare`` the sweep's share of it.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

from taichi_dem.tools.sweep import load_sweep
from taichi_dem.tools.sweep_run import run_sweep

QUICK = Path(__file__).resolve().parents[2] / "runs" / "quick.toml"


def bench_sweep(out: Path, runs: int = 4, workers: int = 2, base: Path = QUICK) -> dict:
    """Run the measurement (module docstring) into ``out``; returns the numbers."""
    out.mkdir(parents=True, exist_ok=True)
    sweep_file = out / "bench.toml"
    sweep_file.write_text(f'base = "{base}"\n[grid]\n"system.seed" = {list(range(1, runs + 1))}\n')
    sweep = load_sweep(sweep_file)
    def command(run, phase):
        cfg = out / phase / f"{run.name}.toml"
        cfg.parent.mkdir(parents=True, exist_ok=True)
        cfg.write_text(run.config.to_toml())
        return [sys.executable, "-m", "taichi_dem.cli", "run", str(cfg), "--out",
                str(out / phase / run.name), "--quiet", "--overwrite"]

    sequential = []
    for run in sweep.runs:
        t0 = time.perf_counter()
        subprocess.run(command(run, "sequential"), check=True)
        sequential.append(time.perf_counter() - t0)
    bare_wall, bare = side_by_side([command(run, "bare") for run in sweep.runs], workers)
    t0 = time.perf_counter()
    rc = run_sweep(sweep, out / "sweep", workers=workers, quiet=True)
    wall = time.perf_counter() - t0
    manifest = json.loads((out / "sweep" / "manifest.json").read_text())
    start = manifest["invocations"][-1]["executor_start_s"]
    process = [r["wall_s"] for r in manifest["runs"]]
    chain, on_chain = list_schedule(process, workers)
    return {"runs": runs, "workers": workers, "base": str(base), "sweep_rc": rc,
            "sequential_s": sequential, "sequential_total_s": sum(sequential), "sweep_wall_s": wall,
            "speedup": sum(sequential) / wall, "cluster_start_s": start,
            "run_process_s": process, "process_chain_s": chain,
            "ideal_speedup": sum(sequential) / chain,
            "bare_s": bare, "bare_wall_s": bare_wall, "bare_speedup": sum(sequential) / bare_wall,
            "sweep_vs_bare": bare_wall / wall,
            "overhead_per_run_s": (wall - start - chain) / on_chain,
            "overhead_upper_s": (wall - start - sum(process) / workers) / (runs / workers)}


def side_by_side(commands: list[list[str]], workers: int) -> tuple[float, list[float]]:
    """Run the commands as processes, ``workers`` at a time, each next one started when one
    ends: (wall time of all, wall time of each), s. A failed command raises."""
    t0 = time.perf_counter()
    todo = list(enumerate(commands))
    running: dict[int, tuple[subprocess.Popen, float]] = {}
    walls = [0.0] * len(commands)
    while todo or running:
        while todo and len(running) < workers:
            k, cmd = todo.pop(0)
            running[k] = (subprocess.Popen(cmd), time.perf_counter())
        time.sleep(0.05)
        for k, (proc, start) in list(running.items()):
            if proc.poll() is not None:
                if proc.returncode != 0:
                    raise subprocess.CalledProcessError(proc.returncode, proc.args)
                walls[k] = time.perf_counter() - start
                del running[k]
    return time.perf_counter() - t0, walls


def list_schedule(durations: list[float], workers: int) -> tuple[float, int]:
    """The durations handed out in order, each to the worker that frees first: (the longest
    worker's total, the number of tasks it ran)."""
    load = [(0.0, 0)] * workers
    for d in durations:
        k = min(range(workers), key=lambda w: load[w][0])
        load[k] = (load[k][0] + d, load[k][1] + 1)
    return max(load)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m taichi_dem.tools.bench_sweep",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="work directory (runs are written there)")
    ap.add_argument("--runs", type=int, default=4)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--base", type=Path, default=QUICK, help="scene config (default runs/quick.toml)")
    args = ap.parse_args(argv)
    res = bench_sweep(Path(args.out), args.runs, args.workers, args.base.resolve())
    print(json.dumps(res))
    print(f"{res['runs']} runs: one after another {res['sequential_total_s']:.1f} s, sweep on "
          f"{res['workers']} workers {res['sweep_wall_s']:.1f} s: speed-up {res['speedup']:.2f}x; "
          f"cluster start {res['cluster_start_s']:.1f} s, scheduler overhead per run "
          f"{res['overhead_per_run_s']:.2f} s (with the load imbalance {res['overhead_upper_s']:.2f} s); "
          f"the sweep's processes with no overhead: {res['ideal_speedup']:.2f}x; bare processes "
          f"{res['workers']} at a time, no scheduler: {res['bare_wall_s']:.1f} s, "
          f"{res['bare_speedup']:.2f}x (the sweep reaches {100 * res['sweep_vs_bare']:.0f} % of it)")
    return 0 if res["sweep_rc"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
