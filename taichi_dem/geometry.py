"""Periodic-box geometry in numpy: the one minimum image, wrap and tangent every numpy consumer
calls (the Taichi kernels use their own branch-free twin, ``engine.neighbor.min_image_inside``).

The box is doubly periodic, ``box = (Lx, Ly)`` in m, positions wrapped into [0, Lx) x [0, Ly).
"""

from __future__ import annotations

import numpy as np

__all__ = ["minimum_image", "wrap", "unit_tangent", "unwrap_loop"]


def minimum_image(d, box) -> np.ndarray:
    """Minimum-image displacement vectors of ``d`` (..., 2) m in a box (2,) m: each component
    shifted by a whole number of box lengths into [-L/2, L/2]."""
    d = np.asarray(d, dtype=np.float64)
    box = np.asarray(box, dtype=np.float64)
    return d - box * np.round(d / box)


def wrap(position, box) -> np.ndarray:
    """Positions (..., 2) m wrapped into [0, Lx) x [0, Ly) strictly (as ``cKDTree(boxsize=box)``
    requires): ``np.mod`` rounds a tiny negative coordinate up to exactly L, which becomes 0."""
    box = np.asarray(box, dtype=np.float64)
    p = np.mod(np.asarray(position, dtype=np.float64), box)
    return np.where(p >= box, 0.0, p)


def unit_tangent(d) -> np.ndarray:
    """Unit tangents t = (-n_y, n_x) (M, 2) of branch vectors d (M, 2), n = d / |d| (the
    contact frame of the tangential force and history)."""
    d = np.asarray(d, dtype=np.float64)
    n = d / np.linalg.norm(d, axis=1, keepdims=True)
    return np.stack([-n[:, 1], n[:, 0]], axis=1)


def unwrap_loop(points, box) -> np.ndarray:
    """Unwrapped coordinates (k, 2) m of a closed loop of wrapped points (k, 2): the first point
    stays, each next one follows by the minimum image of the step (a cell polygon on the torus)."""
    p = np.asarray(points, dtype=np.float64)
    steps = minimum_image(np.diff(p, axis=0), box)
    return np.vstack([p[:1], p[:1] + np.cumsum(steps, axis=0)])
