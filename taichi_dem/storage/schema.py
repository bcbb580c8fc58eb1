"""Layout of the run file (schema ``taichi-dem-run``, version 2) and its consistency rules.

HOOMD-blue HDF5 writer style: every dataset resizable and chunked, all created up front because
SWMR forbids creating objects once ``swmr_mode`` is on::

    /                   attrs: schema, version, taichi_dem_version, units, config_toml (the full
                               TOML text), n_particles, created; config_history (JSON, only once
                               a resume replaced the config: the earlier ones, see writer.py)
    /config             attrs: the flattened config ("physics.radius" -> value; see attrs.py)
    /snapshots/         per frame (F,): step, time, load_step, kind (0 periodic, 1 load_step),
                        box (F,2), rate (F,2), position (F,N,2), velocity (F,N,2),
                        angular_velocity (F,N), controller (F,K) (attr ``names``: handed in by
                        the writer's caller), contact_start/contact_count (F,) into the
                        concatenated contact_pairs (M,2), contact_normal_force (M,),
                        contact_tangential_force (M,), contact_branch (M,2),
                        history_start/history_count (F,) into history_pairs (H,2),
                        history_displacement (H,2)
    /load_steps/        one (S,) dataset per column handed in by the writer's caller (attr
                        ``units`` each; group attr ``columns`` = their order); the columns
                        ``index`` (written last: the row count) and ``snapshot`` (the frame of
                        that load step) are required

Crash safety: a frame appends ragged data first, then the per-frame arrays, ``step`` last, each
dataset flushed in that order; a reader takes the number of complete frames from the shortest
per-frame dataset, so it never sees a frame whose data is missing. A load-step row is appended
with ``index`` last, the same way; a row whose snapshot is not complete is not complete either.

Version history: 1 had no ``rate`` dataset (the box strain rate was part of the controller
vector) and a fixed set of load-step columns; version 2 files describe their own columns.
"""

from __future__ import annotations

import contextlib
from typing import Any

import h5py
import numpy as np

from taichi_dem import __version__

SCHEMA = "taichi-dem-run"
SCHEMA_VERSION = 2
UNITS = ("SI: positions and branch vectors in m, velocities in m/s, angular velocities in rad/s, "
         "forces in N, 2D stresses and pressures in N/m, energies in J, time in s")
MODES = ("new", "overwrite", "resume")
KINDS = ("periodic", "load_step")
ROW_LAST = "index"  # load-step column written last; the number of complete rows
ROW_SNAPSHOT = "snapshot"  # load-step column naming the frame of the row
FRAME_LAST = "step"  # per-frame dataset written last
HISTORY_ATTR = "config_history"  # root attribute: configs replaced on resume (JSON list)

RAGGED_CONTACT = {
    "contact_pairs": ("i8", (2,), "1 (disc indices, i < j)"),
    "contact_normal_force": ("f8", (), "N (positive = repulsive)"),
    "contact_tangential_force": ("f8", (), "N (along t = (-n_y, n_x))"),
    "contact_branch": ("f8", (2,), "m (minimum-image x_j - x_i)"),
}
RAGGED_HISTORY = {
    "history_pairs": ("i8", (2,), "1 (disc indices)"),
    "history_displacement": ("f8", (2,), "m"),
}
RAGGED = (*RAGGED_CONTACT, *RAGGED_HISTORY)


class RunFileError(ValueError):
    """The run file is corrupt, not a taichi-dem run file, or does not match what was expected."""


def frame_specs(n: int, k: int) -> dict[str, tuple[str, tuple, str]]:
    """Per-frame datasets: name -> (dtype, trailing shape, units); insertion order is the write
    order, ``step`` last. n: particles, k: controller entries."""
    return {
        "contact_start": ("i8", (), "1 (offset into contact_*)"),
        "contact_count": ("i8", (), "1"),
        "history_start": ("i8", (), "1 (offset into history_*)"),
        "history_count": ("i8", (), "1"),
        "box": ("f8", (2,), "m"),
        "rate": ("f8", (2,), "1/s (box strain rate dL/(L dt))"),
        "position": ("f8", (n, 2), "m"),
        "velocity": ("f8", (n, 2), "m/s"),
        "angular_velocity": ("f8", (n,), "rad/s"),
        "controller": ("f8", (k,), "controller state (see attr names)"),
        "time": ("f8", (), "s"),
        "load_step": ("i8", (), "1 (-1 for none)"),
        "kind": ("i1", (), "0 periodic, 1 load_step"),
        FRAME_LAST: ("i8", (), "1 (global step count)"),
    }


FRAME_NAMES = tuple(frame_specs(1, 1))


def py(value: Any) -> Any:
    """An HDF5 attribute value as plain Python (str for bytes, lists for arrays)."""
    if isinstance(value, bytes):
        return value.decode()
    if isinstance(value, np.ndarray):
        return [py(v) for v in value.tolist()]
    if isinstance(value, np.generic):
        return value.item()
    return value


def column_names(f: h5py.File) -> list[str]:
    """The load-step columns of an open run file, in their stored order."""
    return [str(c) for c in py(f["load_steps"].attrs.get("columns", []))]


def check_schema(f: h5py.File, path) -> None:
    """Raise RunFileError unless ``f`` is a complete run file of this schema version."""
    schema = py(f.attrs.get("schema"))
    if schema != SCHEMA:
        raise RunFileError(f"{path} is not a taichi-dem run file: schema attribute is {schema!r}, "
                           f"expected {SCHEMA!r}")
    version = py(f.attrs.get("version"))
    if version != SCHEMA_VERSION:
        raise RunFileError(f"{path}: run file schema version {version!r}, this taichi-dem "
                           f"({__version__}) reads version {SCHEMA_VERSION}")
    missing = [f"snapshots/{n}" for n in (*FRAME_NAMES, *RAGGED) if f"snapshots/{n}" not in f]
    if "load_steps" in f:
        missing += [f"load_steps/{n}" for n in column_names(f) if n not in f["load_steps"]]
    else:
        missing.append("load_steps")
    if missing or "config" not in f:
        raise RunFileError(f"{path}: incomplete run file, missing {', '.join(missing) or 'config'}")


def _refresh(ds: h5py.Dataset) -> None:
    with contextlib.suppress(Exception):
        ds.refresh()


def consistent_lengths(f: h5py.File, refresh: bool = False) -> dict[str, int]:
    """Dataset path -> number of rows that belong to complete frames / load-step rows."""
    snaps, loads = f["snapshots"], f["load_steps"]
    cols = column_names(f)
    if refresh:
        _refresh(snaps[FRAME_LAST])  # the last-written first: the others are at least as long
        for n in (*FRAME_NAMES, *RAGGED):
            _refresh(snaps[n])
        for n in cols:
            _refresh(loads[n])
    nf = min(snaps[n].shape[0] for n in FRAME_NAMES)
    if nf:
        nm = int(snaps["contact_start"][nf - 1] + snaps["contact_count"][nf - 1])
        nh = int(snaps["history_start"][nf - 1] + snaps["history_count"][nf - 1])
    else:
        nm = nh = 0
    ns = min((loads[n].shape[0] for n in cols), default=0)
    if ns:
        ok = loads[ROW_SNAPSHOT][:ns] < nf  # a row whose snapshot is incomplete is incomplete
        ns = int(np.argmin(ok)) if not ok.all() else ns
    out = {f"snapshots/{n}": nf for n in FRAME_NAMES}
    out.update({f"snapshots/{n}": nm for n in RAGGED_CONTACT})
    out.update({f"snapshots/{n}": nh for n in RAGGED_HISTORY})
    out.update({f"load_steps/{n}": ns for n in cols})
    return out
