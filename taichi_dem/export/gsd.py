"""GSD trajectory (HOOMD schema 1.4; read by OVITO, HOOMD-blue, freud), one frame per snapshot.

Written with the ``gsd`` package (``pip install gsd``, in the ``export`` extra). Per frame:

* ``configuration/step``, ``configuration/dimensions`` = 2, ``configuration/box`` =
  (Lx, Ly, 0, 0, 0, 0) (2D: Lz = 0);
* ``particles/``: one type ``disc``; ``position`` (N, 3) with z = 0 in HOOMD's box-centred
  frame x - L/2 in [-L/2, L/2) (a run file stores [0, L)); ``diameter`` 2R; ``mass`` m;
  ``moment_inertia`` (0, 0, I) (only the axis normal to the plane rotates); ``velocity``
  (vx, vy, 0); ``angmom`` (0, 0, 0, 2 I w), HOOMD's angular-momentum quaternion
  P = 2 q x (0, L) for the identity orientation q = (1, 0, 0, 0) (disc angles are not tracked);
* ``bonds/``: the touching pairs as bonds of one type ``contact``, ``bonds/group`` = (i, j);
* ``log/particles/angular_velocity`` (N,) w, and per bond ``log/bonds/normal_force``,
  ``log/bonds/tangential_force`` and ``log/bonds/overlap`` (OVITO loads ``log/particles/*``
  and ``log/bonds/*`` as particle and bond properties);
* ``log/`` scalars (OVITO: global attributes): ``time``, ``snapshot``, ``load_step``,
  ``is_load_step`` (1 for the equilibrated frame of a load step) and ``p_ext`` (int64 and
  float64: GSD readers take int8 arrays for text).

The schema stores float32 boxes and positions (and this module writes every particle and bond
quantity as float32 too); logged time and pressure stay float64. Rounding can put a position
just below L/2 on L/2: such a disc is written at -L/2, the same point of the periodic box.
"""

from __future__ import annotations

import importlib.util
import os
from typing import Iterable

import numpy as np

from taichi_dem.export.frames import ExportError, Frame, RunInfo

__all__ = ["write_gsd", "centred_float32", "require_gsd"]

SUFFIXES = (".gsd",)


def centred_float32(x: np.ndarray, length: float) -> np.ndarray:
    """float32 coordinates x - L/2 of positions ``x`` in [0, L), all in [-L/2, L/2) after the
    float32 rounding (a value rounded onto L/2 is moved to -L/2, its periodic image)."""
    length32 = np.float32(length)
    out = (np.asarray(x, dtype=np.float64) - 0.5 * length).astype(np.float32)
    out[out >= length32 / 2] -= length32
    return out


def require_gsd() -> None:
    """Raise ExportError unless the ``gsd`` package can be imported."""
    if importlib.util.find_spec("gsd") is None:
        raise ExportError("--format gsd needs the gsd package: pip install gsd (or the "
                          "taichi-dem[export] extra)")


def _frame(info: RunInfo, fr: Frame):
    import gsd.hoomd

    n, m = info.n, fr.n_contacts
    f = gsd.hoomd.Frame()
    f.configuration.step = fr.step
    f.configuration.dimensions = 2
    f.configuration.box = np.array([fr.box[0], fr.box[1], 0, 0, 0, 0], dtype=np.float32)
    p = f.particles
    p.N = n
    p.types = ["disc"]
    p.typeid = np.zeros(n, dtype=np.uint32)
    pos = np.zeros((n, 3), dtype=np.float32)
    pos[:, 0] = centred_float32(fr.position[:, 0], fr.box[0])
    pos[:, 1] = centred_float32(fr.position[:, 1], fr.box[1])
    p.position = pos
    p.diameter = np.full(n, 2 * info.radius, dtype=np.float32)
    p.mass = np.full(n, info.mass, dtype=np.float32)
    p.moment_inertia = np.tile(np.array([0, 0, info.inertia], dtype=np.float32), (n, 1))
    vel = np.zeros((n, 3), dtype=np.float32)
    vel[:, :2] = fr.velocity
    p.velocity = vel
    angmom = np.zeros((n, 4), dtype=np.float32)
    angmom[:, 3] = 2 * info.inertia * fr.angular_velocity
    p.angmom = angmom
    b = f.bonds
    b.N = m
    b.types = ["contact"]
    b.typeid = np.zeros(m, dtype=np.uint32)
    b.group = fr.pairs.astype(np.uint32).reshape(m, 2)
    f.log = {
        "particles/angular_velocity": fr.angular_velocity.astype(np.float32),
        "bonds/normal_force": fr.normal_force.astype(np.float32),
        "bonds/tangential_force": fr.tangential_force.astype(np.float32),
        "bonds/overlap": fr.overlap.astype(np.float32),
        "time": np.array([fr.time], dtype=np.float64),
        "snapshot": np.array([fr.snapshot], dtype=np.int64),
        "load_step": np.array([fr.load_step], dtype=np.int64),
        "is_load_step": np.array([int(fr.kind == "load_step")], dtype=np.int64),
        "p_ext": np.array([fr.p_ext], dtype=np.float64),
    }
    return f


def write_gsd(path: str | os.PathLike, info: RunInfo, frames: Iterable[Frame]) -> int:
    """Write ``frames`` as a GSD trajectory at ``path`` (overwritten); returns the frame count."""
    import gsd.hoomd

    count = 0
    with gsd.hoomd.open(name=os.fspath(path), mode="w") as traj:
        for fr in frames:
            traj.append(_frame(info, fr))
            count += 1
    return count
