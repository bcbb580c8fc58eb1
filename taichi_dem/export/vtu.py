"""VTK XML UnstructuredGrid files and a PVD collection (ParaView), written as ASCII XML.

``--out NAME.pvd`` writes the collection ``NAME.pvd`` and a folder ``NAME/`` beside it with,
per exported snapshot k (6-digit index of the run file):

* ``particles_k.vtu``: one point per disc at (x, y, 0) in [0, L), one ``VTK_VERTEX`` cell each;
  point data ``id`` (disc index, 0-based), ``radius`` R, ``velocity`` (vx, vy, 0),
  ``angular_velocity`` (0, 0, w);
* ``contacts_k.vtu``: one ``VTK_LINE`` cell per touching pair from x_i to x_i + branch (the far
  end is an extra point, so a line never spans the box: the frame renderer draws force lines the
  same way); cell data ``normal_force`` (positive repulsive), ``tangential_force`` (force on i
  along t = (-n_y, n_x)), ``overlap`` 2R - |branch|, ``pair`` (i, j);
* ``cells_k.vtu`` (load-step snapshots whose cells are in ``RUN.cells.h5``, see
  :mod:`taichi_dem.storage.cellfile`): one ``VTK_POLYGON`` per granular cell, its vertices the
  centres of its discs in loop order, unwrapped across the periodic boundary
  (:func:`taichi_dem.geometry.unwrap_loop`: the first disc stays in the box); cell data ``order``
  c, ``area`` v_c, ``aspect_ratio`` b/a, ``encloses_floating`` (0/1).

Every file carries field data ``TimeValue`` (the simulated time, which ParaView shows),
``step``, ``snapshot``, ``load_step`` and ``p_ext``. The PVD lists each file with its time
(``timestep``), ``part`` (0 particles, 1 contacts, 2 cells) and ``name``. An existing ``NAME/``
folder is replaced as a whole, but only if it holds nothing but ``.vtu`` files.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Iterable
from xml.sax.saxutils import quoteattr

import numpy as np

from taichi_dem.export.frames import ExportError, Frame, RunInfo
from taichi_dem.analysis.results import LoadStepCells, read_cells
from taichi_dem.geometry import unwrap_loop
from taichi_dem.storage.cellfile import cells_path

__all__ = ["write_vtu", "data_folder", "check_data_folder", "PARTS"]

SUFFIXES = (".pvd",)
PARTS = ("particles", "contacts", "cells")
VTK_VERTEX, VTK_LINE, VTK_POLYGON = 1, 3, 7
_VTK_TYPES = {"f": "Float64", "i": "Int64", "u": "UInt8"}


def data_folder(pvd: Path) -> Path:
    """The folder of the .vtu files of ``NAME.pvd``: ``NAME/`` beside it."""
    return pvd.with_suffix("")


def check_data_folder(pvd: Path) -> None:
    """Refuse an existing data folder that holds anything but .vtu files (it is replaced)."""
    folder = data_folder(pvd)
    if folder.exists():
        if not folder.is_dir():
            raise ExportError(f"--out {pvd}: {folder} exists and is not a folder (the .vtu files "
                              "go into a folder of that name)")
        other = sorted(p.name for p in folder.iterdir() if p.suffix != ".vtu" or not p.is_file())
        if other:
            raise ExportError(f"--out {pvd}: folder {folder} would be replaced but holds other "
                              f"files than .vtu ({', '.join(other[:5])}); choose another --out")


def _text(values: np.ndarray) -> str:
    flat = np.asarray(values).ravel()
    if flat.dtype.kind == "f":
        return " ".join(map(repr, flat.tolist()))
    return " ".join(map(str, flat.tolist()))


def _data_array(name: str, values, components: int = 1) -> str:
    values = np.asarray(values)
    vtype = _VTK_TYPES[values.dtype.kind if values.dtype.kind != "b" else "i"]
    if values.dtype.kind == "b":
        values = values.astype(np.int64)
    return (f'<DataArray type="{vtype}" Name={quoteattr(name)} NumberOfComponents="{components}" '
            f'format="ascii">{_text(values)}</DataArray>\n')


def _xyz(xy: np.ndarray) -> np.ndarray:
    """(P, 2) -> (P, 3) with z = 0."""
    return np.column_stack([xy, np.zeros(len(xy))]).astype(np.float64)


def _vec3(z_only: np.ndarray) -> np.ndarray:
    """(P,) -> (P, 3) vectors along z."""
    out = np.zeros((len(z_only), 3))
    out[:, 2] = z_only
    return out


def _grid(fr: Frame, points: np.ndarray, conn: np.ndarray, offsets: np.ndarray, vtk_type: int,
          point_data: dict, cell_data: dict) -> str:
    """A complete UnstructuredGrid document; data dicts map name -> (values, components)."""
    field = {"TimeValue": np.array([fr.time]), "step": np.array([fr.step]),
             "snapshot": np.array([fr.snapshot]), "load_step": np.array([fr.load_step]),
             "p_ext": np.array([fr.p_ext])}
    n_cells = len(offsets)
    parts = ['<?xml version="1.0"?>\n',
             '<VTKFile type="UnstructuredGrid" version="1.0" byte_order="LittleEndian" '
             'header_type="UInt64">\n<UnstructuredGrid>\n<FieldData>\n']
    parts += [_data_array(k, v) for k, v in field.items()]
    parts.append(f'</FieldData>\n<Piece NumberOfPoints="{len(points)}" NumberOfCells="{n_cells}">\n')
    parts.append("<PointData>\n")
    parts += [_data_array(k, v, c) for k, (v, c) in point_data.items()]
    parts.append("</PointData>\n<CellData>\n")
    parts += [_data_array(k, v, c) for k, (v, c) in cell_data.items()]
    parts.append("</CellData>\n<Points>\n")
    parts.append(_data_array("Points", points, 3))
    parts.append("</Points>\n<Cells>\n")
    parts.append(_data_array("connectivity", conn.astype(np.int64)))
    parts.append(_data_array("offsets", offsets.astype(np.int64)))
    parts.append(_data_array("types", np.full(n_cells, vtk_type, dtype=np.uint8)))
    parts.append("</Cells>\n</Piece>\n</UnstructuredGrid>\n</VTKFile>\n")
    return "".join(parts)


def particles_grid(info: RunInfo, fr: Frame) -> str:
    n = info.n
    return _grid(fr, _xyz(fr.position), np.arange(n), np.arange(1, n + 1), VTK_VERTEX,
                 {"id": (np.arange(n), 1), "radius": (np.full(n, info.radius), 1),
                  "velocity": (_xyz(fr.velocity), 3),
                  "angular_velocity": (_vec3(fr.angular_velocity), 3)}, {})


def contacts_grid(fr: Frame) -> str:
    m = fr.n_contacts
    start = fr.position[fr.pairs[:, 0]]
    ends = np.empty((2 * m, 2))
    ends[0::2], ends[1::2] = start, start + fr.branch
    return _grid(fr, _xyz(ends), np.arange(2 * m), 2 * np.arange(1, m + 1), VTK_LINE, {},
                 {"normal_force": (fr.normal_force, 1), "tangential_force": (fr.tangential_force, 1),
                  "overlap": (fr.overlap, 1), "pair": (fr.pairs, 2)})


def _check_loops(fr: Frame, cells: LoadStepCells) -> None:
    """Every side of every cell must be a contact of the frame (else the cells file does not
    belong to this snapshot)."""
    n = int(fr.position.shape[0])
    off = cells.member_offsets
    nxt = np.arange(1, len(cells.members) + 1)
    nxt[off[1:] - 1] = off[:-1]  # the last member of a loop closes it back to the first
    a, b = cells.members, cells.members[nxt]
    sides = np.minimum(a, b) * n + np.maximum(a, b)
    missing = ~np.isin(sides, fr.pairs[:, 0] * n + fr.pairs[:, 1])
    if missing.any():
        k = int(np.argmax(missing))
        raise ExportError(f"cells of snapshot {fr.snapshot}: side ({a[k]}, {b[k]}) of a cell is not "
                          "a contact of that snapshot (a stale cells file? rerun `taichi-dem cells`)")


def cells_grid(info: RunInfo, fr: Frame, cells: LoadStepCells) -> str:
    _check_loops(fr, cells)
    off = cells.member_offsets
    loops = [unwrap_loop(fr.position[cells.members[a:b]], fr.box) for a, b in zip(off[:-1], off[1:])]
    points = np.vstack(loops) if loops else np.zeros((0, 2))
    return _grid(fr, _xyz(points), np.arange(len(points)), off[1:], VTK_POLYGON, {},
                 {"order": (cells.order.astype(np.int64), 1),
                  "area": (cells.area / info.units.length**2, 1),
                  "aspect_ratio": (cells.aspect_ratio, 1),
                  "encloses_floating": (cells.encloses_floating, 1)})


def _pvd(entries: list[tuple[float, int, str, str]]) -> str:
    lines = ['<?xml version="1.0"?>',
             '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">', "<Collection>"]
    lines += [f'<DataSet timestep="{t!r}" group="" part="{part}" name={quoteattr(name)} '
              f"file={quoteattr(file)}/>" for t, part, name, file in entries]
    lines += ["</Collection>", "</VTKFile>", ""]
    return "\n".join(lines)


def write_vtu(pvd_tmp: Path, folder_tmp: Path, folder_name: str, info: RunInfo,
              frames: Iterable[Frame], cells: dict[int, LoadStepCells]) -> None:
    """Write the .vtu files of ``frames`` into ``folder_tmp`` and the collection (referring to
    them as ``folder_name/FILE``) at ``pvd_tmp``. ``cells``: snapshot index -> its LoadStepCells."""
    entries = []
    for fr in frames:
        docs = {"particles": particles_grid(info, fr), "contacts": contacts_grid(fr)}
        if fr.snapshot in cells:
            docs["cells"] = cells_grid(info, fr, cells[fr.snapshot])
        for name, text in docs.items():
            file = f"{name}_{fr.snapshot:06d}.vtu"
            (folder_tmp / file).write_text(text, encoding="ascii")
            entries.append((fr.time, PARTS.index(name), name, f"{folder_name}/{file}"))
    pvd_tmp.write_text(_pvd(entries), encoding="ascii")


def load_cells(run_path: str | os.PathLike, n: int) -> dict[int, LoadStepCells]:
    """Snapshot index -> its cells from the companion file ``RUN.cells.h5`` (empty if there is
    none). Raises ExportError if it names discs the run does not have (a stale file)."""
    if not cells_path(run_path).exists():
        return {}
    out = {}
    for step in read_cells(run_path):
        if step.members.size and (step.members.min() < 0 or step.members.max() >= n):
            raise ExportError(f"{cells_path(run_path)}: cells name disc {step.members.max()}, "
                              f"the run has {n} discs (a stale cells file? rerun `taichi-dem "
                              f"cells {run_path}`)")
        out[step.snapshot] = step
    return out
