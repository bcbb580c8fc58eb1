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
# F(g) = -dU/dg = -A R / (12 g^2) + 2 pi R sigma^2 / (kappa eps) exp(-kappa g), evaluated at the gap
# g(h) of the minimum-separation rule (docs/physics.md §2, ``physics.min_separation_rule``):
#   "shift": g = max(h, 0) + a_c  (the whole curve moved by a_c; F(a_c) for h <= 0),
#   "cap":   g = max(h, a_c)      (eq. 1 unchanged for h >= a_c, held at F(a_c) below).
# Both give the pull-off force F0 = -F(a_c) at contact. The rule is a compile-time choice
# (``ti.template()``, ``ti.static``): the reading not in use is not compiled.
# The force is multiplied by a C1 switch S(h): 1 for h <= h_on, 1 - 3t^2 + 2t^3 with
# t = (h - h_on) / (h_cut - h_on) up to h_cut, and 0 beyond, so there is no force jump.

MIN_SEPARATION_RULES = ("shift", "cap")


@ti.func
def dlvo_gap(h, a_c, rule: ti.template()):
    """Gap g (m) at which eq. 1 is evaluated for the surface gap h (m) under ``rule``."""
    g = h
    if ti.static(rule == "cap"):
        g = ti.max(h, a_c)
    else:
        g = ti.max(h, 0.0) + a_c
    return g


def dlvo_gap_np(h, a_c, rule):
    """Numpy twin of :func:`dlvo_gap`."""
    h = np.asarray(h, dtype=float)
    if rule not in MIN_SEPARATION_RULES:
        raise ValueError(f"rule = {rule!r}: allowed {MIN_SEPARATION_RULES}")
    return np.maximum(h, a_c) if rule == "cap" else np.maximum(h, 0.0) + a_c


@ti.func
def dlvo_force(h, vdw, edl, kappa, a_c, h_on, h_cut, rule: ti.template()):
    """DLVO normal force (N, positive repulsive) at gap h (m). Branch-free: 0 for h >= h_cut."""
    g = dlvo_gap(h, a_c, rule)
    f = -vdw / (g * g) + edl * ti.exp(-kappa * g)
    t = ti.min(ti.max((h - h_on) / (h_cut - h_on), 0.0), 1.0)
    return f * (1.0 - t * t * (3.0 - 2.0 * t))


def dlvo_force_np(h, vdw, edl, kappa, a_c, h_on, h_cut, rule):
    """Numpy twin of :func:`dlvo_force` (arrays or scalars)."""
    h = np.asarray(h, dtype=float)
    g = dlvo_gap_np(h, a_c, rule)
    f = -vdw / (g * g) + edl * np.exp(-kappa * g)
    t = np.clip((h - h_on) / (h_cut - h_on), 0.0, 1.0)
    return f * (1.0 - t * t * (3.0 - 2.0 * t))


def dlvo_potential_np(g, vdw, edl, kappa):
    """Eq. 1 as written: U(g) = -A R/(12 g) + 2 pi R sigma^2/(kappa^2 eps) exp(-kappa g) (J)."""
    g = np.asarray(g, dtype=float)
    return -vdw / g + edl / kappa * np.exp(-kappa * g)


def dlvo_energy_np(h, vdw, edl, kappa, a_c, h_on, h_cut, rule, n=4001):
    """Potential energy (J) of the DLVO force of ``rule`` (capped, switched): U(h) = int_h^h_cut F dh'.

    For h < 0 the force is constant, so U(h) = U(0) - F(a_c) h; under "cap" it is constant up
    to h = a_c too. The smooth part is integrated by the trapezoid rule on n points spaced
    geometrically in the gap g (dense near contact, where F varies fastest: relative error
    ~1e-7 for n = 4001). -U(0) is the work to separate an unloaded pair from touching to
    h_cut, the well depth (docs/physics.md §2). Used for the adhesion energy and by tests.
    """
    h = float(h)
    if h >= h_cut:
        return 0.0
    lo = max(h, 0.0)
    u = 0.0
    if h < 0:
        u -= float(dlvo_force_np(0.0, vdw, edl, kappa, a_c, h_on, h_cut, rule)) * h
    if rule == "cap" and lo < a_c:  # the plateau F(a_c) S(h') on [lo, min(a_c, h_cut)]
        top = min(a_c, h_cut)
        hs = np.linspace(lo, top, n)
        u += float(np.trapezoid(dlvo_force_np(hs, vdw, edl, kappa, a_c, h_on, h_cut, rule), hs))
        lo = top
    if lo < h_cut:
        off = a_c if rule == "shift" else 0.0  # g = h + off on the smooth part
        hs = np.geomspace(lo + off, h_cut + off, n) - off
        hs[0], hs[-1] = lo, h_cut
        u += float(np.trapezoid(dlvo_force_np(hs, vdw, edl, kappa, a_c, h_on, h_cut, rule), hs))
    return u


# Tabulated form: F sampled at h_k = h_0 + k (h_cut - h_0) / n (k = 0..n) and interpolated
# linearly; below h_0 it keeps F(h_0) = F(a_c) and above h_cut it is 0. The table starts where the
# law leaves its plateau, h_0 = 0 ("shift") or a_c ("cap", so its kink at a_c is a sample). Relative
# error ~ (3/4) ((h_cut - h_0) / (n a_c))^2 near contact, e.g. 2e-5 for n = 2048 with the default
# h_cut = R and a_c = R / 10.


def dlvo_table_start(a_c, rule):
    """First sampled gap h_0 (m) of the DLVO table of ``rule``: 0 ("shift") or a_c ("cap")."""
    if rule not in MIN_SEPARATION_RULES:
        raise ValueError(f"rule = {rule!r}: allowed {MIN_SEPARATION_RULES}")
    return a_c if rule == "cap" else 0.0


def dlvo_table_np(n, vdw, edl, kappa, a_c, h_on, h_cut, rule):
    """(n + 1,) samples of :func:`dlvo_force_np` on [h_0, h_cut] (N), h_0 = dlvo_table_start."""
    h0 = dlvo_table_start(a_c, rule)
    return dlvo_force_np(np.linspace(h0, h_cut, n + 1), vdw, edl, kappa, a_c, h_on, h_cut, rule)


@ti.func
def _lerp_table(table: ti.template(), n: ti.template(), x):
    k = ti.min(ti.cast(x, ti.i32), n - 1)
    return table[k] + (x - k) * (table[k + 1] - table[k])


@ti.func
def dlvo_force_tabulated(h, table: ti.template(), n: ti.template(), inv_dh, h0: ti.template()):
    """Linear interpolation in ``table`` (n + 1 samples from the gap h0 (m, a compile-time
    constant), spacing 1 / inv_dh m) at the gaps h (m): a ti.Vector of lanes (the pair loop
    works on blocks of pairs); one table lookup per lane."""
    u = h
    if ti.static(h0 != 0.0):
        u = h - h0
    x = ti.min(ti.max(u * inv_dh, 0.0), n * 1.0)
    return ti.Vector([_lerp_table(table, n, x[c]) for c in ti.static(range(x.n))])


def dlvo_force_tabulated_np(h, table, h0, h_cut):
    """Numpy twin of :func:`dlvo_force_tabulated`: table on [h0, h_cut] (m)."""
    n = len(table) - 1
    return np.interp(np.clip(np.asarray(h, float), h0, h_cut), np.linspace(h0, h_cut, n + 1), table)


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
# The slider's bound is mu max(f, 0) with f the normal force of the friction-bound choice
# (docs/physics.md §2, ``physics.friction_bound``, compile-time like the minimum separation):
#   "contact": f = the contact (spring-dashpot) force alone, so an unloaded adhesive contact,
#              whose spring holds the DLVO pull, carries friction up to mu F0;
#   "net":     f = contact + DLVO force, so a contact at zero net normal load carries none.

FRICTION_BOUNDS = ("contact", "net")


@ti.func
def friction_normal_force(fn_contact, fn_dlvo, bound: ti.template()):
    """Normal force (N, positive compressive) that bounds friction under ``bound``."""
    f = fn_contact
    if ti.static(bound == "net"):
        f = fn_contact + fn_dlvo
    return f


def friction_normal_force_np(fn_contact, fn_dlvo, bound):
    """Numpy twin of :func:`friction_normal_force`."""
    if bound not in FRICTION_BOUNDS:
        raise ValueError(f"bound = {bound!r}: allowed {FRICTION_BOUNDS}")
    fc = np.asarray(fn_contact, dtype=float)
    return fc + np.asarray(fn_dlvo, dtype=float) if bound == "net" else fc



@ti.func
def tangential_force(xi, vt, dt, fn, ks, cs, mu):
    """Advance the tangential history and return (force on i along t (N), new xi (m)).

    xi: spring stretch (m); vt: tangential slip velocity of j relative to i at the contact (m/s);
    fn: the normal force that bounds friction (N, :func:`friction_normal_force`); the Coulomb
    bound is mu * max(fn, 0). When the trial force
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
