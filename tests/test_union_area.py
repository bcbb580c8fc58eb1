"""Union area of equal discs in a periodic box against closed forms, shapely and Monte Carlo."""

import numpy as np
import pytest
from scipy.spatial import cKDTree
from shapely.geometry import Point
from shapely.geometry import box as rectangle
from shapely.ops import unary_union

from taichi_dem.geometry import wrap
from taichi_dem.analysis import packings as P
from taichi_dem.analysis.union_area import overlapping_pairs, union_area, void_ratio_union

BOX = np.array([20.0, 20.0])


def _segment(h, r):
    """Area of the circular segment of a disc of radius r beyond a chord at distance h."""
    return r * r * np.arccos(h / r) - h * np.sqrt(r * r - h * h)


def _shapely_bracket(x, box, r, quad_segs=1024):
    """Rigorous bracket (lower, upper) of the periodic union area from shapely polygons: the union
    of inscribed n-gons (vertices on the circles) is inside the union of discs, the union of
    circumscribed n-gons (inradius r) contains it; all 9 periodic images, clipped to the box."""
    shifts = [np.array([i, j]) * box for i in (-1, 0, 1) for j in (-1, 0, 1)]
    cell = rectangle(0.0, 0.0, box[0], box[1])
    n = 4 * quad_segs

    def area(radius):
        discs = [Point(*(p + s)).buffer(radius, quad_segs=quad_segs) for p in x for s in shifts]
        return unary_union(discs).intersection(cell).area
    return area(r), area(r / np.cos(np.pi / n))


def test_one_disc_and_no_overlap_is_n_pi_r2():
    assert union_area([[3.0, 4.0]], BOX, 1.5) == pytest.approx(np.pi * 1.5**2, rel=1e-15)
    x, box, _, r = P.square_lattice(6, 5, radius=1.0)          # touching at exactly 2R
    assert union_area(x, box, r) == pytest.approx(x.shape[0] * np.pi, rel=1e-14)
    assert union_area(x, box, 0.9) == pytest.approx(x.shape[0] * np.pi * 0.81, rel=1e-14)


@pytest.mark.parametrize("d", [1e-9, 0.3, 1.0, 1.7, 1.999999])
def test_two_discs_lens(d):
    r = 1.0
    lens = 2 * r * r * np.arccos(d / (2 * r)) - 0.5 * d * np.sqrt(4 * r * r - d * d)
    a = union_area([[5.0, 5.0], [5.0 + d * 0.6, 5.0 + d * 0.8]], BOX, r)
    assert a == pytest.approx(2 * np.pi * r * r - lens, rel=1e-13, abs=1e-13)


def test_identical_discs_counted_once():
    x = [[5.0, 5.0], [5.0, 5.0], [6.0, 5.0], [5.0, 5.0]]
    assert union_area(x, BOX, 1.0) == pytest.approx(union_area([[5.0, 5.0], [6.0, 5.0]], BOX, 1.0), rel=1e-15)


def test_three_discs_with_triple_region():
    r = 1.0
    x = np.array([[5.0, 5.0], [6.2, 5.1], [5.5, 6.0]])
    triple = Point(*x[0]).buffer(r, 256).intersection(Point(*x[1]).buffer(r, 256)).intersection(
        Point(*x[2]).buffer(r, 256)).area
    assert triple > 0.4                                        # a real common triple region
    a = union_area(x, BOX, r)
    lo, hi = _shapely_bracket(x, BOX, r, quad_segs=4096)
    assert lo <= a <= hi and hi - lo < 1e-6
    # pairwise inclusion-exclusion would be wrong by exactly the triple region
    pair = 3 * np.pi * r * r - sum(
        2 * r * r * np.arccos(d / 2) - 0.5 * d * np.sqrt(4 - d * d)
        for d in (np.linalg.norm(x[i] - x[j]) for i, j in ((0, 1), (0, 2), (1, 2))))
    assert a - pair == pytest.approx(triple, abs=2e-4)


def test_pair_across_the_box_edge_equals_pair_inside():
    inside = union_area([[10.3, 5.0], [9.5, 5.6]], BOX, 1.0)
    across = union_area([[0.3, 5.0], [19.5, 5.6]], BOX, 1.0)
    corner = union_area([[0.3, 0.2], [19.5, 19.6]], BOX, 1.0)
    assert across == pytest.approx(inside, rel=1e-14) and corner == pytest.approx(inside, rel=1e-14)
    assert inside < 2 * np.pi


@pytest.mark.parametrize("r", [1.0, 1.04, 1.1, 1.15])
def test_percolating_triangular_lattice_exact(r):
    """Every disc overlaps its 6 neighbours (spacing 2): each Voronoi hexagon holds the disc less
    six segments while r < 2/sqrt(3); the union wraps around the box in both directions."""
    x, box, _, _ = P.triangular_lattice(10, 10, radius=1.0, shift=(0.37, 0.11))
    exact = x.shape[0] * (np.pi * r * r - (6 * _segment(1.0, r) if r > 1 else 0.0))
    assert union_area(x, box, r) == pytest.approx(exact, rel=1e-14)


def test_fully_covered_box_is_box_area():
    x, box, _, _ = P.triangular_lattice(8, 8, radius=1.0)
    assert union_area(x, box, 1.2) == pytest.approx(box[0] * box[1], rel=1e-14)   # 1.2 > 2/sqrt(3)
    assert void_ratio_union(x, box, 1.2) == pytest.approx(0.0, abs=1e-13)


def _random_overlapping(n, box, seed):
    return np.random.default_rng(seed).random((n, 2)) * box


def test_dense_random_packing_against_shapely_and_monte_carlo():
    box, r = np.array([16.0, 12.0]), 1.0
    x = _random_overlapping(70, box, 3)                        # packing fraction 1.15: many triples
    p = overlapping_pairs(x, box, r)
    assert p.shape[0] > 100
    a = union_area(x, box, r, p)
    assert a == union_area(x, box, r)                          # own pair search = given pairs
    lo, hi = _shapely_bracket(x, box, r, quad_segs=512)
    assert lo <= a <= hi and (hi - lo) / a < 1e-4
    # Monte Carlo: fraction of uniform points within r of a centre, sigma = A sqrt(q(1-q)/m)
    m = 400_000
    pts = np.random.default_rng(4).random((m, 2)) * box
    dist, _ = cKDTree(x, boxsize=box).query(pts, k=1)
    q = np.mean(dist <= r)
    est, sigma = q * box.prod(), box.prod() * np.sqrt(q * (1 - q) / m)
    assert abs(a - est) < 4.5 * sigma
    assert a < x.shape[0] * np.pi * r * r


def test_translation_invariance_and_upper_bound():
    x, box, _, _ = P.jammed_packing(400, seed=1, radius=1.0)
    r = 1.08                                                   # enlarged: overlapping, percolating
    a = union_area(x, box, r)
    for shift in ([0.5, 0.0], [3.3, -7.1], [box[0] / 2, box[1] / 3]):
        assert union_area(wrap(x + shift, box), box, r) == pytest.approx(a, rel=1e-12)
    assert a < x.shape[0] * np.pi * r * r
    e_union = void_ratio_union(x, box, r)
    e_naive = (box.prod() - x.shape[0] * np.pi * r * r) / (x.shape[0] * np.pi * r * r)
    assert e_union == pytest.approx((box.prod() - a) / a, rel=1e-14) and e_union > e_naive


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="box"):
        union_area([[1.0, 1.0]], [3.0, 20.0], 1.0)              # box < 4R
    with pytest.raises(ValueError, match="radius"):
        union_area([[1.0, 1.0]], BOX, -1.0)
    with pytest.raises(ValueError, match="radius"):
        union_area([[1.0, 1.0]], BOX, None)
    with pytest.raises(ValueError, match="position"):
        union_area([[1.0, 25.0]], BOX, 1.0)
    with pytest.raises(ValueError, match="pairs"):
        union_area([[1.0, 1.0], [2.0, 1.0]], BOX, 1.0, pairs=[[0, 2]])
    with pytest.raises(ValueError, match="pairs"):
        union_area([[1.0, 1.0], [2.0, 1.0]], BOX, 1.0, pairs=[[0, 1], [1, 0]])
