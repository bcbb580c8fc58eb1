"""The pair force laws evaluated in numpy, pair by pair, at a given state: the expected forces of
the engine tests (imported explicitly, not a pytest conftest).

Uses the numpy twins of ``taichi_dem.engine.forces`` (each tested against its ``@ti.func`` and
against eq. 1 in tests/test_forces.py) and nothing of the Simulation: brute-force minimum-image
pairs, the relative velocity with the affine part rate * branch, the tabulated DLVO force of the
model's minimum-separation rule, the friction bound of the model's option.
"""

from __future__ import annotations

import numpy as np

from taichi_dem.engine import forces


def pair_forces(md, x, v, w, box, rate=(0.0, 0.0), stretch=None):
    """Forces of every pair closer than the cutoff (2R + h_cut, 2R without DLVO), as set_state
    computes them (the tangential history not advanced): rows (i, j, branch d (2,) m, normal
    force fn N (positive repulsive), tangential force ft N on i along t, force on i (2,) N).

    md: the Model; x, v (N, 2) m, m/s; w (N,) rad/s; box (2,) m; rate (2,) box strain rate 1/s;
    stretch: {(i, j): tangential spring stretch along t (m)} (none: no history).
    """
    stretch = stretch or {}
    R = md.radius
    rate = np.asarray(rate, dtype=float)
    if md.dlvo:
        table = forces.dlvo_table_np(md.dlvo_table, md.vdw, md.edl, md.kappa, md.a_c, md.h_on,
                                     md.h_cut, md.min_separation_rule)
    rows = []
    n = len(x)
    for i in range(n):
        for j in range(i + 1, n):
            d = x[j] - x[i]
            d -= box * np.round(d / box)
            r = np.linalg.norm(d)
            h = r - 2 * R
            if h >= md.h_cut:
                continue
            nrm = d / r
            t = np.array([-nrm[1], nrm[0]])
            fd = (float(forces.dlvo_force_tabulated_np(h, table, md.dlvo_table_start, md.h_cut))
                  if md.dlvo else 0.0)
            fn = fd
            ft = 0.0
            if h < 0:
                vrel = v[j] - v[i] + rate * d  # peculiar velocities plus the affine part
                fc = float(forces.normal_contact_force_np(-h, vrel @ nrm, md.kn, md.cn))
                fn += fc
                vt = vrel @ t - R * (w[i] + w[j])
                xi = stretch.get((i, j), 0.0)
                fb = forces.friction_normal_force_np(fc, fd, md.friction_bound)  # the option's bound
                ft = float(forces.tangential_force_np(xi, vt, 0.0, fb, md.ks, md.cs, md.mu)[0])
            rows.append((i, j, d, fn, ft, -fn * nrm + ft * t))
    return rows
