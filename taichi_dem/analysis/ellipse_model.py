"""Elliptical-polygon model of cell volume (paper Fig. 9; Matsushima & Blumenfeld).

A cell of order c is modelled as a c-gon with all sides equal to s inscribed in an ellipse of
semi-axes a >= b, aspect ratio beta = b/a: s = 2R for touching discs, or the snapshot's mean bond
length 2R - (mean overlap) (``side``; docs/physics.md §5), which the loaded packings need: the
polygon scales as s^2. Vertex k sits at parametric angle
t_k, P_k = (a cos t_k, b sin t_k). **Vertex-phase convention: vertex 0 on the major axis,
t_0 = 0.** The steps Delta_k = t_{k+1} - t_k and the size a solve

    |P_{k+1} - P_k| = 2 sin(Delta_k/2) sqrt(a^2 sin^2 m_k + b^2 cos^2 m_k) = 2R,
    m_k = t_k + Delta_k/2,   sum_k Delta_k = 2 pi,

(c + 1 equations, c + 1 unknowns; here for s = 2R), solved by scipy least squares with
continuation in beta from the regular polygon at beta = 1 (a = R / sin(pi/c), Delta_k = 2 pi / c).
The area is the affine image of the circle polygon, v_c = (a b / 2) sum_k sin Delta_k; the model
returns v_c / v_g with v_g = pi R^2, times (s / 2R)^2 for another side. Checks: beta = 1 gives
c cot(pi/c) / pi; c = 4 (vertices on the axes under this convention) gives
8 beta / (pi (1 + beta^2)).
"""

from __future__ import annotations

import functools

import numpy as np
from scipy.optimize import least_squares

__all__ = ["inscribed_polygon", "cell_volume_ratio", "model_curves", "regular_polygon_ratio"]


def _side_scale(side: float) -> float:
    if not (np.isfinite(side) and side > 0):
        raise ValueError(f"side: {side!r}; the polygon side in units of R must be finite and > 0")
    return (float(side) / 2.0) ** 2


def regular_polygon_ratio(c, side: float = 2.0) -> np.ndarray:
    """v_c / v_g of the regular c-gon with side s = ``side`` R: c cot(pi/c) / pi (s/2R)^2 (beta = 1)."""
    c = np.asarray(c, dtype=np.float64)
    return c / np.tan(np.pi / c) / np.pi * _side_scale(side)


def _residual(u: np.ndarray, beta: float) -> np.ndarray:
    """Residuals (c+1,) for unknowns u = (a, Delta_0..Delta_{c-1}) with R = 1."""
    a, delta = u[0], u[1:]
    t = np.concatenate([[0.0], np.cumsum(delta)[:-1]])
    m = t + 0.5 * delta
    b = beta * a
    chord = 2.0 * np.sin(0.5 * delta) * np.sqrt((a * np.sin(m)) ** 2 + (b * np.cos(m)) ** 2)
    return np.concatenate([chord - 2.0, [delta.sum() - 2.0 * np.pi]])


def _solve(c: int, beta: float) -> np.ndarray:
    """Unknowns (a, Delta) for R = 1 (a copy of the cached solution)."""
    return np.array(_solve_cached(c, beta))


@functools.lru_cache(maxsize=4096)  # Fig. 9 asks for the same (c, beta) for each side length
def _solve_cached(c: int, beta: float, n_steps: int = 0) -> tuple:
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
    return tuple(u.tolist())


def inscribed_polygon(c: int, beta: float, radius: float = 1.0, side: float = 2.0) -> dict:
    """Equal-sided c-gon, side ``side`` R (default 2R), inscribed in an ellipse of aspect beta,
    vertex 0 on the major axis; radius R in m.

    Returns {"a", "b" (m), "delta" (c,) rad, "vertices" (c,2) m counter-clockwise,
    "area" m^2, "area_over_vg" (v_g = pi R^2)}.
    """
    u = _solve(c, float(beta))
    a, delta = u[0] * radius * np.sqrt(_side_scale(side)), u[1:]
    b = beta * a
    t = np.concatenate([[0.0], np.cumsum(delta)[:-1]])
    area = 0.5 * a * b * np.sin(delta).sum()
    return {"a": a, "b": b, "delta": delta,
            "vertices": np.stack([a * np.cos(t), b * np.sin(t)], 1),
            "area": area, "area_over_vg": area / (np.pi * radius**2)}


def cell_volume_ratio(c: int, beta: float, side: float = 2.0) -> float:
    """Model v_c / v_g for order c, aspect ratio beta and polygon side ``side`` R (Fig. 9 lines)."""
    return float(inscribed_polygon(c, beta, side=side)["area_over_vg"])


def model_curves(orders, betas, side: float = 2.0) -> dict:
    """Fig. 9 lines: {"c": (C,), "beta": (B,), "side" (units of R), "v_over_vg": (B, C)} for the
    given orders, aspect ratios and polygon side."""
    orders = np.asarray(orders, dtype=int)
    betas = np.asarray(betas, dtype=float)
    scale = _side_scale(side)
    out = np.array([[cell_volume_ratio(int(c), float(b)) for c in orders] for b in betas]) * scale
    return {"c": orders, "beta": betas, "side": float(side), "v_over_vg": out}
