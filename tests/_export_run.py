"""A small run file for the export tests, written with the storage writer directly (no engine).

Imported explicitly by tests/test_export*.py (not a pytest conftest). Discs of the paper's
radius (R = 5 nm) on a jittered triangular lattice with a few vacancies, compressed slightly so
that neighbours overlap; the contacts are the brute-force minimum-image pairs closer than 2R,
with random normal and tangential forces; random velocities and spins. Snapshots::

    0 periodic (load step 0)   1 load step 0 (row 0)   2 periodic (load step 1)
    3 load step 1 (row 1)      4 periodic (load step 2, no row yet: p_ext unknown)

Disc 0 sits at x = Lx (1 - 1e-12) in every frame: on the box edge once rounded to float32.
"""

from __future__ import annotations

import math
import os

import numpy as np

from taichi_dem.config import from_dict
from taichi_dem.protocol.table import CONTROLLER_NAMES, LOAD_STEP_COLUMNS
from taichi_dem.state import Contacts, ControllerState, State
from taichi_dem.storage.snapshot import Snapshot
from taichi_dem.storage.writer import RunWriter

RADIUS = 5e-9
DENSITY = 1500.0  # config default, kg/m^3
MASS = DENSITY * math.pi * RADIUS**2 * 1.0  # a disc of thickness 1 m (mass_model "disc")
INERTIA = 0.5 * MASS * RADIUS**2
P_EXT = (1e-4, 2e-4)  # N/m of load steps 0 and 1
KINDS = ("periodic", "load_step", "periodic", "load_step", "periodic")
LOAD_STEP = (0, 0, 1, 1, 2)


def lattice(nx: int = 10, ny: int = 10, seed: int = 0, squeeze: float = 1.0):
    """(positions (N, 2) m, box (2,) m) of a jittered triangular lattice with 3 vacancies."""
    rng = np.random.default_rng(seed)
    a = 2 * RADIUS * 0.995 * squeeze
    box = np.array([nx * a, ny * a * math.sqrt(3) / 2])
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    x = np.stack([(i + 0.5 * (j % 2)) * a, j * a * math.sqrt(3) / 2], axis=-1).reshape(-1, 2)
    x = np.delete(x, [17, 45, 46], axis=0)  # vacancies: larger cells
    x = np.mod(x + rng.normal(0, 0.004 * RADIUS, x.shape) + 0.25 * a, box)
    x[0, 0] = box[0] * (1 - 1e-12)
    return x, box


def touching_pairs(x: np.ndarray, box: np.ndarray):
    """(pairs (M, 2) i < j, branch (M, 2) m): brute-force minimum-image pairs closer than 2R."""
    d = x[None, :, :] - x[:, None, :]
    d -= box * np.round(d / box)
    r = np.linalg.norm(d, axis=-1)
    i, j = np.nonzero(np.triu(r < 2 * RADIUS, k=1))
    return np.stack([i, j], axis=1), d[i, j]


def make_run(path, with_cells: bool = True, physics: dict | None = None) -> list[dict]:
    """Write the run file at ``path`` (and its cells file); returns per snapshot the SI arrays
    written: position, velocity, angular_velocity, box, pairs, normal_force, tangential_force,
    branch, step, time, kind, load_step."""
    cfg = from_dict({"physics": dict(physics or {}), "system": {"n": 97}})
    rng = np.random.default_rng(1)
    written = []
    with RunWriter(path, cfg.to_dict(), cfg.to_toml(), 97, CONTROLLER_NAMES, LOAD_STEP_COLUMNS) as w:
        for k, (kind, ls) in enumerate(zip(KINDS, LOAD_STEP)):
            x, box = lattice(squeeze=1.0 - 0.002 * k)
            pairs, branch = touching_pairs(x, box)
            m, n = len(pairs), len(x)
            rec = dict(position=x, velocity=rng.normal(0, 0.01, (n, 2)),
                       angular_velocity=rng.normal(0, 1e6, n), box=box, pairs=pairs,
                       normal_force=rng.normal(1e-11, 2e-11, m),
                       tangential_force=rng.normal(0, 5e-12, m), branch=branch,
                       step=10_000 * (k + 1), time=7.9e-4 * (k + 1), kind=kind, load_step=ls)
            state = State(x, rec["velocity"], rec["angular_velocity"], box, np.zeros(2),
                          step=rec["step"], time=rec["time"])
            contacts = Contacts(pairs, rec["normal_force"], rec["tangential_force"], branch)
            snap_index = w.write_snapshot(Snapshot(state, contacts, kind=kind, load_step=ls,
                                                   controller=ControllerState(load_step=ls).as_dict()))
            if kind == "load_step":
                row = {c: 0 for c in LOAD_STEP_COLUMNS}
                row.update(index=ls, p_ext=P_EXT[ls], snapshot=snap_index, equilibrated=1)
                w.write_load_step(row)
            written.append(rec)
    if with_cells:
        from taichi_dem.analysis.run_cells import write_run_cells

        write_run_cells(os.fspath(path), None)
    return written
