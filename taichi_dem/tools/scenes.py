"""Benchmark scenes shared by ``taichi-dem bench`` (:mod:`.bench`) and its LAMMPS twin
(:mod:`.bench_lammps`).

The dense scene: N discs (paper parameters, DLVO on, mu = 0.5) on a triangular lattice of spacing
0.98 * 2R with random vacancies to a packing fraction of 0.8 and a small jitter
(:func:`dense_scene`), relaxed under the stress servo at P* = 0.32 (:func:`relaxed_scene`).
The loose scene: the start of an oedometer run (random placement at packing fraction 0.15,
:func:`~taichi_dem.protocol.initial.random_loose`) compacting under the servo at the program's
first pressure P* = 0.02 (:func:`relaxed_scene` with ``scene="loose"``).
Taichi is imported only by the functions that build a Simulation.
"""

from __future__ import annotations

import math

import numpy as np

from taichi_dem.config import Config
from taichi_dem.protocol.initial import random_loose

__all__ = ["SCENES", "dense_scene", "bench_config", "start_servo", "relaxed_scene"]

SCENES = {"dense": 0.32, "loose": 0.02}  # scene -> P* of its servo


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


def bench_config(n: int, arch: str, threads: int, kernel: str,
                 balance: str = "adaptive", precision: str = "f64") -> Config:
    """The default config at ``n`` discs on the given backend (arch, threads, step kernel, the
    persistent team's split) and floating-point precision."""
    return Config().replace(system={"n": n}, backend={"arch": arch, "threads": threads,
                                                      "kernel": kernel, "balance": balance},
                            numerics={"precision": precision})


def start_servo(sim, cfg: Config, scene: str = "dense") -> None:
    """Stress servo of ``sim`` at the scene's P* (:data:`SCENES`) with the rate cap of ``cfg``'s
    inertial number."""
    from taichi_dem.engine.controller import rate_cap

    p_ext = SCENES[scene] * sim.model.pressure_scale
    sim.set_servo(p_ext, rate_cap(p_ext, sim.model.mass, cfg.controller.max_inertial_number))


def relaxed_scene(n: int = 9000, relax: int = 20000, arch: str = "cpu", threads: int = 1,
                  scene: str = "dense"):
    """The ``scene`` ("dense" or "loose", module docstring) run under its servo for ``relax``
    steps: a Simulation (Taichi is initialised for ``arch`` and ``threads``)."""
    from taichi_dem.engine import backend
    from taichi_dem.engine.simulation import Simulation

    if scene not in SCENES:
        raise ValueError(f"scene = {scene!r}: allowed {sorted(SCENES)}")
    cfg = bench_config(n, arch, threads, "auto")
    backend.init(arch, threads, cfg.numerics.precision)
    if scene == "dense":
        pos, box = dense_scene(n, cfg.physics.radius)
    else:
        pos, box = random_loose(n, cfg.physics.radius, cfg.system.packing_fraction)
    sim = Simulation(cfg, pos, box, warn=lambda *a: None)
    start_servo(sim, cfg, scene)
    sim.run(relax)
    return sim
