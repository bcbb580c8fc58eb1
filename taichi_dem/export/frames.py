"""What every exporter reads: the selected snapshots of a run file as :class:`Frame` records in
the export's unit system, with their metadata, and the run's static disc data (:class:`RunInfo`).

Frame selection (``--frames``):

* ``load-steps`` (default): the equilibrated snapshot of every recorded load step, in order;
* ``all``: every complete snapshot (periodic and load-step frames);
* a LIST ``0,3,-1``: snapshot indices of the run file, 0-based, negative ones count from the
  end (-1 is the last), kept in the order given; a repeated index is refused.

Per-frame metadata: ``snapshot`` (index in the run file), ``step``, ``time``, ``kind``
("periodic" or "load_step"), ``load_step`` (the load step the frame belongs to, -1 for none)
and ``p_ext``, the external pressure of that load step from the load-step table (NaN where the
table has no row for it yet, e.g. a periodic frame of the load step a live run is still in).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np

from taichi_dem.config import ConfigError, from_dict
from taichi_dem.engine.model import mass_and_inertia
from taichi_dem.export.units import Units, unit_system
from taichi_dem.geometry import unit_tangent
from taichi_dem.storage.reader import RunReader
from taichi_dem.storage.schema import ROW_LAST, ROW_SNAPSHOT, RunFileError

__all__ = ["Frame", "RunInfo", "ExportError", "select_frames", "run_info", "read_frames",
           "check_output", "FRAME_CHOICES"]

FRAME_CHOICES = ("load-steps", "all")


class ExportError(ValueError):
    """An export request that cannot be carried out (bad option, missing frame, ...)."""


@dataclass(frozen=True)
class RunInfo:
    """Static data of the exported run, in export units.

    path: the run file; n: discs; radius R (length); mass m (mass) and inertia I (mass
    length^2) of one disc; mass_model: "disc" (I = m R^2 / 2) or "sphere" (I = 2 m R^2 / 5);
    units: the unit system.
    """

    path: Path
    n: int
    radius: float
    mass: float
    inertia: float
    mass_model: str
    units: Units


@dataclass
class Frame:
    """One snapshot in export units (shapes: N discs, M contacts).

    snapshot, step, kind, load_step: see the module docstring; time (time); p_ext (force /
    length, NaN if not recorded); box (2,) (length); position (N, 2) in [0, Lx) x [0, Ly);
    velocity (N, 2); angular_velocity (N,) (1/time); pairs (M, 2) disc indices i < j;
    normal_force (M,) (force, positive repulsive); tangential_force (M,) (force on i along
    t = (-n_y, n_x), n the unit branch i -> j); branch (M, 2) (length, minimum-image
    x_j - x_i); overlap (M,) 2R - |branch| (length, > 0 for touching discs).
    """

    snapshot: int
    step: int
    time: float
    kind: str
    load_step: int
    p_ext: float
    box: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    angular_velocity: np.ndarray
    pairs: np.ndarray
    normal_force: np.ndarray
    tangential_force: np.ndarray
    branch: np.ndarray
    overlap: np.ndarray

    @property
    def n_contacts(self) -> int:
        return int(self.pairs.shape[0])

    def contact_force(self) -> np.ndarray:
        """(N, 2) sum of the contact forces on each disc (force): -f_n n + f_t t on i and the
        opposite on j. The DLVO forces of interacting pairs that do not touch are not stored
        in a run file, so this is not the total force."""
        n = self.branch / np.linalg.norm(self.branch, axis=1, keepdims=True)
        t = unit_tangent(self.branch)
        f = -self.normal_force[:, None] * n + self.tangential_force[:, None] * t
        out = np.zeros_like(self.position)
        np.add.at(out, self.pairs[:, 0], f)
        np.add.at(out, self.pairs[:, 1], -f)
        return out


def select_frames(spec: str, run: RunReader) -> list[int]:
    """Snapshot indices (0-based, in export order) of ``--frames spec`` in ``run``.

    Raises ExportError naming the value and what is allowed (before anything is read)."""
    nf = run.n_snapshots
    spec = str(spec).strip()
    if nf == 0:
        raise ExportError(f"{run.path}: no complete snapshot to export yet")
    if spec == "all":
        return list(range(nf))
    if spec == "load-steps":
        rows = run.load_steps()
        if rows[ROW_LAST].shape[0] == 0:
            raise ExportError(f"{run.path}: no load step recorded yet (--frames load-steps); use "
                              f"--frames all or a list of snapshot indices (0..{nf - 1})")
        return [int(k) for k in rows[ROW_SNAPSHOT]]
    out: list[int] = []
    for item in spec.split(","):
        try:
            k = int(item.strip())
        except ValueError:
            raise ExportError(f"--frames {spec!r}: {item.strip()!r} is not a snapshot index; expected "
                              f"{' | '.join(FRAME_CHOICES)} | a comma-separated list of indices "
                              f"such as 0,3,-1") from None
        if not -nf <= k < nf:
            raise ExportError(f"--frames {spec!r}: snapshot {k} does not exist, {run.path} has "
                              f"{nf} complete snapshots (indices 0..{nf - 1}, or -{nf}..-1 from "
                              "the end)")
        if k % nf in out:
            raise ExportError(f"--frames {spec!r}: snapshot {k % nf} is listed twice")
        out.append(k % nf)
    return out


def run_info(run: RunReader, units: str) -> RunInfo:
    """Static disc data of ``run`` in the unit system named ``units`` (mass and inertia from the
    stored config through :func:`taichi_dem.engine.model.mass_and_inertia`)."""
    try:
        cfg = from_dict(run.config, source=f"{run.path} (stored config)")
    except ConfigError as exc:
        raise RunFileError(str(exc)) from None
    mass, inertia = mass_and_inertia(cfg)
    pull_off = math.nan
    if units == "radius":
        from taichi_dem.engine.model import build_model  # imports Taichi (no ti.init): only here
        pull_off = build_model(cfg, warn=lambda _message: None).pull_off
    u = unit_system(units, cfg.physics.radius, mass, pull_off)
    return RunInfo(path=run.path, n=run.n_particles, radius=cfg.physics.radius / u.length,
                   mass=mass / u.mass, inertia=inertia / u.inertia,
                   mass_model=cfg.physics.mass_model, units=u)


def _p_ext_by_load_step(run: RunReader) -> dict[int, float]:
    """load step -> its external pressure (N/m) from the load-step table (empty without a
    ``p_ext`` column)."""
    rows = run.load_steps()
    if "p_ext" not in rows:
        return {}
    return {int(i): float(p) for i, p in zip(rows[ROW_LAST], rows["p_ext"])}


def read_frames(run: RunReader, info: RunInfo, indices: list[int]) -> Iterator[Frame]:
    """The snapshots ``indices`` of ``run`` as Frames in ``info.units``, one at a time."""
    u = info.units
    meta = run.frames()
    p_ext = _p_ext_by_load_step(run)
    radius_si = info.radius * u.length
    for k in indices:
        snap = run.snapshot(k)
        s, c = snap.state, snap.contacts
        load_step = int(meta["load_step"][k])
        yield Frame(
            snapshot=k, step=s.step, time=s.time / u.time, kind=str(meta["kind"][k]),
            load_step=load_step, p_ext=p_ext.get(load_step, math.nan) / u.pressure,
            box=s.box / u.length, position=s.position / u.length,
            velocity=s.velocity / u.velocity,
            angular_velocity=s.angular_velocity / u.angular_velocity,
            pairs=c.pairs, normal_force=c.normal_force / u.force,
            tangential_force=c.tangential_force / u.force, branch=c.branch / u.length,
            overlap=(2 * radius_si - np.linalg.norm(c.branch, axis=1)) / u.length)


def check_output(path: str | os.PathLike, suffixes: tuple[str, ...] = ()) -> Path:
    """``path`` as a Path after checking that it can be an output file: its directory exists,
    it is not a directory, and its name ends with one of ``suffixes`` (when given)."""
    path = Path(path)
    if not path.parent.is_dir():
        raise FileNotFoundError(f"--out {path}: directory {path.parent} does not exist")
    if path.is_dir():
        raise ExportError(f"--out {path} is a directory, expected a file name")
    if suffixes and not path.name.lower().endswith(suffixes):
        raise ExportError(f"--out {path}: expected a name ending in {' or '.join(suffixes)}")
    return path
