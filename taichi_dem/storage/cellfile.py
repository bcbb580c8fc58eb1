"""Cells companion file ``RUN.cells.h5``: the file format only (what is in it is computed by
:mod:`taichi_dem.analysis.run_cells`).

Layout (schema "taichi-dem-cells", version 2; version 1 had one fixed-x_min tail fit ``fit_*`` and
no vertex ellipses, order classes or bond-normalised tail):

* root attributes: ``schema``, ``version``, ``source`` (run file path), ``radius`` (m),
  ``n_load_steps`` (steps analysed: the ones recorded so far, so a run in progress works);
* ``steps/step_NNNN`` (one group per analysed load step, NNNN = its position in the file): one
  dataset per array of that step (per cell, or per order class) and one attribute per scalar;
* ``summary/<name>`` (S,) datasets: every scalar, one row per analysed load step.

Scalars are Python or numpy ints, floats, bools or strings; every step has the same scalar names.
The file is written through :func:`taichi_dem.storage.durable.atomic_write`, so readers never see
half a file.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Mapping, Sequence

import h5py
import numpy as np

from taichi_dem.storage.durable import atomic_write

__all__ = ["MissingDataError", "cells_path", "write_cells_file", "load_cells", "analysed_steps",
           "SCHEMA", "VERSION"]

SCHEMA = "taichi-dem-cells"
VERSION = 2
_SCALAR_TYPES = (int, float, bool, str, np.integer, np.floating, np.bool_)


class MissingDataError(FileNotFoundError):
    """The cells companion file does not exist (run ``taichi-dem cells RUN.h5``)."""


def cells_path(run_path: str | os.PathLike) -> Path:
    """``run.h5`` -> ``run.cells.h5`` (same folder)."""
    p = Path(run_path)
    stem = p.name[:-3] if p.name.endswith(".h5") else p.name
    return p.with_name(stem + ".cells.h5")


def _check_steps(steps: Sequence[tuple[Mapping, Mapping]]) -> None:
    """Same scalar names in every step, scalars of a storable type: ValueError otherwise."""
    names = list(steps[0][0]) if steps else []
    for k, (scalars, _) in enumerate(steps):
        if list(scalars) != names:
            raise ValueError(f"steps[{k}]: scalar names {sorted(scalars)} differ from step 0's "
                             f"{sorted(names)}; every step must have the same scalars")
        for name, v in scalars.items():
            if not isinstance(v, _SCALAR_TYPES):
                raise ValueError(f"steps[{k}]: scalar {name!r} is {v!r} ({type(v).__name__}); "
                                 "allowed: int, float, bool or str")


def _write(tmp: Path, source: str, radius: float, steps) -> None:
    with h5py.File(tmp, "w") as f:
        f.attrs.update({"schema": SCHEMA, "version": VERSION, "source": source,
                        "radius": float(radius), "n_load_steps": len(steps)})
        g = f.create_group("steps")
        for k, (scalars, arrays) in enumerate(steps):
            sg = g.create_group(f"step_{k:04d}")
            for name, arr in arrays.items():
                sg.create_dataset(name, data=np.asarray(arr))
            sg.attrs.update(scalars)
        tab = f.create_group("summary")
        for c in (steps[0][0] if steps else ()):
            vals = [scalars[c] for scalars, _ in steps]
            data = np.array(vals, dtype=h5py.string_dtype()) if isinstance(vals[0], str) else np.array(vals)
            tab.create_dataset(c, data=data)


def write_cells_file(path: str | os.PathLike, source: str | os.PathLike, radius: float,
                     steps: Sequence[tuple[Mapping, Mapping]]) -> Path:
    """Write the companion file ``path`` atomically.

    source: the run file analysed; radius: disc radius R (m); steps: one (scalars, arrays) pair
    per analysed load step, scalars {name: int | float | bool | str}, arrays {name: array}.
    Raises ValueError (naming the step and the scalar) before writing anything.
    """
    _check_steps(steps)
    return atomic_write(path, lambda tmp: _write(tmp, str(source), radius, steps))


def _py(v):
    if isinstance(v, bytes):
        return v.decode()
    if isinstance(v, np.generic):
        return v.item()
    return v


def analysed_steps(run_path: str | os.PathLike) -> int | None:
    """How many load steps the companion file of ``run_path`` holds (None: no such file)."""
    path = cells_path(run_path)
    if not path.exists():
        return None
    with h5py.File(path, "r") as f:
        return int(f.attrs["n_load_steps"])


def load_cells(run_path: str | os.PathLike) -> list[dict]:
    """Per-load-step dicts (the scalars and the per-cell arrays of each step, in file order)
    of the companion file of ``run_path``.

    Raises MissingDataError when the companion file is missing, ValueError for a wrong schema or
    version.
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
