"""LAMMPS data file (``read_data``, atom_style sphere, 2D periodic box) and a ``dump local``-style
contact file, one of each per exported snapshot.

Data file (the LAMMPS data-file conventions: first line a title, header counts and box bounds,
then the ``Atoms # sphere`` and ``Velocities`` sections)::

    N atoms / 1 atom types
    0 Lx xlo xhi / 0 Ly ylo yhi / -R R zlo zhi     (2D: z bounds straddle 0, all z = 0)
    Atoms # sphere:  atom-ID atom-type diameter density x y z    (ID = disc index + 1)
    Velocities:      atom-ID vx vy vz wx wy wz                    (vz = wx = wy = 0)

LAMMPS derives each atom's mass from the data file as density x (4/3) pi r^3 whatever the
dimension, so ``density`` is m / ((4/3) pi R^3): the value that gives the run's disc mass m
(mass per thickness t for ``mass_model = "disc"``). The moment of inertia is LAMMPS's: use
``fix nve/sphere disc`` (I = m R^2 / 2) for ``mass_model = "disc"`` and plain ``fix nve/sphere``
(I = 2 m R^2 / 5) for ``"sphere"``. The file's title line says which, and the LAMMPS ``units``
style of the export's unit system. To continue the state::

    units nano          # (si for --units si, lj for --units radius)
    dimension 2
    boundary p p p
    atom_style sphere
    read_data FILE
    fix move all nve/sphere disc
    fix flat all enforce2d

The tangential spring history of the contacts is not carried (LAMMPS keeps it only in restart
files), so a continued run starts with relaxed tangential springs; the force laws are the
user's pair style (``taichi_dem.tools.bench_lammps`` maps ours onto LAMMPS's).

Contact file ``FILE.contacts`` (the layout of a LAMMPS ``dump local`` file, which OVITO's
"Load trajectory" modifier reads as bonds: map the columns atom1, atom2 onto "Particle
Identifiers.1", "Particle Identifiers.2")::

    ITEM: TIMESTEP / step
    ITEM: NUMBER OF ENTRIES / M
    ITEM: BOX BOUNDS pp pp pp / 0 Lx / 0 Ly / -R R
    ITEM: ENTRIES index atom1 atom2 normal_force tangential_force overlap branchx branchy

with atom IDs as in the data file, ``normal_force`` positive repulsive, ``tangential_force``
the force on atom1 along t = (-n_y, n_x) (n the unit branch atom1 -> atom2), ``overlap``
2R - |branch| and the minimum-image branch vector x_2 - x_1.

Output names: ``--out FILE`` for one snapshot; with several, a ``*`` in FILE is replaced by the
step of each (LAMMPS's own ``write_data`` / ``dump`` convention).
"""

from __future__ import annotations

import math
import os
from pathlib import Path

from taichi_dem.export.frames import ExportError, Frame, RunInfo

__all__ = ["write_data", "write_contacts", "output_names", "contacts_name"]

CONTACT_COLUMNS = ("index", "atom1", "atom2", "normal_force", "tangential_force", "overlap",
                   "branchx", "branchy")


def output_names(out: Path, steps: list[int]) -> list[Path]:
    """Data-file paths of the frames at ``steps``: ``out`` itself for one frame; ``*`` in its
    name replaced by each step for several (refused without a ``*``, or if two frames share a
    step)."""
    if "*" not in out.name:
        if len(steps) != 1:
            raise ExportError(f"--format lammps writes one data file per snapshot: {len(steps)} "
                              f"selected, so put a * in --out {out} (replaced by the step, as "
                              "LAMMPS's write_data does) or select one snapshot with --frames")
        return [out]
    if len(set(steps)) != len(steps):
        raise ExportError(f"--out {out}: two selected snapshots have the same step, so the * "
                          "would name one file twice; select them separately")
    return [out.with_name(out.name.replace("*", str(s))) for s in steps]


def contacts_name(data_file: Path) -> Path:
    """The contact file that goes with a data file: ``FILE.contacts``."""
    return data_file.with_name(data_file.name + ".contacts")


def _title(info: RunInfo, fr: Frame) -> str:
    fix = "nve/sphere disc" if info.mass_model == "disc" else "nve/sphere"
    return (f"taichi-dem export of {info.path.name}: snapshot {fr.snapshot}, step {fr.step}, "
            f"time {fr.time!r}, load step {fr.load_step}, p_ext {fr.p_ext!r}; "
            f"{info.units.describe()}; atom_style sphere, dimension 2, fix {fix}")


def write_data(path: str | os.PathLike, info: RunInfo, fr: Frame) -> None:
    """The data file of one frame at ``path``."""
    r = info.radius
    density = info.mass / (4.0 / 3.0 * math.pi * r**3)
    lines = [_title(info, fr), "", f"{info.n} atoms", "1 atom types", "",
             f"0 {float(fr.box[0])!r} xlo xhi", f"0 {float(fr.box[1])!r} ylo yhi",
             f"{-r!r} {r!r} zlo zhi", "", "Atoms # sphere", ""]
    d, rho = repr(2 * r), repr(density)
    lines += [f"{i + 1} 1 {d} {rho} {x!r} {y!r} 0" for i, (x, y) in enumerate(fr.position.tolist())]
    lines += ["", "Velocities", ""]
    lines += [f"{i + 1} {vx!r} {vy!r} 0 0 0 {w!r}" for i, ((vx, vy), w) in
              enumerate(zip(fr.velocity.tolist(), fr.angular_velocity.tolist()))]
    Path(path).write_text("\n".join(lines) + "\n", encoding="ascii")


def write_contacts(path: str | os.PathLike, info: RunInfo, fr: Frame) -> None:
    """The ``dump local``-style contact file of one frame at ``path``."""
    r = info.radius
    lines = ["ITEM: TIMESTEP", str(fr.step), "ITEM: NUMBER OF ENTRIES", str(fr.n_contacts),
             "ITEM: BOX BOUNDS pp pp pp", f"0 {float(fr.box[0])!r}", f"0 {float(fr.box[1])!r}",
             f"{-r!r} {r!r}", "ITEM: ENTRIES " + " ".join(CONTACT_COLUMNS)]
    rows = zip(fr.pairs.tolist(), fr.normal_force.tolist(), fr.tangential_force.tolist(),
               fr.overlap.tolist(), fr.branch.tolist())
    lines += [f"{k + 1} {i + 1} {j + 1} {fn!r} {ft!r} {ov!r} {bx!r} {by!r}"
              for k, ((i, j), fn, ft, ov, (bx, by)) in enumerate(rows)]
    Path(path).write_text("\n".join(lines) + "\n", encoding="ascii")
