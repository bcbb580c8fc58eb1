"""Eq. 1 of the paper evaluated from the physical parameters alone, for tests that must not reuse
the package's own force law (``taichi_dem.engine.forces``) or constants (``engine.model``).

U(h) = -A R / (12 h) + 2 pi R sigma^2 / (kappa^2 eps) exp(-kappa h) is evaluated at the shifted gap
g = max(h, 0) + a_c (docs/physics.md §2), its force F = -dU/dg is taken by complex-step
differentiation of U (no hand-written derivative), and the C1 switch 1 - 3t^2 + 2t^3,
t = (h - h_cut/2) / (h_cut/2), takes it to zero at the cutoff h_cut (README "What it computes").
Imported explicitly by the tests (not a pytest conftest).
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import quad


def potential(g, p):
    """Eq. 1, U (J) at surface separation g (m, real or complex) for a ``config.Physics`` p."""
    kappa = 1.0 / p.debye_length
    return (-p.hamaker * p.radius / (12.0 * g)
            + 2.0 * np.pi * p.radius * p.charge_density**2 / (kappa**2 * p.permittivity)
            * np.exp(-kappa * g))


def force(h, p):
    """Capped, switched DLVO force (N, positive repulsive) at gap h (m), array or scalar."""
    h = np.asarray(h, dtype=float)
    g = np.maximum(h, 0.0) + p.min_separation
    step = 1e-30 * p.min_separation  # complex step: dU/dg = Im U(g + i s) / s, exact to rounding
    f = -np.imag(potential(g + 1j * step, p)) / step
    h_on = 0.5 * p.dlvo_cutoff
    t = np.clip((h - h_on) / (p.dlvo_cutoff - h_on), 0.0, 1.0)
    return f * (1.0 - 3.0 * t**2 + 2.0 * t**3)


def energy(h, p):
    """Work (J) the force does from gap h (m) out to the cutoff: int_h^h_cut F dh' (quadrature)."""
    lo = max(float(h), 0.0)
    u = quad(lambda x: float(force(x, p)), lo, p.dlvo_cutoff, epsabs=0.0, epsrel=1e-12,
             limit=200, points=[0.5 * p.dlvo_cutoff])[0] if lo < p.dlvo_cutoff else 0.0
    return u - float(force(0.0, p)) * min(float(h), 0.0)  # constant force for h < 0
