"""``taichi-dem bench``: engine speed on a dense cohesive packing (a measurement, not a test).

The scene: N discs (paper parameters, DLVO on, mu = 0.5) on a triangular lattice of spacing
0.98 * 2R with random vacancies to a packing fraction of 0.8 and a small jitter, relaxed under
the stress servo at P* = 0.32 for ``relax`` steps (not timed, once). Each measurement loads the
relaxed state (with its tangential history) into a fresh Simulation for one (threads, kernel)
setting and times ``steps`` steps (best of ``repeat``) after a warm-up that also triggers every
kernel compilation. The compile time is the wall time of the first call (JIT; Taichi's offline
cache makes later runs faster). ``--what lammps`` runs the same relaxed scene in LAMMPS
(``bench_lammps.py``).
"""

from __future__ import annotations

import json
import math
import time

import numpy as np


def dense_scene(n: int, radius: float, packing_fraction: float = 0.8, seed: int = 0):
    """(position (n, 2) m, box (2,) m): a jittered, vacancy-diluted triangular lattice."""
    spacing = 0.98 * 2 * radius
    phi_full = math.pi * radius**2 / (spacing**2 * math.sqrt(3) / 2)
    sites = n * phi_full / packing_fraction
    nx = max(4, int(round(math.sqrt(sites * 2 / math.sqrt(3)))))
    ny = max(4, int(math.ceil(sites / nx)))
    ny += ny % 2
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    pos = np.stack([(i + 0.5 * (j % 2)) * spacing, j * spacing * math.sqrt(3) / 2], -1).reshape(-1, 2)
    box = np.array([nx * spacing, ny * spacing * math.sqrt(3) / 2])
    rng = np.random.default_rng(seed)
    keep = np.sort(rng.choice(len(pos), size=n, replace=False))
    pos = pos[keep] + rng.normal(0.0, 0.03 * radius, (n, 2))
    return np.mod(pos, box), box


def _bench_config(n: int, arch: str, threads: int, kernel: str):
    from taichi_dem.config import Config

    return Config().replace(system={"n": n}, backend={"arch": arch, "threads": threads,
                                                      "kernel": kernel})


def _servo(sim, cfg):
    from taichi_dem.engine.controller import rate_cap

    p_ext = 0.32 * sim.model.pressure_scale
    sim.set_servo(p_ext, rate_cap(p_ext, sim.model.mass, cfg.controller.max_inertial_number))


def relaxed_scene(n: int = 9000, relax: int = 20000, arch: str = "cpu", threads: int = 1):
    """The bench scene relaxed under the servo for ``relax`` steps: a Simulation (Taichi is
    initialised for ``arch`` and ``threads``)."""
    from taichi_dem.engine import backend
    from taichi_dem.engine.simulation import Simulation

    cfg = _bench_config(n, arch, threads, "auto")
    backend.init(arch, threads, cfg.numerics.precision)
    pos, box = dense_scene(n, cfg.physics.radius)
    sim = Simulation(cfg, pos, box, warn=lambda *a: None)
    _servo(sim, cfg)
    sim.run(relax)
    return sim


def bench_engine(n: int = 9000, threads=(1, 2), steps: int = 2000, relax: int = 20000,
                 repeat: int = 3, arch: str = "cpu", kernels=("auto",)) -> list[dict]:
    """One measurement dict per (thread count, kernel) (see module docstring)."""
    from taichi_dem.engine import backend
    from taichi_dem.engine.simulation import Simulation

    state = relaxed_scene(n, relax, arch, 1).state()
    results = []
    for th in threads:
        for kernel in kernels:
            cfg = _bench_config(n, arch, th, kernel)
            backend.init(arch, th, cfg.numerics.precision)
            t0 = time.perf_counter()
            sim = Simulation(cfg, state.position, state.box, warn=lambda *a: None)
            sim.set_state(state)
            _servo(sim, cfg)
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
        elif r.get("what") == "engine":
            print(f"engine n={r['n']} threads={r['threads']} kernel={r['kernel']}: "
                  f"{r['steps_per_s']:,.0f} steps/s, "
                  f"{r['particle_steps_per_s'] / 1e6:.1f} M particle-steps/s "
                  f"({r['us_per_step']:.0f} us/step), compile {r['compile_s']:.1f} s, "
                  f"mean contacts {r['mean_contacts']:.2f}, {r['pairs_listed']} listed pairs, "
                  f"{r['rebuilds_per_1000_steps']:.2f} rebuilds/1000 steps")
        elif r.get("what") == "lammps":
            print(f"lammps n={r['n']} ranks={r['ranks']}: {r['steps_per_s']:,.0f} steps/s, "
                  f"{r['particle_steps_per_s'] / 1e6:.1f} M particle-steps/s "
                  f"({r['us_per_step']:.0f} us/step); pressure at the start "
                  f"{r['pressure_lammps']:.9g} N/m (taichi-dem {r['pressure_taichi_dem']:.9g})")
        else:
            print(json.dumps(r))


def bench_command(args) -> int:
    rows: list[dict] = []
    what = args.what
    threads = tuple(args.threads) if args.threads else (1, 2)
    if what in ("engine", "all"):
        kernels = ("serial", "parallel") if args.kernel == "both" else (args.kernel,)
        rows += bench_engine(args.n, threads, args.steps, args.relax, arch=args.arch,
                             kernels=kernels)
    if what in ("cells", "all"):
        from taichi_dem.tools.bench_cells import bench_cells
        rows += [{"what": "cells", **r} for r in bench_cells(json=False)]
    if what in ("render", "all"):
        from taichi_dem.pictures.render import bench_render
        rows += [{"what": "render", **r} for r in bench_render(json=False)]
    if what == "lammps":
        from taichi_dem.tools.bench_lammps import bench_lammps
        rows += bench_lammps(args.n, ranks=threads, steps=args.steps, relax=args.relax)
    _print(rows, args.json)
    return 0
