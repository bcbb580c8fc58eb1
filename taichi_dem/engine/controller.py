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
    hold, for ``window`` consecutive steps."""

    pressure_tol: float  # -, relative pressure error
    kinetic_tol: float  # -, kinetic energy per disc in units of Model.energy_scale
    rate_tol: float  # -, box strain rate in units of the rate cap
    window: int  # steps

    @classmethod
    def from_config(cls, loading) -> EquilibriumCriteria:
        """The criteria of a config's ``[loading]`` section."""
        return cls(pressure_tol=loading.pressure_tol, kinetic_tol=loading.kinetic_tol,
                   rate_tol=loading.rate_tol, window=loading.window)
