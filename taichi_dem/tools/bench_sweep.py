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

``--rounds K`` repeats the three phases K times, each round in another order (the phases
rotated: sequential/bare/sweep, then bare/sweep/sequential, ...), so that a drift of the host's
speed (a shared VM: the same run's wall moved by up to 50 % between phases minutes apart) falls
on every phase alike; each round's ratios use that round's phases only, and the result reports
every round and the median of each number over the rounds. Each round's numbers are written to
its folder (``round.json``) as it ends.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from taichi_dem.tools.sweep import load_sweep
from taichi_dem.tools.sweep_run import run_sweep

QUICK = Path(__file__).resolve().parents[2] / "runs" / "quick.toml"


PHASES = ("sequential", "bare", "sweep")
MEDIAN_KEYS = ("sequential_total_s", "bare_wall_s", "sweep_wall_s", "speedup", "bare_speedup",
               "sweep_vs_bare", "ideal_speedup", "overhead_per_run_s", "overhead_upper_s",
               "cluster_start_s")


def phase_orders(rounds: int) -> list[tuple[str, ...]]:
    """The order of the three phases in each round: :data:`PHASES` rotated by one each round."""
    return [PHASES[k % 3:] + PHASES[:k % 3] for k in range(rounds)]


def medians(per_round: list[dict]) -> dict:
    """The median over the rounds of each of :data:`MEDIAN_KEYS`."""
    return {k: float(np.median([r[k] for r in per_round])) for k in MEDIAN_KEYS}


def bench_sweep(out: Path, runs: int = 4, workers: int = 2, base: Path = QUICK,
                rounds: int = 1) -> dict:
    """Run the measurement (module docstring) into ``out``; returns the numbers: those of the
    median over the rounds at the top level, every round's under ``"rounds"``."""
    if rounds < 1 or runs < 1 or workers < 1:
        raise ValueError(f"rounds = {rounds}, runs = {runs}, workers = {workers}: need each >= 1")
    out.mkdir(parents=True, exist_ok=True)
    sweep_file = out / "bench.toml"
    sweep_file.write_text(f'base = "{base}"\n[grid]\n"system.seed" = {list(range(1, runs + 1))}\n')
    sweep = load_sweep(sweep_file)
    per_round = []
    for k, order in enumerate(phase_orders(rounds)):
        where = out if rounds == 1 else out / f"round{k + 1}"
        res = one_round(sweep, where, workers, order)
        res.update(runs=runs, workers=workers, base=str(base), round=k + 1, order=list(order))
        (where / "round.json").write_text(json.dumps(res) + "\n")  # kept if a later round is cut
        per_round.append(res)
    return {"runs": runs, "workers": workers, "base": str(base), "n_rounds": rounds,
            "sweep_rc": max(r["sweep_rc"] for r in per_round), **medians(per_round),
            "rounds": per_round}


def one_round(sweep, out: Path, workers: int, order) -> dict:
    """The three phases of one round in ``order``: their walls and the ratios between them."""
    def command(run, phase):
        cfg = out / phase / f"{run.name}.toml"
        cfg.parent.mkdir(parents=True, exist_ok=True)
        cfg.write_text(run.config.to_toml())
        return [sys.executable, "-m", "taichi_dem.cli", "run", str(cfg), "--out",
                str(out / phase / run.name), "--quiet", "--overwrite"]

    got = {}
    for phase in order:
        if phase == "sequential":
            sequential = []
            for run in sweep.runs:
                t0 = time.perf_counter()
                subprocess.run(command(run, "sequential"), check=True)
                sequential.append(time.perf_counter() - t0)
            got["sequential"] = sequential
        elif phase == "bare":
            got["bare"] = side_by_side([command(run, "bare") for run in sweep.runs], workers)
        else:
            if (out / "sweep").exists():  # a fresh sweep each time: nothing skipped as done
                shutil.rmtree(out / "sweep")
            t0 = time.perf_counter()
            rc = run_sweep(sweep, out / "sweep", workers=workers, quiet=True)
            got["sweep"] = (rc, time.perf_counter() - t0)
    sequential, (bare_wall, bare), (rc, wall) = got["sequential"], got["bare"], got["sweep"]
    runs = len(sweep.runs)
    manifest = json.loads((out / "sweep" / "manifest.json").read_text())
    start = manifest["invocations"][-1]["executor_start_s"]
    process = [r["wall_s"] for r in manifest["runs"]]
    chain, on_chain = list_schedule(process, workers)
    return {"sweep_rc": rc,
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
    ap.add_argument("--rounds", type=int, default=1,
                    help="repeat the three phases, rotated, and report medians (module docstring)")
    args = ap.parse_args(argv)
    for key in ("runs", "workers", "rounds"):
        if getattr(args, key) < 1:
            ap.error(f"--{key} {getattr(args, key)}: need >= 1")
    res = bench_sweep(Path(args.out), args.runs, args.workers, args.base.resolve(), args.rounds)
    print(json.dumps(res))
    for r in res["rounds"]:
        print(f"round {r['round']} ({' / '.join(r['order'])}): one after another "
              f"{r['sequential_total_s']:.1f} s, bare {r['bare_wall_s']:.1f} s, sweep "
              f"{r['sweep_wall_s']:.1f} s: speed-up {r['speedup']:.2f}x, bare {r['bare_speedup']:.2f}x")
    print(f"median of {res['n_rounds']} round(s): {res['runs']} runs: one after another {res['sequential_total_s']:.1f} s, sweep on "
          f"{res['workers']} workers {res['sweep_wall_s']:.1f} s: speed-up {res['speedup']:.2f}x; "
          f"cluster start {res['cluster_start_s']:.1f} s, scheduler overhead per run "
          f"{res['overhead_per_run_s']:.2f} s (with the load imbalance {res['overhead_upper_s']:.2f} s); "
          f"the sweep's processes with no overhead: {res['ideal_speedup']:.2f}x; bare processes "
          f"{res['workers']} at a time, no scheduler: {res['bare_wall_s']:.1f} s, "
          f"{res['bare_speedup']:.2f}x (the sweep reaches {100 * res['sweep_vs_bare']:.0f} % of it)")
    return 0 if res["sweep_rc"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
