"""The very loose initial state: N discs placed at random without overlap (seeded)."""

from __future__ import annotations

import math

import numpy as np


def random_loose(n: int, radius: float, packing_fraction: float, aspect: float = 1.0,
                 seed: int = 1, min_gap: float = 0.0, max_tries: int = 200):
    """Random sequential placement of ``n`` discs of ``radius`` (m) without overlap.

    The box (Lx, Ly) (m) has area n pi R^2 / packing_fraction and Ly / Lx = aspect. Discs keep a
    surface gap >= ``min_gap`` (m) across the periodic boundaries. Random sequential addition jams
    near a packing fraction of 0.547, so fractions above 0.5 are refused.

    Returns (position (n, 2) m, box (2,) m).
    """
    if not 0 < packing_fraction <= 0.5:
        raise ValueError(f"packing_fraction = {packing_fraction!r}: random placement needs 0 < phi <= 0.5")
    area = n * math.pi * radius**2 / packing_fraction
    lx = math.sqrt(area / aspect)
    box = np.array([lx, lx * aspect])
    dmin = 2 * radius + min_gap
    ncx, ncy = max(1, int(box[0] // dmin)), max(1, int(box[1] // dmin))
    cell = {}  # (cx, cy) -> list of disc ids; cells are >= dmin wide so 3x3 suffices
    pos = np.empty((n, 2))
    rng = np.random.default_rng(seed)
    placed = 0
    tries = 0
    while placed < n:
        cand = rng.random((256, 2)) * box
        for p in cand:
            cx, cy = int(p[0] / box[0] * ncx) % ncx, int(p[1] / box[1] * ncy) % ncy
            ok = True
            for dx in (-1, 0, 1):
                for dy in (-1, 0, 1):
                    for j in cell.get(((cx + dx) % ncx, (cy + dy) % ncy), ()):
                        d = pos[j] - p
                        d -= box * np.round(d / box)
                        if d[0] * d[0] + d[1] * d[1] < dmin * dmin:
                            ok = False
                            break
                    if not ok:
                        break
                if not ok:
                    break
            if ok:
                pos[placed] = p
                cell.setdefault((cx, cy), []).append(placed)
                placed += 1
                if placed == n:
                    break
        tries += 1
        if tries > max_tries * (n // 256 + 1):
            raise RuntimeError(f"random_loose: could not place {n} discs at phi = {packing_fraction}")
    return pos, box


def thermal_velocities(n: int, speed: float, seed: int = 1) -> np.ndarray:
    """Gaussian velocities (n, 2) m/s with rms speed ``speed`` and zero total momentum."""
    if speed <= 0:
        return np.zeros((n, 2))
    v = np.random.default_rng(seed + 7919).normal(size=(n, 2))
    v -= v.mean(axis=0)
    return v * speed / math.sqrt((v**2).sum(axis=1).mean())
