"""Export a run file for OVITO, ParaView and LAMMPS: ``taichi-dem export`` (and
:func:`export_run`, the same as a Python function).

Map of the subpackage (one module per format, the shared parts first):

* :mod:`.frames`  — which snapshots (``--frames load-steps | all | LIST``), read as
  :class:`~.frames.Frame` records in the export's units with their metadata (step, time,
  p_ext, load step), and the run's static disc data (:class:`~.frames.RunInfo`);
* :mod:`.units`   — the unit systems ``si``, ``nm`` (default) and ``radius`` (``--units``);
* :mod:`.output`  — staging: all files of one export appear complete together, or none;
* :mod:`.gsd`     — GSD / HOOMD trajectory with the contacts as bonds (OVITO);
* :mod:`.xyz`     — extended XYZ (OVITO, ASE);
* :mod:`.vtu`     — VTK XML ``.vtu`` files and a ``.pvd`` collection, with the contacts as
  lines and the granular cells of ``RUN.cells.h5`` as polygons (ParaView);
* :mod:`.lammps`  — LAMMPS data file (atom_style sphere) and ``dump local``-style contacts.

Every request is checked before anything is written: format, units, frames, the output path
(its directory must exist) and the run file; errors name the option, the value and what is
allowed.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

from taichi_dem.export import gsd, lammps, vtu, xyz
from taichi_dem.export.frames import (ExportError, check_output, read_frames, run_info,
                                      select_frames)
from taichi_dem.export.output import Staging
from taichi_dem.export.units import UNIT_SYSTEMS, Units
from taichi_dem.storage.reader import RunReader

__all__ = ["export_run", "ExportResult", "ExportError", "FORMATS", "UNIT_SYSTEMS"]

FORMATS = ("gsd", "xyz", "vtu", "lammps")


@dataclass
class ExportResult:
    """What an export wrote: files (final paths), snapshots (exported snapshot indices, in
    order), units, notes (what was left out and why, for the user)."""

    files: list[Path]
    snapshots: list[int]
    units: Units
    notes: list[str] = field(default_factory=list)


def export_run(run_path: str | os.PathLike, format: str, out: str | os.PathLike,
               frames: str = "load-steps", units: str = "nm") -> ExportResult:
    """Export snapshots of the run file ``run_path`` to ``out`` in ``format`` (gsd, xyz, vtu,
    lammps; the layout of each is in its module), in the unit system ``units``.

    Raises ExportError / RunFileError (ValueError) or FileNotFoundError with a clear message;
    on any error no output file is created or changed."""
    if format not in FORMATS:
        raise ExportError(f"--format {format!r}: unknown format, expected one of {', '.join(FORMATS)}")
    if units not in UNIT_SYSTEMS:
        raise ExportError(f"--units {units!r}: unknown unit system, expected one of "
                          f"{', '.join(UNIT_SYSTEMS)}")
    suffixes = {"gsd": gsd.SUFFIXES, "xyz": xyz.SUFFIXES, "vtu": vtu.SUFFIXES, "lammps": ()}
    out = check_output(out, suffixes[format])
    if format == "gsd":
        gsd.require_gsd()
    if format == "vtu":
        vtu.check_data_folder(out)
    with RunReader(run_path) as run:
        snapshots = select_frames(frames, run)
        info = run_info(run, units)
        result = ExportResult(files=[], snapshots=snapshots, units=info.units)
        if format == "lammps":
            names = lammps.output_names(out, [int(s) for s in run.frames()["step"][snapshots]])
        stream = read_frames(run, info, snapshots)
        with Staging() as st:
            if format == "gsd":
                gsd.write_gsd(st.file(out), info, stream)
                result.files.append(out)
            elif format == "xyz":
                xyz.write_xyz(st.file(out), info, stream)
                result.files.append(out)
            elif format == "vtu":
                result.files += _vtu(st, out, run, info, stream, snapshots, result.notes)
            else:
                for path, fr in zip(names, stream):
                    lammps.write_data(st.file(path), info, fr)
                    lammps.write_contacts(st.file(lammps.contacts_name(path)), info, fr)
                    result.files += [path, lammps.contacts_name(path)]
    return result


def _vtu(st: Staging, out: Path, run: RunReader, info, stream, snapshots: list[int],
         notes: list[str]) -> list[Path]:
    from taichi_dem.storage.cellfile import cells_path

    cells = vtu.load_cells(run.path, info.n)
    kinds = run.frames()["kind"]
    without = [k for k in snapshots if kinds[k] == "load_step" and k not in cells]
    if not cells_path(run.path).exists():
        notes.append(f"no {cells_path(run.path)}: granular cells not exported (`taichi-dem cells "
                     f"{run.path}` writes it)")
    elif without:
        notes.append(f"{cells_path(run.path)} has no cells for load-step snapshot(s) "
                     f"{', '.join(map(str, without))}: not exported for those")
    folder = vtu.data_folder(out)
    vtu.write_vtu(st.file(out), st.folder(folder), folder.name, info, stream, cells)
    return [out, folder]
