"""Seeded test packings in a doubly periodic box, with their contact pairs (pure numpy/scipy).

Every generator returns ``(position (N,2) m, box (2,) m, pairs (M,2) int64 with i < j, radius m)``.
Lattices have exact contacts (centre distance 2R); the random packings are a triangular lattice
with random vacancies and a small uniform jitter, contacts being pairs closer than a distance
threshold. They are *graph* test beds (discs may overlap by a few % of R), not mechanical states;
the jitter is small enough that the straight-edge contact graph stays planar on the torus.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from taichi_dem.geometry import wrap

__all__ = ["contact_pairs", "triangular_lattice", "square_lattice", "honeycomb_lattice",
           "jammed_packing", "loose_packing"]


def contact_pairs(position, box, radius: float, tol: float = 1e-9) -> np.ndarray:
    """Periodic minimum-image pairs with centre distance <= 2R (1 + tol); (M,2) int64, i < j.

    Uses ``scipy.spatial.cKDTree(boxsize=box)``; positions must lie in [0, Lx) x [0, Ly).
    """
    b = np.asarray(box, dtype=np.float64)
    x = wrap(np.asarray(position, dtype=np.float64), b)
    tree = cKDTree(x, boxsize=b)
    p = tree.query_pairs(2.0 * radius * (1.0 + tol), output_type="ndarray").astype(np.int64)
    p.sort(axis=1)
    return p[np.lexsort((p[:, 1], p[:, 0]))]


def _finish(x, box, radius, shift, tol=1e-6):
    x = wrap(x + np.asarray(shift, dtype=np.float64), box)
    return x, np.asarray(box, dtype=np.float64), contact_pairs(x, box, radius, tol), float(radius)


def triangular_lattice(nx: int, ny: int, radius: float = 1.0, shift=(0.0, 0.0)):
    """Triangular lattice of nx * ny touching discs (ny even); cells are triangles, area sqrt(3) R^2."""
    if ny % 2:
        raise ValueError(f"ny: {ny}; the periodic triangular lattice needs an even number of rows")
    a = 2.0 * radius
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="xy")
    x = np.stack([(i + 0.5 * (j % 2)) * a, j * a * np.sqrt(3) / 2], -1).reshape(-1, 2).astype(float)
    return _finish(x, (nx * a, ny * a * np.sqrt(3) / 2), radius, shift)


def square_lattice(nx: int, ny: int, radius: float = 1.0, shift=(0.0, 0.0)):
    """Square lattice of nx * ny touching discs; cells are squares of area 4 R^2."""
    a = 2.0 * radius
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="xy")
    x = np.stack([i * a, j * a], -1).reshape(-1, 2).astype(float)
    return _finish(x, (nx * a, ny * a), radius, shift)


def honeycomb_lattice(nx: int, ny: int, radius: float = 1.0, shift=(0.0, 0.0)):
    """Honeycomb of nx * ny rectangular unit cells (4 discs each, bond a = 2R).

    Unit cell sqrt(3) a x 3a with discs at (0,0), (sqrt3 a/2, a/2), (sqrt3 a/2, 3a/2), (0, 2a);
    cells are hexagons of area (3 sqrt(3)/2) a^2.
    """
    a = 2.0 * radius
    w, h = np.sqrt(3) * a, 3.0 * a
    basis = np.array([[0, 0], [w / 2, a / 2], [w / 2, 1.5 * a], [0, 2 * a]])
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="xy")
    origin = np.stack([i * w, j * h], -1).reshape(-1, 1, 2)
    x = (origin + basis[None]).reshape(-1, 2)
    return _finish(x, (nx * w, ny * h), radius, shift)


def _jittered(n: int, vacancy: float, jitter: float, threshold: float, seed: int, radius: float):
    """Triangular lattice of about n sites, a fraction ``vacancy`` removed at random, each disc
    displaced uniformly in [-jitter, jitter]^2 R; contacts: centre distance <= 2R * threshold."""
    rng = np.random.default_rng(seed)
    ny = max(2, int(round(np.sqrt(n * np.sqrt(3) / 2) / 2)) * 2)
    nx = max(2, int(round(n / ny)))
    x, box, _, _ = triangular_lattice(nx, ny, radius)
    x = x[rng.random(x.shape[0]) >= vacancy]
    x = wrap(x + rng.uniform(-jitter, jitter, x.shape) * radius, box)
    return x, box, contact_pairs(x, box, radius, threshold - 1.0), float(radius)


def jammed_packing(n: int = 900, seed: int = 0, radius: float = 1.0):
    """Dense jammed-like packing (~n discs): 3 % vacancies, jitter 0.12 R, threshold 2R * 1.04.

    Mean pruned coordination about 4.5, almost no rattlers; cell orders 3 to ~25.
    """
    return _jittered(n, 0.03, 0.12, 1.04, seed, radius)


def loose_packing(n: int = 900, seed: int = 0, radius: float = 1.0):
    """Loose packing (~n discs): 12 % vacancies, jitter 0.15 R, threshold 2R * 1.02.

    Mean pruned coordination ~3.3, ~6 % rattlers, floating clusters in some voids, cell orders
    from 3 to over a hundred.
    """
    return _jittered(n, 0.12, 0.15, 1.02, seed, radius)
