"""Unit systems of the exported files: ``si``, ``nm`` (the default) and ``radius``.

Each system is a consistent set of a length, a time and a mass unit (every other unit derives
from them), and names the LAMMPS ``units`` style that uses the same set, so a data file written
in it is read by LAMMPS without conversion:

========  ============  ======================  ===================  ===========  ============
system    length        time                    mass                 force        LAMMPS style
========  ============  ======================  ===================  ===========  ============
si        1 m           1 s                     1 kg                 1 N          ``si``
nm        1 nm          1 ns                    1 ag = 1e-21 kg      1 pN         ``nano``
radius    R             tau = sqrt(m R / F0)    m (one disc)         F0           ``lj``
========  ============  ======================  ===================  ===========  ============

``nm`` is the default: for the paper's discs (R = 5 nm, box ~ 1 um, pull-off force
F0 = 33 pN, contact forces ~ 10-100 pN) it gives numbers of order 1-1000 that OVITO and
ParaView show and render without scale trouble, and the float32 positions of a GSD file keep
a resolution of ~1e-4 nm (the equilibrium overlap F0/k_n is 0.33 nm). Velocities in ``nm``
are in nm/ns = m/s, angular velocities in rad/ns, 2D pressures in pN/nm = 1e-3 N/m.

``radius`` is the reduced (Lennard-Jones style) system of the disc: lengths in R, masses in the
disc mass m, forces in the pull-off force F0 of eq. 1 (so a reduced pressure p R / F0 is half
the paper's P* = p 2R / F0); it needs DLVO on (F0 > 0).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["Units", "UNIT_SYSTEMS", "unit_system"]

UNIT_SYSTEMS = ("si", "nm", "radius")


@dataclass(frozen=True)
class Units:
    """A consistent unit system: how many SI units one export unit is.

    name: "si" | "nm" | "radius"; length m, time s, mass kg (per export unit); lammps: the
    LAMMPS ``units`` style of the same set; symbols: (length, time, mass, force) unit names.
    """

    name: str
    length: float
    time: float
    mass: float
    lammps: str
    symbols: tuple[str, str, str, str]

    @property
    def force(self) -> float:
        """N per force unit."""
        return self.mass * self.length / self.time**2

    @property
    def velocity(self) -> float:
        """m/s per velocity unit."""
        return self.length / self.time

    @property
    def angular_velocity(self) -> float:
        """rad/s per angular-velocity unit."""
        return 1.0 / self.time

    @property
    def inertia(self) -> float:
        """kg m^2 per moment-of-inertia unit."""
        return self.mass * self.length**2

    @property
    def pressure(self) -> float:
        """N/m per 2D pressure (force per length) unit."""
        return self.force / self.length

    @property
    def density(self) -> float:
        """kg/m^3 per (3D) density unit, as LAMMPS's data file reads it."""
        return self.mass / self.length**3

    def describe(self) -> str:
        """One line naming the units, e.g. for file headers."""
        length, time, mass, force = self.symbols
        return (f"units {self.name}: length {length}, time {time}, mass {mass}, force {force} "
                f"(LAMMPS units {self.lammps})")


def unit_system(name: str, radius: float, mass: float, pull_off: float) -> Units:
    """The unit system ``name`` for discs of ``radius`` (m), ``mass`` (kg) and DLVO pull-off
    force ``pull_off`` (N, F0 of eq. 1; only ``radius`` units use it).

    Raises ValueError for an unknown name, or ``radius`` units without a pull-off force."""
    if name == "si":
        return Units("si", 1.0, 1.0, 1.0, "si", ("m", "s", "kg", "N"))
    if name == "nm":
        return Units("nm", 1e-9, 1e-9, 1e-21, "nano", ("nm", "ns", "ag", "pN"))
    if name == "radius":
        if not pull_off > 0:
            raise ValueError(f"--units radius: needs the DLVO pull-off force F0 > 0 as the force "
                             f"unit, the run has F0 = {pull_off!r} N (physics.dlvo = false?); use "
                             "--units si or nm")
        tau = math.sqrt(mass * radius / pull_off)
        return Units("radius", radius, tau, mass, "lj",
                     (f"R = {radius:.6g} m", f"tau = sqrt(m R / F0) = {tau:.6g} s",
                      f"m = {mass:.6g} kg", f"F0 = {pull_off:.6g} N"))
    raise ValueError(f"--units {name!r}: unknown unit system, expected one of {', '.join(UNIT_SYSTEMS)}")
