"""Shared fixtures of the engine tests: Taichi on the CPU (1 thread, f64), initialised once.

``taichi_dem.engine.backend.init`` with other settings resets Taichi and invalidates every Simulation
built before, so tests that need other thread counts or precision run in a subprocess
(see tests/test_determinism.py).
"""

from __future__ import annotations

import numpy as np
import pytest

from taichi_dem.engine import backend


@pytest.fixture(scope="session", autouse=True)
def taichi_cpu():
    backend.init("cpu", 1, "f64")
    yield


def _random_discs(n, box, radius, min_dist, rng, max_tries=200_000):
    """n centres in the periodic box with minimum-image centre distances >= min_dist (numpy)."""
    box = np.asarray(box, float)
    pts = []
    tries = 0
    while len(pts) < n:
        tries += 1
        if tries > max_tries:
            raise RuntimeError(f"could not place {n} discs in box {box} (min_dist {min_dist})")
        p = rng.random(2) * box
        if pts:
            d = np.asarray(pts) - p
            d -= box * np.round(d / box)
            if np.min(np.einsum("ij,ij->i", d, d)) < min_dist**2:
                continue
        pts.append(p)
    return np.asarray(pts)


@pytest.fixture(scope="session")
def random_discs():
    """random_discs(n, box, radius, min_dist, rng) -> (n, 2) positions (random sequential addition)."""
    return _random_discs
