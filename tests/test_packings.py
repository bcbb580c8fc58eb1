"""Seeded test packings and the periodic contact finder."""

import numpy as np
import pytest

from taichi_dem.analysis import packings as P


@pytest.mark.parametrize("gen, args, z", [
    (P.triangular_lattice, (6, 4), 6), (P.square_lattice, (5, 4), 4), (P.honeycomb_lattice, (3, 2), 3)])
def test_lattice_contacts_exact(gen, args, z):
    x, box, pairs, r = gen(*args, radius=0.5, shift=(0.3, 0.9))
    assert np.all((x >= 0) & (x < box))
    deg = np.bincount(pairs.ravel(), minlength=len(x))
    assert np.all(deg == z)
    d = x[pairs[:, 1]] - x[pairs[:, 0]]
    d -= box * np.round(d / box)
    np.testing.assert_allclose(np.hypot(*d.T), 2 * r, rtol=1e-12)
    assert np.all(pairs[:, 0] < pairs[:, 1])


def test_contact_pairs_matches_brute_force():
    rng = np.random.default_rng(1)
    box = np.array([7.0, 5.0])
    x = rng.random((60, 2)) * box
    p = P.contact_pairs(x, box, 0.5, tol=0.05)
    d = x[None] - x[:, None]
    d -= box * np.round(d / box)
    i, j = np.nonzero(np.triu(np.hypot(d[..., 0], d[..., 1]) <= 1.05, 1))
    assert sorted(map(tuple, p.tolist())) == sorted(zip(i.tolist(), j.tolist()))


@pytest.mark.parametrize("gen", [P.jammed_packing, P.loose_packing])
def test_random_packings_seeded(gen):
    a, b = gen(600, seed=4), gen(600, seed=4)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[2], b[2])
    c = gen(600, seed=5)
    assert not np.array_equal(a[0][:50], c[0][:50]) or len(a[0]) != len(c[0])
    assert 450 < len(a[0]) <= 660


def test_odd_rows_rejected():
    with pytest.raises(ValueError, match="ny: 3"):
        P.triangular_lattice(4, 3)
