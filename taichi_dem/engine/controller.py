"""Stress controller: an isotropic servo on the box lengths (the oedometer loading), and the
equilibrium criteria the Simulation tests while it runs.

Each axis a strains at rate  dL_a/dt / L_a = -clip(gain * (p_ext - sigma_aa) / p_ext, -1, 1) * rate_max,
so the box shrinks while the internal stress (contact + DLVO pairs, i.e. including the attractive
"agglomeration stress", plus the kinetic part) is below the external pressure and grows above it.
The cap keeps the loading quasi-static: the inertial number I = rate * sqrt(m / p_ext) stays below
``controller.max_inertial_number`` (docs/physics.md §4), i.e. rate_max = I_max sqrt(p_ext / m).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import taichi as ti


@ti.func
def servo_rate(sigma, p_ext, gain, rate_max):
    """Box strain rate (1/s) of one axis from its stress sigma (N/m) and the target p_ext (N/m)."""
    err = gain * (p_ext - sigma) / p_ext
    err = ti.min(ti.max(err, -1.0), 1.0)
    return -err * rate_max


def servo_rate_np(sigma, p_ext, gain, rate_max):
    """Numpy twin of :func:`servo_rate`."""
    err = np.clip(gain * (p_ext - np.asarray(sigma, float)) / p_ext, -1.0, 1.0)
    return -err * rate_max


def rate_cap(p_ext: float, mass: float, max_inertial_number: float) -> float:
    """rate_max = I_max sqrt(p_ext / m) (1/s) for p_ext in N/m and the disc mass m in kg."""
    if p_ext <= 0 or mass <= 0:
        raise ValueError(f"rate_cap: p_ext = {p_ext!r} N/m and mass = {mass!r} kg must be > 0")
    return max_inertial_number * math.sqrt(p_ext / mass)


@dataclass(frozen=True)
class EquilibriumCriteria:
    """When a load step counts as equilibrated (config ``[loading]``): every
    ``controller.interval`` steps, |p - p_ext| <= pressure_tol p_ext, the kinetic energy per disc
    <= kinetic_tol Model.energy_scale and max |box strain rate| <= rate_tol rate_max must all
    hold, for ``window`` consecutive steps.

    The kinetic energy tested is the criterion energy of :func:`criterion_kinetic_energy_np`:
    translational plus rotational, leaving out the spin of *free spinners* under the net
    friction bound (see there)."""

    pressure_tol: float  # -, relative pressure error
    kinetic_tol: float  # -, kinetic energy per disc in units of Model.energy_scale
    rate_tol: float  # -, box strain rate in units of the rate cap
    window: int  # steps

    @classmethod
    def from_config(cls, loading) -> EquilibriumCriteria:
        """The criteria of a config's ``[loading]`` section."""
        return cls(pressure_tol=loading.pressure_tol, kinetic_tol=loading.kinetic_tol,
                   rate_tol=loading.rate_tol, window=loading.window)


# Free spinners (docs/physics.md §2, "net" friction bound). Under physics.friction_bound = "net"
# the slider's bound is mu max(f_contact + f_DLVO, 0): a touching pair in net tension carries no
# tangential force at all. A disc none of whose touching pairs is in net compression therefore
# takes no torque: its spin is exactly conserved (measured: 35,884.7269013898 rad/s unchanged
# over 50,000 steps of an N = 900 packing) and moves nothing else, since spin enters the forces
# only through the tangential force. Its rotational energy can never decay, so the equilibrium
# test leaves it out; every other kinetic energy counts. Under the "contact" bound every
# touching pair has friction, and nothing is left out.
def free_spinners_np(n: int, contacts, friction_bound: str) -> np.ndarray:
    """(n,) bool: discs whose spin the equilibrium test leaves out (see above). ``contacts``: the
    touching pairs with their net normal forces (:class:`~taichi_dem.state.Contacts`, N,
    positive compressive)."""
    free = np.zeros(n, bool)
    if friction_bound == "net":
        free[:] = True
        bearing = contacts.pairs[np.asarray(contacts.normal_force) > 0.0]
        free[bearing.ravel()] = False
    return free


def criterion_kinetic_energy_np(mass: float, inertia: float, velocity, omega, free) -> float:
    """Numpy twin of the energy the equilibrium test compares (J): sum of m v^2 / 2 + I w^2 / 2
    over the discs, without I w^2 / 2 of the ``free`` discs (:func:`free_spinners_np`).
    velocity (n, 2) m/s, omega (n,) rad/s, mass kg, inertia kg m^2."""
    v = np.asarray(velocity, float)
    w = np.where(free, 0.0, np.asarray(omega, float))
    return float(0.5 * mass * np.sum(v * v) + 0.5 * inertia * np.sum(w * w))
