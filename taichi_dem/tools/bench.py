"""``taichi-dem bench``: engine speed on a dense cohesive packing (a measurement, not a test).

The scene (:mod:`taichi_dem.tools.scenes`) is relaxed under the stress servo at P* = 0.32 for
``relax`` steps (not timed, once). Each measurement loads the relaxed state (with its tangential
history) into a fresh Simulation for one (threads, kernel) setting and times ``steps`` steps (best of ``repeat``) after a warm-up that also triggers every
kernel compilation. The compile time is the wall time of the first call (JIT; Taichi's offline
cache makes later runs faster). ``--what lammps`` runs the same relaxed scene in LAMMPS
(``bench_lammps.py``); ``--what cells`` and ``--what render`` run :mod:`.bench_cells` and
:mod:`.bench_render`.
"""

from __future__ import annotations

import json
import math
import time

import numpy as np

from taichi_dem.tools import bench_cells, bench_render
from taichi_dem.tools.bench_lammps import bench_lammps
from taichi_dem.tools.scenes import bench_config, relaxed_scene, start_servo


def bench_engine(n: int = 9000, threads=(1, 2), steps: int = 2000, relax: int = 20000,
                 repeat: int = 3, arch: str = "cpu", kernels=("auto",)) -> list[dict]:
    """One measurement dict per (thread count, kernel) (see module docstring)."""
    from taichi_dem.engine import backend
    from taichi_dem.engine.simulation import Simulation

    state = relaxed_scene(n, relax, arch, 1).state()
    results = []
    for th in threads:
        for kernel in kernels:
            cfg = bench_config(n, arch, th, kernel)
            backend.init(arch, th, cfg.numerics.precision)
            t0 = time.perf_counter()
            sim = Simulation(cfg, state.position, state.box, warn=lambda *a: None)
            sim.set_state(state)
            start_servo(sim, cfg)
            sim.run(1)
            compile_s = time.perf_counter() - t0
            sim.run(steps)  # warm-up: list rebuilds and disc sorts compiled too
            best = math.inf
            r0 = sim.nl.rebuilds
            for _ in range(repeat):
                t = time.perf_counter()
                sim.run(steps)
                best = min(best, time.perf_counter() - t)
            c = sim.contacts()
            results.append({
                "what": "engine", "n": n, "threads": th, "arch": arch,
                "kernel": "serial" if sim.serial else "parallel", "steps": steps,
                "steps_per_s": steps / best, "particle_steps_per_s": n * steps / best,
                "us_per_step": best / steps * 1e6, "compile_s": compile_s,
                "mean_contacts": 2 * len(c.pairs) / n, "pairs_listed": int(sim.nl.npairs[None]),
                "rebuilds_per_1000_steps": 1000 * (sim.nl.rebuilds - r0) / (repeat * steps),
                "packing_fraction": n * math.pi * cfg.physics.radius**2 / float(np.prod(sim.state(False).box)),
                "dt_s": sim.dt,
            })
    return results


def _print(rows: list[dict], as_json: bool):
    for r in rows:
        if as_json:
            print(json.dumps(r))
        elif r["what"] == "engine":
            print(f"engine n={r['n']} threads={r['threads']} kernel={r['kernel']}: "
                  f"{r['steps_per_s']:,.0f} steps/s, "
                  f"{r['particle_steps_per_s'] / 1e6:.1f} M particle-steps/s "
                  f"({r['us_per_step']:.0f} us/step), compile {r['compile_s']:.1f} s, "
                  f"mean contacts {r['mean_contacts']:.2f}, {r['pairs_listed']} listed pairs, "
                  f"{r['rebuilds_per_1000_steps']:.2f} rebuilds/1000 steps")
        elif r["what"] == "cells":
            print(bench_cells.format_row(r))
        elif r["what"] == "render":
            print(bench_render.format_row(r))
        else:
            print(f"lammps n={r['n']} ranks={r['ranks']}: {r['steps_per_s']:,.0f} steps/s, "
                  f"{r['particle_steps_per_s'] / 1e6:.1f} M particle-steps/s "
                  f"({r['us_per_step']:.0f} us/step); pressure at the start "
                  f"{r['pressure_lammps']:.9g} N/m (taichi-dem {r['pressure_taichi_dem']:.9g})")


def bench_command(args) -> int:
    rows: list[dict] = []
    what = args.what
    threads = tuple(args.threads) if args.threads else (1, 2)
    if what in ("engine", "all"):
        kernels = ("serial", "parallel") if args.kernel == "both" else (args.kernel,)
        rows += bench_engine(args.n, threads, args.steps, args.relax, arch=args.arch,
                             kernels=kernels)
    if what in ("cells", "all"):
        rows += bench_cells.bench_cells()
    if what in ("render", "all"):
        rows += bench_render.bench_render()
    if what == "lammps":
        rows += bench_lammps(args.n, ranks=threads, steps=args.steps, relax=args.relax)
    _print(rows, args.json)
    return 0
