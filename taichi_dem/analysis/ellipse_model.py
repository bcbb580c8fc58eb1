"""Elliptical-polygon model of cell volume (paper Fig. 9; Matsushima & Blumenfeld).

A cell of order c is modelled as a c-gon with all sides equal to 2R (touching discs) inscribed
in an ellipse of semi-axes a >= b, aspect ratio beta = b/a. Vertex k sits at parametric angle
t_k, P_k = (a cos t_k, b sin t_k). **Vertex-phase convention: vertex 0 on the major axis,
t_0 = 0.** The steps Delta_k = t_{k+1} - t_k and the size a solve

    |P_{k+1} - P_k| = 2 sin(Delta_k/2) sqrt(a^2 sin^2 m_k + b^2 cos^2 m_k) = 2R,
    m_k = t_k + Delta_k/2,   sum_k Delta_k = 2 pi,

(c + 1 equations, c + 1 unknowns), solved by scipy least squares with continuation in beta from
the regular polygon at beta = 1 (a = R / sin(pi/c), Delta_k = 2 pi / c). The area is the affine
image of the circle polygon, v_c = (a b / 2) sum_k sin Delta_k; the model returns v_c / v_g with
v_g = pi R^2. Checks: beta = 1 gives c cot(pi/c) / pi; c = 4 (vertices on the axes under this
convention) gives 8 beta / (pi (1 + beta^2)).
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares

__all__ = ["inscribed_polygon", "cell_volume_ratio", "model_curves", "regular_polygon_ratio"]


def regular_polygon_ratio(c) -> np.ndarray:
    """v_c / v_g of the regular c-gon with side 2R: c cot(pi/c) / pi (beta = 1)."""
    c = np.asarray(c, dtype=np.float64)
    return c / np.tan(np.pi / c) / np.pi


def _residual(u: np.ndarray, beta: float) -> np.ndarray:
    """Residuals (c+1,) for unknowns u = (a, Delta_0..Delta_{c-1}) with R = 1."""
    a, delta = u[0], u[1:]
    t = np.concatenate([[0.0], np.cumsum(delta)[:-1]])
    m = t + 0.5 * delta
    b = beta * a
    chord = 2.0 * np.sin(0.5 * delta) * np.sqrt((a * np.sin(m)) ** 2 + (b * np.cos(m)) ** 2)
    return np.concatenate([chord - 2.0, [delta.sum() - 2.0 * np.pi]])


def _solve(c: int, beta: float, n_steps: int = 0) -> np.ndarray:
    """Unknowns (a, Delta) for R = 1, continued from beta = 1 in ``n_steps`` steps."""
    if c < 3 or int(c) != c:
        raise ValueError(f"c: {c!r}; the cell order must be an integer >= 3")
    if not (0.0 < beta <= 1.0):
        raise ValueError(f"beta: {beta!r}; the aspect ratio b/a must lie in (0, 1]")
    c = int(c)
    u = np.concatenate([[1.0 / np.sin(np.pi / c)], np.full(c, 2.0 * np.pi / c)])
    n = n_steps or max(2, int(np.ceil((1.0 - beta) / 0.05)))
    for bt in np.linspace(1.0, beta, n + 1)[1:]:
        sol = least_squares(_residual, u, args=(bt,), xtol=1e-15, ftol=1e-15, gtol=1e-15,
                            bounds=([0.0] + [0.0] * c, [np.inf] + [2 * np.pi] * c))
        u = sol.x
    if np.max(np.abs(_residual(u, beta))) > 1e-9:
        raise ValueError(f"beta: {beta!r}; no equal-sided {c}-gon found in that ellipse (residual "
                         f"{np.max(np.abs(_residual(u, beta))):.2e})")
    return u


def inscribed_polygon(c: int, beta: float, radius: float = 1.0) -> dict:
    """Equal-sided (2R) c-gon inscribed in an ellipse of aspect beta, vertex 0 on the major axis.

    Returns {"a", "b" (m), "delta" (c,) rad, "vertices" (c,2) m counter-clockwise,
    "area" m^2, "area_over_vg"}.
    """
    u = _solve(c, float(beta))
    a, delta = u[0] * radius, u[1:]
    b = beta * a
    t = np.concatenate([[0.0], np.cumsum(delta)[:-1]])
    area = 0.5 * a * b * np.sin(delta).sum()
    return {"a": a, "b": b, "delta": delta,
            "vertices": np.stack([a * np.cos(t), b * np.sin(t)], 1),
            "area": area, "area_over_vg": area / (np.pi * radius**2)}


def cell_volume_ratio(c: int, beta: float) -> float:
    """Model v_c / v_g for order c and aspect ratio beta (Fig. 9 dashed lines)."""
    return float(inscribed_polygon(c, beta)["area_over_vg"])


def model_curves(orders, betas) -> dict:
    """Fig. 9 lines: {"c": (C,), "beta": (B,), "v_over_vg": (B, C)} for the given orders/betas."""
    orders = np.asarray(orders, dtype=int)
    betas = np.asarray(betas, dtype=float)
    out = np.array([[cell_volume_ratio(int(c), float(b)) for c in orders] for b in betas])
    return {"c": orders, "beta": betas, "v_over_vg": out}
