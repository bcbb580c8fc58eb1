"""Unbalanced-force ratio on constructed static packings, random forces and rattlers."""

import numpy as np
import pytest

from taichi_dem.analysis import packings as P
from taichi_dem.analysis.balance import unbalanced_force
from taichi_dem.geometry import minimum_image, unit_tangent


def _net_force(x, box, pairs, fn, ft):
    """Per-disc sum of contact forces: on i, -f_n n + f_t t (n the unit branch i -> j, repulsive
    f_n > 0 pushes i away from j), and the opposite on j."""
    d = minimum_image(x[pairs[:, 1]] - x[pairs[:, 0]], box)
    n = d / np.linalg.norm(d, axis=1, keepdims=True)
    f_on_i = -fn[:, None] * n + ft[:, None] * unit_tangent(d)
    out = np.zeros_like(x)
    np.add.at(out, pairs[:, 0], f_on_i)
    np.add.at(out, pairs[:, 1], -f_on_i)
    return out


def test_lattice_with_equal_bond_forces_is_balanced():
    x, box, pairs, _ = P.triangular_lattice(12, 12, radius=5e-9)
    m = pairs.shape[0]
    fn, ft = np.full(m, 3e-11), np.full(m, 1e-11)               # N, same on every bond
    f = _net_force(x, box, pairs, fn, ft)
    r = unbalanced_force(f, pairs, np.hypot(fn, ft))
    assert r.n_discs == x.shape[0] and r.mean_contact_force == pytest.approx(np.hypot(3e-11, 1e-11))
    assert r.max < 1e-14 and r.mean <= r.max


def test_random_forces_are_order_one_and_exact():
    x, box, pairs, _ = P.jammed_packing(600, seed=2)
    rng = np.random.default_rng(1)
    fn = rng.uniform(0.5, 1.5, pairs.shape[0])
    f = _net_force(x, box, pairs, fn, rng.normal(0, 0.3, pairs.shape[0]))
    mag = np.hypot(fn, 0.3)
    r = unbalanced_force(f, pairs, mag, exclude_rattlers=False)
    net = np.linalg.norm(f, axis=1)
    assert r.max == pytest.approx(net.max() / mag.mean(), rel=1e-14)
    assert r.mean == pytest.approx(net.mean() / mag.mean(), rel=1e-14)
    assert 0.2 < r.mean < 5 and r.max > r.mean


def test_rattlers_are_excluded():
    x, box, pairs, _ = P.square_lattice(6, 6, radius=1.0)
    # disc 0 keeps one contact (a rattler once pruned: with it goes nothing else)
    keep = ~(((pairs == 0).any(axis=1)) & ~((pairs[:, 0] == 0) & (pairs[:, 1] == 1)))
    p = pairs[keep]
    mag = np.ones(p.shape[0])
    f = np.zeros_like(x)
    f[0] = [30.0, 40.0]                                        # large residual on the rattler
    f[7] = [0.0, 2.0]
    r = unbalanced_force(f, p, mag)
    assert r.n_discs == x.shape[0] - 1 and r.max == pytest.approx(2.0) and r.mean == pytest.approx(2.0 / 35)
    a = unbalanced_force(f, p, mag, exclude_rattlers=False)
    assert a.n_discs == x.shape[0] and a.max == pytest.approx(50.0)


def test_degenerate_and_bad_input():
    r = unbalanced_force(np.zeros((3, 2)), np.zeros((0, 2), np.int64), np.zeros(0))
    assert np.isnan(r.max) and np.isnan(r.mean_contact_force) and r.n_discs == 0
    with pytest.raises(ValueError, match="disc_force"):
        unbalanced_force(np.zeros((3, 3)), [[0, 1]], [1.0])
    with pytest.raises(ValueError, match="pairs"):
        unbalanced_force(np.zeros((3, 2)), [[0, 3]], [1.0])
    with pytest.raises(ValueError, match="pairs"):
        unbalanced_force(np.zeros((3, 2)), [[0, 1], [1, 0]], [1.0, 1.0])
    with pytest.raises(ValueError, match="contact_force_magnitude"):
        unbalanced_force(np.zeros((3, 2)), [[0, 1]], [1.0, 2.0])
