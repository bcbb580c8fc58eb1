"""Cells companion file ``RUN.cells.h5`` and the ``taichi-dem cells RUN.h5`` command.

Layout (schema "taichi-dem-cells", version 1):

* root attributes: ``schema``, ``version``, ``source`` (run file path), ``radius`` (m),
  ``n_load_steps`` (steps analysed: the ones recorded so far, so a run in progress works);
* ``steps/step_NNNN`` (one group per load step, NNNN = load-step row): datasets ``order`` (F,),
  ``area`` (F,) m^2, ``area_over_vg`` (F,), ``aspect_ratio`` (F,), ``orientation`` (F,) rad,
  ``centroid`` (F,2) m, ``encloses_floating`` (F,) bool, ``members`` (sum c,),
  ``member_offsets`` (F+1,); attributes: the :meth:`CellResult.summary` scalars, the volume fit
  (``fit_*``, :func:`taichi_dem.analysis.stats.cell_statistics`) and the load-step row (``p_ext``,
  ``P_star``, ``p``, ``e``, ``load_step`` index, ``snapshot``);
* ``summary/<column>`` (S,) datasets: the same scalars, one row per analysed load step.

The file is written to a temporary name and moved into place, so readers never see half a file.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import h5py
import numpy as np

from taichi_dem.analysis.cells import find_cells
from taichi_dem.analysis.stats import cell_statistics

__all__ = ["MissingDataError", "cells_path", "analyse_run", "write_cells_file", "load_cells",
           "cells_command", "SCHEMA", "VERSION"]

SCHEMA = "taichi-dem-cells"
VERSION = 1
_ROW_KEYS = ("p_ext", "P_star", "p", "e", "mu")
_ARRAYS = ("order", "area", "area_over_vg", "aspect_ratio", "orientation", "centroid",
           "encloses_floating", "members", "member_offsets")


class MissingDataError(FileNotFoundError):
    """The cells companion file does not exist (run ``taichi-dem cells RUN.h5``)."""


def cells_path(run_path: str | os.PathLike) -> Path:
    """``run.h5`` -> ``run.cells.h5`` (same folder)."""
    p = Path(run_path)
    stem = p.name[:-3] if p.name.endswith(".h5") else p.name
    return p.with_name(stem + ".cells.h5")


def _open_run(run_path: str):
    from taichi_dem.storage.reader import RunReader   # lazy: h5py SWMR reader owned by snapshot.py
    return RunReader(run_path)


def analyse_run(run_path: str) -> tuple[float, list[dict]]:
    """Cells of every recorded load step's equilibrated snapshot.

    Returns (radius m, [ {"summary": dict of scalars, "arrays": dict of arrays} per step ]).
    """
    if not Path(run_path).exists():
        raise FileNotFoundError(f"run file {run_path} does not exist")
    with _open_run(run_path) as run:
        radius = float(run.radius)
        rows = run.load_steps()
        n = int(np.asarray(rows["index"]).shape[0]) if "index" in rows else 0
        out = []
        for i in range(n):
            snap = run.load_step_snapshot(i)
            res = find_cells(snap.state.position, snap.state.box, snap.contacts.pairs, radius=radius)
            s = res.summary()
            s.update(cell_statistics(res))
            s["load_step"] = int(rows["index"][i])
            s["snapshot"] = int(rows["snapshot"][i]) if "snapshot" in rows else -1
            for k in _ROW_KEYS:
                if k in rows:
                    s[k] = float(rows[k][i])
            arrays = {k: getattr(res, k) for k in _ARRAYS}
            out.append({"summary": s, "arrays": arrays})
    return radius, out


def write_cells_file(path: Path, run_path: str, radius: float, steps: list[dict]) -> Path:
    """Write the companion file atomically (temporary file + os.replace)."""
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    try:
        with h5py.File(tmp, "w") as f:
            f.attrs.update({"schema": SCHEMA, "version": VERSION, "source": str(run_path),
                            "radius": radius, "n_load_steps": len(steps)})
            g = f.create_group("steps")
            for k, st in enumerate(steps):
                sg = g.create_group(f"step_{k:04d}")
                for name, arr in st["arrays"].items():
                    sg.create_dataset(name, data=np.asarray(arr))
                sg.attrs.update(st["summary"])
            tab = f.create_group("summary")
            cols = list(steps[0]["summary"]) if steps else []
            for c in cols:
                vals = [st["summary"][c] for st in steps]
                data = np.array(vals, dtype=h5py.string_dtype()) if isinstance(vals[0], str) else np.array(vals)
                tab.create_dataset(c, data=data)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def _py(v):
    if isinstance(v, bytes):
        return v.decode()
    if isinstance(v, np.generic):
        return v.item()
    return v


def load_cells(run_path: str | os.PathLike) -> list[dict]:
    """Per-load-step dicts (summary scalars + per-cell arrays) from ``RUN.cells.h5``.

    Raises MissingDataError when the companion file is missing, ValueError for a wrong schema.
    """
    path = cells_path(run_path)
    if not path.exists():
        raise MissingDataError(f"cells file {path} not found; run `taichi-dem cells {run_path}` first")
    with h5py.File(path, "r") as f:
        if f.attrs.get("schema") != SCHEMA:
            raise ValueError(f"{path}: schema {f.attrs.get('schema')!r}, expected {SCHEMA!r}")
        if int(f.attrs.get("version", -1)) != VERSION:
            raise ValueError(f"{path}: version {f.attrs.get('version')!r}, expected {VERSION}")
        out = []
        for name in sorted(f["steps"]):
            g = f["steps"][name]
            d = {k: _py(v) for k, v in g.attrs.items()}
            d.update({k: g[k][()] for k in g})
            out.append(d)
    return out


def _json_safe(v):
    v = _py(v)
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def cells_command(run_path: str, as_json: bool, out: str | None) -> int:
    """``taichi-dem cells RUN.h5 [--json] [--out F]``: analyse, write the companion file, report.

    Prints one JSON object per load step with ``--json`` (non-finite numbers as null), else a
    short table. Returns the exit status 0.
    """
    radius, steps = analyse_run(run_path)
    path = Path(out) if out else cells_path(run_path)
    write_cells_file(path, run_path, radius, steps)
    if as_json:
        for st in steps:
            print(json.dumps({k: _json_safe(v) for k, v in st["summary"].items()}))
    else:
        cols = ("load_step", "p_ext", "n_cells", "z", "c_mean", "euler", "area_residual_rel",
                "non_disc_faces", "aspect_ratio_mean", "fit_alpha", "fit_preferred")
        print(" ".join(f"{c:>14}" for c in cols))
        for st in steps:
            s = st["summary"]
            print(" ".join(f"{s.get(c, float('nan')):>14.6g}" if not isinstance(s.get(c), str)
                           else f"{s[c]:>14}" for c in cols))
        print(f"wrote {path} ({len(steps)} load steps)")
    return 0
