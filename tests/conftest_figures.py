"""Small seeded run files (and their cells) for the figure and report tests.

Imported explicitly by tests/test_figures.py and tests/test_report.py (not a pytest conftest).
Run files are written with ``taichi_dem.storage.runfile.RunWriter`` from a seeded packing
(``taichi_dem.analysis.packings.jammed_packing``) with made-up load-step rows: the box shrinks a little
per step and a decreasing fraction of the contacts is removed, so cells get smaller and more
numerous with the step, like in the paper.
"""

from __future__ import annotations

import os

import numpy as np

from taichi_dem.analysis.packings import jammed_packing
from taichi_dem.analysis.run_cells import write_run_cells
from taichi_dem.protocol.table import CONTROLLER_NAMES, LOAD_STEP_COLUMNS
from taichi_dem.state import Contacts, ControllerState, State
from taichi_dem.storage.snapshot import Snapshot
from taichi_dem.storage.writer import RunWriter

RADIUS = 1.0e-6


def make_run_file(path, mu: float = 0.5, n_steps: int = 4, n: int = 300, seed: int = 0,
                  with_cells: bool = True) -> str:
    x0, box0, pairs0, _ = jammed_packing(n, seed=seed, radius=RADIUS)
    n_disc = len(x0)
    config = {"physics": {"radius": RADIUS, "mu": mu}, "system": {"n": n_disc}}
    toml = f"[physics]\nradius = {RADIUS}\nmu = {mu}\n\n[system]\nn = {n_disc}\n"
    rng = np.random.default_rng(seed + 1)
    with RunWriter(path, config, toml, n_disc, CONTROLLER_NAMES, LOAD_STEP_COLUMNS) as w:
        for i in range(n_steps):
            f = 1.0 - 0.004 * i
            box = box0 * f
            x = x0 * f
            keep = rng.random(len(pairs0)) >= 0.25 * (n_steps - 1 - i) / max(n_steps - 1, 1)
            pr = pairs0[keep]
            d = x[pr[:, 1]] - x[pr[:, 0]]
            br = d - box * np.round(d / box)
            m = len(pr)
            p_ext = 1e-3 * 2.0 ** i
            state = State(x, np.zeros((n_disc, 2)), np.zeros(n_disc), box, np.zeros(2),
                          step=1000 * (i + 1), time=1e-6 * (i + 1))
            contacts = Contacts(pr, rng.lognormal(np.log(1e-9 * (i + 1)), 0.7, m), np.zeros(m), br)
            k = w.write_snapshot(Snapshot(state, contacts, kind="load_step", load_step=i,
                                          controller=ControllerState(load_step=i).as_dict()))
            z = 2 * m / n_disc
            row = {c: 0 for c in LOAD_STEP_COLUMNS}
            row.update(index=i, p_ext=p_ext, P_star=p_ext * 2 * RADIUS / 1e-9,
                       p=p_ext * (1 + 0.01 * i), sxx=p_ext, syy=p_ext, sxy=0.0,
                       e=0.6 - 0.05 * i, e_union=0.62 - 0.05 * i, static=1, z=z,
                       z_without_rattlers=z + 0.1,
                       rattler_fraction=0.02, max_overlap_over_R=0.01, kinetic_energy=1e-20,
                       equilibrated=1, steps=1000, wall_s=2.0, snapshot=k, mu=mu)
            w.write_load_step(row)
    if with_cells:
        write_run_cells(path)
    return os.fspath(path)
