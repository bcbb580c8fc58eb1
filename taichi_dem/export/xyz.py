"""Extended XYZ (read by OVITO, ASE, ...): one block per snapshot, back to back in one file.

Each block is the disc count, a comment line of ``key=value`` pairs and one line per disc::

    900
    Lattice="Lx 0 0 0 Ly 0 0 0 0" Properties=species:S:1:pos:R:3:id:I:1:radius:R:1:velo:R:3:omega:R:3:contact_force:R:3 pbc="T T F" Time=... step=... snapshot=... load_step=... is_load_step=... p_ext=... units=nm
    X 12.5 3.25 0 0 5 ...

``Lattice`` holds the three cell vectors (the box; the third is zero: a 2D cell, periodic in x
and y only, ``pbc="T T F"``). The columns (the names OVITO maps onto its standard particle
properties): ``species`` X (ASE's dummy element), ``pos`` (x, y, 0) in [0, L), ``id`` the disc
index (0-based, as in the run file), ``radius`` R, ``velo`` (vx, vy, 0), ``omega`` the angular
velocity (0, 0, w), ``contact_force`` the sum of the contact forces on the disc (x, y, 0; the
DLVO forces of interacting pairs that do not touch are not stored in a run file, so it is not
named ``force``). ``Time`` is the simulated time; every number is written in the shortest form
that reads back to the same float64 value.
"""

from __future__ import annotations

import os
from typing import Iterable

from taichi_dem.export.frames import Frame, RunInfo

__all__ = ["write_xyz"]

SUFFIXES = (".xyz", ".extxyz")
PROPERTIES = ("species:S:1:pos:R:3:id:I:1:radius:R:1:velo:R:3:omega:R:3:contact_force:R:3")


def _num(x: float) -> str:
    """Shortest text of a float that reads back to the same value (``nan`` for NaN)."""
    return repr(float(x))


def _block(info: RunInfo, fr: Frame) -> str:
    lx, ly = _num(fr.box[0]), _num(fr.box[1])
    head = (f'Lattice="{lx} 0 0 0 {ly} 0 0 0 0" Properties={PROPERTIES} pbc="T T F" '
            f"Time={_num(fr.time)} step={fr.step} snapshot={fr.snapshot} "
            f"load_step={fr.load_step} is_load_step={int(fr.kind == 'load_step')} "
            f"p_ext={_num(fr.p_ext)} units={info.units.name}")
    r = _num(info.radius)
    force = fr.contact_force().tolist()
    lines = [str(info.n), head]
    for i, ((x, y), (vx, vy), w, (fx, fy)) in enumerate(zip(
            fr.position.tolist(), fr.velocity.tolist(), fr.angular_velocity.tolist(), force)):
        lines.append(f"X {x!r} {y!r} 0 {i} {r} {vx!r} {vy!r} 0 0 0 {w!r} {fx!r} {fy!r} 0")
    return "\n".join(lines) + "\n"


def write_xyz(path: str | os.PathLike, info: RunInfo, frames: Iterable[Frame]) -> int:
    """Write ``frames`` as a multi-frame extended XYZ file at ``path``; returns the frame count."""
    count = 0
    with open(path, "w", encoding="ascii") as f:
        for fr in frames:
            f.write(_block(info, fr))
            count += 1
    return count
