"""The cells of a run: every recorded load step's equilibrated snapshot through
:func:`~taichi_dem.analysis.cells.find_cells`, the vertex ellipses and
:func:`~taichi_dem.analysis.stats.cell_statistics`, kept as
:class:`~taichi_dem.analysis.results.LoadStepCells` in the companion file ``RUN.cells.h5``
(:mod:`taichi_dem.storage.cellfile`). A run still in progress gives the steps recorded so far.
"""

from __future__ import annotations

import os
from pathlib import Path

from taichi_dem.analysis.cells import find_cells
from taichi_dem.analysis.results import ROW_COLUMNS, LoadStepCells
from taichi_dem.storage.cellfile import cells_path, write_cells_file
from taichi_dem.storage.reader import RunReader

__all__ = ["analyse_run", "write_run_cells"]


def analyse_run(run_path: str | os.PathLike) -> tuple[float, list[LoadStepCells]]:
    """(disc radius R in m, one :class:`LoadStepCells` per recorded load step) of a run file.

    Raises FileNotFoundError when the run file does not exist, ValueError when its load-step
    table lacks a column kept with the cells (index, snapshot, ROW_COLUMNS).
    """
    if not Path(run_path).exists():
        raise FileNotFoundError(f"run file {run_path} does not exist")
    need = ("index", "snapshot", *ROW_COLUMNS)
    with RunReader(run_path) as run:
        missing = [c for c in need if c not in run.columns]
        if missing:
            raise ValueError(f"{run_path}: the load-step table has no column {missing}; the cells "
                             f"keep {list(need)}")
        radius = run.radius
        rows = run.load_steps()
        out = []
        for i in range(rows["index"].shape[0]):
            snap = run.load_step_snapshot(i)
            res = find_cells(snap.state.position, snap.state.box, snap.contacts.pairs, radius=radius)
            row = {"load_step": int(rows["index"][i]), "snapshot": int(rows["snapshot"][i]),
                   **{k: float(rows[k][i]) for k in ROW_COLUMNS}}
            out.append(LoadStepCells.from_cells(row, res, snap.state.position, snap.state.box,
                                                snap.contacts.branch))
    return radius, out


def write_run_cells(run_path: str | os.PathLike,
                    out: str | os.PathLike | None = None) -> tuple[Path, list[LoadStepCells]]:
    """Analyse ``run_path`` and write its cells file to ``out`` (default ``RUN.cells.h5`` beside
    it); returns (the file's path, the per-step records)."""
    radius, steps = analyse_run(run_path)
    path = write_cells_file(out if out is not None else cells_path(run_path), run_path, radius,
                            [(st.scalars(), st.arrays()) for st in steps])
    return path, steps
