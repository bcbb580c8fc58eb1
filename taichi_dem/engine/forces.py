"""Pair force laws: each a small ``@ti.func`` with a numpy twin of identical arithmetic.

Sign conventions (pair i-j, n = unit vector from i to j, t = (-n_y, n_x)):
- normal forces are scalars along the line of centres, positive = repulsive (pushes i along -n);
- the tangential force f_t is the scalar force on disc i along t (disc j gets -f_t t);
- h = r - 2R is the surface gap (m), overlap delta = -h.

The Taichi functions are elementwise, so they take scalars or ti.Vectors of lanes (the engine
evaluates blocks of pairs at once, which LLVM turns into SIMD code); the numpy twins accept
arrays.
"""


import numpy as np
import taichi as ti


# ---- DLVO, eq. 1 with the minimum separation a_c and a smooth cut-off ---------------------------
# F(g) = -dU/dg = -A R / (12 g^2) + 2 pi R sigma^2 / (kappa eps) exp(-kappa g),  g = max(h, 0) + a_c.
# For h < 0 (overlap) the force keeps its contact value F(a_c) (docs/physics.md §2: the "shift" reading of the minimum separation).
# It is multiplied by a C1 switch S(h): 1 for h <= h_on, 1 - 3t^2 + 2t^3 with
# t = (h - h_on) / (h_cut - h_on) up to h_cut, and 0 beyond, so there is no force jump.


@ti.func
def dlvo_force(h, vdw, edl, kappa, a_c, h_on, h_cut):
    """DLVO normal force (N, positive repulsive) at gap h (m). Branch-free: 0 for h >= h_cut."""
    g = ti.max(h, 0.0) + a_c
    f = -vdw / (g * g) + edl * ti.exp(-kappa * g)
    t = ti.min(ti.max((h - h_on) / (h_cut - h_on), 0.0), 1.0)
    return f * (1.0 - t * t * (3.0 - 2.0 * t))


def dlvo_force_np(h, vdw, edl, kappa, a_c, h_on, h_cut):
    """Numpy twin of :func:`dlvo_force` (arrays or scalars)."""
    h = np.asarray(h, dtype=float)
    g = np.maximum(h, 0.0) + a_c
    f = -vdw / (g * g) + edl * np.exp(-kappa * g)
    t = np.clip((h - h_on) / (h_cut - h_on), 0.0, 1.0)
    return f * (1.0 - t * t * (3.0 - 2.0 * t))


def dlvo_potential_np(g, vdw, edl, kappa):
    """Eq. 1 as written: U(g) = -A R/(12 g) + 2 pi R sigma^2/(kappa^2 eps) exp(-kappa g) (J)."""
    g = np.asarray(g, dtype=float)
    return -vdw / g + edl / kappa * np.exp(-kappa * g)


def dlvo_energy_np(h, vdw, edl, kappa, a_c, h_on, h_cut, n=4001):
    """Potential energy (J) of the capped, switched DLVO force: U(h) = int_h^h_cut F dh'.

    For h < 0 the force is constant, so U(h) = U(0) - F(a_c) h. Used by tests (energy
    conservation) and for the adhesion energy.
    """
    h = float(h)
    hs = np.linspace(max(h, 0.0), h_cut, n)
    f = dlvo_force_np(hs, vdw, edl, kappa, a_c, h_on, h_cut)
    u = float(np.trapezoid(f, hs)) if h < h_cut else 0.0
    if h < 0:
        u += -float(dlvo_force_np(0.0, vdw, edl, kappa, a_c, h_on, h_cut)) * h
    return u


# Tabulated form: F sampled at h_k = k h_cut / n (k = 0..n) and interpolated linearly; below h = 0
# it keeps F(a_c) (the cap) and above h_cut it is 0. Relative error ~ (3/4) (h_cut / (n a_c))^2
# near contact, e.g. 2e-5 for n = 2048 with the default h_cut = R and a_c = R / 10.


def dlvo_table_np(n, vdw, edl, kappa, a_c, h_on, h_cut):
    """(n + 1,) samples of :func:`dlvo_force_np` on [0, h_cut] (N)."""
    return dlvo_force_np(np.linspace(0.0, h_cut, n + 1), vdw, edl, kappa, a_c, h_on, h_cut)


@ti.func
def _lerp_table(table: ti.template(), n: ti.template(), x):
    k = ti.min(ti.cast(x, ti.i32), n - 1)
    return table[k] + (x - k) * (table[k + 1] - table[k])


@ti.func
def dlvo_force_tabulated(h, table: ti.template(), n: ti.template(), inv_dh):
    """Linear interpolation in ``table`` (n + 1 samples, spacing 1 / inv_dh m) at the gaps h (m):
    a ti.Vector of lanes (the pair loop works on blocks of pairs); one table lookup per lane."""
    x = ti.min(ti.max(h * inv_dh, 0.0), n * 1.0)
    return ti.Vector([_lerp_table(table, n, x[c]) for c in ti.static(range(x.n))])


def dlvo_force_tabulated_np(h, table, h_cut):
    """Numpy twin of :func:`dlvo_force_tabulated`."""
    n = len(table) - 1
    return np.interp(np.clip(np.asarray(h, float), 0.0, h_cut), np.linspace(0.0, h_cut, n + 1), table)


# ---- normal contact: linear spring + dashpot on the overlap -------------------------------------


@ti.func
def normal_contact_force(overlap, vn, kn, cn):
    """Spring-dashpot normal force (N, positive repulsive); vn = d(gap)/dt (m/s, > 0 separating)."""
    return kn * overlap - cn * vn


def normal_contact_force_np(overlap, vn, kn, cn):
    return kn * np.asarray(overlap, dtype=float) - cn * np.asarray(vn, dtype=float)


# ---- tangential contact: spring + dashpot with history, Coulomb slider -------------------------
# In 2D the tangential spring stretch xi is a scalar along t; storing it along the current t is the
# projection onto the current tangent plane (it turns with the contact, magnitude kept).


@ti.func
def tangential_force(xi, vt, dt, fn, ks, cs, mu):
    """Advance the tangential history and return (force on i along t (N), new xi (m)).

    xi: spring stretch (m); vt: tangential slip velocity of j relative to i at the contact (m/s);
    fn: contact normal force (N); the Coulomb bound is mu * max(fn, 0). When the trial force
    exceeds it the contact slides: the force sits on the bound and the spring is reset so that
    ks xi + cs vt equals it. Requires ks > 0.
    """
    xi_new = xi + vt * dt
    ft = ks * xi_new + cs * vt
    bound = mu * ti.max(fn, 0.0)
    slide = ti.abs(ft) > bound
    ft_slide = ti.select(ft > 0.0, bound, -bound)
    return ti.select(slide, ft_slide, ft), ti.select(slide, (ft_slide - cs * vt) * (1.0 / ks), xi_new)


def tangential_force_np(xi, vt, dt, fn, ks, cs, mu):
    """Numpy twin of :func:`tangential_force` (scalars or arrays)."""
    xi_new = np.asarray(xi, dtype=float) + np.asarray(vt, dtype=float) * dt
    ft = ks * xi_new + cs * vt
    bound = mu * np.maximum(fn, 0.0)
    slide = np.abs(ft) > bound
    ft_s = np.sign(ft) * bound
    return np.where(slide, ft_s, ft), np.where(slide, (ft_s - cs * vt) / ks, xi_new)
