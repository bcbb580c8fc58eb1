"""Benchmark scenes shared by ``taichi-dem bench`` (:mod:`.bench`) and its LAMMPS twin
(:mod:`.bench_lammps`).

The scene: N discs (paper parameters, DLVO on, mu = 0.5) on a triangular lattice of spacing
0.98 * 2R with random vacancies to a packing fraction of 0.8 and a small jitter
(:func:`dense_scene`), relaxed under the stress servo at P* = 0.32 (:func:`relaxed_scene`).
Taichi is imported only by the functions that build a Simulation.
"""

from __future__ import annotations

import math

import numpy as np

from taichi_dem.config import Config

__all__ = ["dense_scene", "bench_config", "start_servo", "relaxed_scene"]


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


def bench_config(n: int, arch: str, threads: int, kernel: str) -> Config:
    """The default config at ``n`` discs on the given backend (arch, threads, step kernel)."""
    return Config().replace(system={"n": n}, backend={"arch": arch, "threads": threads,
                                                      "kernel": kernel})


def start_servo(sim, cfg: Config) -> None:
    """Stress servo of ``sim`` at P* = 0.32 with the rate cap of ``cfg``'s inertial number."""
    from taichi_dem.engine.controller import rate_cap

    p_ext = 0.32 * sim.model.pressure_scale
    sim.set_servo(p_ext, rate_cap(p_ext, sim.model.mass, cfg.controller.max_inertial_number))


def relaxed_scene(n: int = 9000, relax: int = 20000, arch: str = "cpu", threads: int = 1):
    """The bench scene relaxed under the servo for ``relax`` steps: a Simulation (Taichi is
    initialised for ``arch`` and ``threads``)."""
    from taichi_dem.engine import backend
    from taichi_dem.engine.simulation import Simulation

    cfg = bench_config(n, arch, threads, "auto")
    backend.init(arch, threads, cfg.numerics.precision)
    pos, box = dense_scene(n, cfg.physics.radius)
    sim = Simulation(cfg, pos, box, warn=lambda *a: None)
    start_servo(sim, cfg)
    sim.run(relax)
    return sim
