"""Cell shape: b/a by order, and the vertex ellipse against exact constructions."""

import numpy as np
import pytest

from taichi_dem.analysis import packings as P
from taichi_dem.analysis.cells import find_cells
from taichi_dem.analysis.ellipse_model import inscribed_polygon
from taichi_dem.analysis.shape import ba_by_order, cell_ellipses, cell_vertices, vertex_ellipses
from taichi_dem.geometry import unwrap_loop, wrap


def _rot(theta):
    return np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])


def _regular(c, rho, phase):
    t = phase + 2 * np.pi * np.arange(c) / c
    return rho * np.stack([np.cos(t), np.sin(t)], 1)


def _axis_difference(a, b):
    """Difference of axis angles (rad) modulo pi, in [-pi/2, pi/2)."""
    return np.mod(np.asarray(a) - b + np.pi / 2, np.pi) - np.pi / 2


def _flat(polys):
    return np.vstack(polys), np.concatenate([[0], np.cumsum([len(p) for p in polys])])


def test_ba_by_order_hand_example():
    order = [3, 3, 4, 5, 6, 7, 9, 8, 10, 15, 2]
    ratio = [0.9, 0.7, 0.5, 0.4, 0.6, 0.2, 0.4, 0.9, 0.3, 0.5, 1.0]
    r = ba_by_order(order, ratio)
    assert r.label == ("3", "4", "5", "6", "7-9", ">=10")
    np.testing.assert_array_equal(r.count, [2, 1, 1, 1, 3, 2])
    np.testing.assert_allclose(r.mean, [0.8, 0.5, 0.4, 0.6, 0.5, 0.4], rtol=1e-15)
    assert r.sem[0] == pytest.approx(np.std([0.9, 0.7], ddof=1) / np.sqrt(2))
    assert np.isnan(r.sem[1]) and r.n_unbinned == 1                # order 2 is in no bin
    np.testing.assert_array_equal(r.hi, [3, 4, 5, 6, 9, -1])
    e = ba_by_order([3, 4], [0.5, 0.5], bins=((3, 3), (5, None)))
    assert e.count.tolist() == [1, 0] and np.isnan(e.mean[1]) and e.n_unbinned == 1
    with pytest.raises(ValueError, match="bins"):
        ba_by_order(order, ratio, bins=((3, 5), (5, 6)))
    with pytest.raises(ValueError, match="bins"):
        ba_by_order(order, ratio, bins=((3, None), (5, 6)))
    with pytest.raises(ValueError, match="aspect_ratio"):
        ba_by_order([3], [1.5])


@pytest.mark.parametrize("rho", [1e-8, 2.5])
def test_regular_polygons_give_the_circumcircle(rho):
    rng = np.random.default_rng(0)
    centres = rng.random((10, 2)) * 10 * rho
    polys = [_regular(c, rho, rng.random()) + centres[c - 3] for c in range(3, 13)]
    v, off = _flat(polys)
    e = vertex_ellipses(v, off)
    np.testing.assert_allclose(e.a, rho, rtol=1e-12)
    np.testing.assert_allclose(e.b, rho, rtol=1e-12)
    np.testing.assert_allclose(e.aspect_ratio, 1.0, rtol=1e-12)
    np.testing.assert_allclose(e.centre, centres, rtol=0, atol=1e-12 * rho)
    assert e.conic.tolist() == [False, False] + [True] * 8


@pytest.mark.parametrize("stretch, theta", [(0.35, 0.2), (0.8, 2.5), (0.6, 0.0)])
def test_affine_regular_polygons_exact(stretch, theta):
    rho = 1.7
    polys = [_regular(c, rho, 0.1 * c) @ np.diag([1.0, stretch]) @ _rot(theta).T + [3.0, -1.0]
             for c in range(3, 13)]
    e = vertex_ellipses(*_flat(polys))
    np.testing.assert_allclose(e.aspect_ratio, stretch, rtol=1e-12)
    np.testing.assert_allclose(e.a, rho, rtol=1e-12)
    np.testing.assert_allclose(_axis_difference(e.orientation, theta), 0.0, atol=1e-12)
    assert np.all((e.orientation >= 0) & (e.orientation < np.pi))
    np.testing.assert_allclose(e.centre, [[3.0, -1.0]] * 10, atol=1e-12)


@pytest.mark.parametrize("beta", [0.25, 0.5, 0.8, 0.95])
def test_equal_sided_polygons_inscribed_in_an_ellipse(beta):
    """ellipse_model's c-gons of sides 2R in an ellipse of aspect beta: the vertex fit returns
    that ellipse for c >= 5 (and for c = 4, a rhombus with its vertices on the axes)."""
    theta = 1.1
    orders = list(range(4, 16))
    models = [inscribed_polygon(c, beta, radius=0.5) for c in orders]
    e = vertex_ellipses(*_flat([m["vertices"] @ _rot(theta).T + [2.0, 5.0] for m in models]))
    np.testing.assert_allclose(e.aspect_ratio, beta, rtol=0, atol=1e-8)
    np.testing.assert_allclose(e.a, [m["a"] for m in models], rtol=1e-8)
    np.testing.assert_allclose(_axis_difference(e.orientation, theta), 0.0, atol=1e-8)
    np.testing.assert_allclose(e.centre, [[2.0, 5.0]] * len(orders), atol=1e-8)
    assert e.conic.tolist() == [False] + [True] * (len(orders) - 1)
    tri = vertex_ellipses(inscribed_polygon(3, beta)["vertices"], [0, 3])  # equilateral: b/a = 1
    assert tri.aspect_ratio[0] == pytest.approx(1.0, abs=1e-9)


def test_min_conic_order_moves_the_conic_fit():
    m = inscribed_polygon(5, 0.4)["vertices"]
    v, off = _flat([m, inscribed_polygon(7, 0.4)["vertices"]])
    assert vertex_ellipses(v, off).conic.tolist() == [True, True]
    e = vertex_ellipses(v, off, min_conic_order=6)
    assert e.conic.tolist() == [False, True]
    c = np.cov(m.T, bias=True)                                    # covariance ellipse by hand
    lam = np.linalg.eigvalsh(c)
    assert e.a[0] == pytest.approx(np.sqrt(2 * lam[1]), rel=1e-12)
    assert e.b[0] == pytest.approx(np.sqrt(2 * lam[0]), rel=1e-12)
    with pytest.raises(ValueError, match="min_conic_order"):
        vertex_ellipses(v, off, min_conic_order=4)


def test_nonconvex_cell_falls_back_to_covariance():
    """A pentagon with a reflex vertex: its five points are not in convex position, so the conic
    through them is a hyperbola and the covariance ellipse is used."""
    v = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 3.0], [2.0, 1.0], [0.0, 3.0]])
    e = vertex_ellipses(v, [0, 5])
    assert not e.conic[0]
    lam = np.linalg.eigvalsh(np.cov(v.T, bias=True))
    assert e.aspect_ratio[0] == pytest.approx(np.sqrt(lam[0] / lam[1]), rel=1e-12)
    np.testing.assert_allclose(e.centre[0], v.mean(0), atol=1e-14)


@pytest.mark.parametrize("lattice, order", [(P.triangular_lattice, 3), (P.square_lattice, 4),
                                            (P.honeycomb_lattice, 6)])
@pytest.mark.parametrize("sx, sy", [(0.7, 1.0), (1.0, 0.55)])
def test_stretched_lattices_of_cells(lattice, order, sx, sy):
    x, box, pairs, r = lattice(6, 6, radius=1.0, shift=(0.3, 0.2))
    s = np.array([sx, sy])
    res = find_cells(x * s, box * s, pairs)
    assert np.all(res.order == order) and res.n_cells > 10
    e = cell_ellipses(x * s, box * s, res.members, res.member_offsets)
    np.testing.assert_allclose(e.aspect_ratio, min(sx, sy) / max(sx, sy), rtol=1e-12)
    np.testing.assert_allclose(_axis_difference(e.orientation, 0.0 if sx > sy else np.pi / 2), 0.0, atol=1e-12)
    assert np.all(e.conic == (order >= 5))
    assert np.all((e.centre >= 0) & (e.centre < box * s))
    np.testing.assert_allclose(e.centre, res.centroid, atol=1e-12)  # symmetric cells: same centre


def test_cell_vertices_equal_unwrap_loop_and_shape_is_periodic():
    x, box, pairs, r = P.loose_packing(700, seed=3)
    res = find_cells(x, box, pairs, r)
    v = cell_vertices(x, box, res.members, res.member_offsets)
    for k in range(res.n_cells):
        np.testing.assert_array_equal(v[res.member_offsets[k]:res.member_offsets[k + 1]],
                                      unwrap_loop(x[res.cell_members(k)], box))
    e = cell_ellipses(x, box, res.members, res.member_offsets)
    shifted = cell_ellipses(wrap(x + [0.5 * box[0], 0.3 * box[1]], box), box, res.members, res.member_offsets)
    np.testing.assert_allclose(shifted.aspect_ratio, e.aspect_ratio, rtol=1e-9)
    np.testing.assert_allclose(shifted.a, e.a, rtol=1e-9)
    d = np.abs(np.mod(shifted.centre - e.centre - [0.5 * box[0], 0.3 * box[1]] + box / 2, box) - box / 2)
    assert d.max() < 1e-9
    assert np.all(e.b <= e.a) and np.all((e.aspect_ratio > 0) & (e.aspect_ratio <= 1))


def test_bad_input():
    with pytest.raises(ValueError, match="collinear"):
        vertex_ellipses([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]], [0, 3])
    with pytest.raises(ValueError, match="member_offsets"):
        vertex_ellipses(np.zeros((4, 2)), [0, 2, 4])
    with pytest.raises(ValueError, match="member_offsets"):
        vertex_ellipses(np.zeros((4, 2)), [0, 3])
    with pytest.raises(ValueError, match="members"):
        cell_vertices(np.zeros((3, 2)), [5.0, 5.0], [0, 1, 3], [0, 3])
