"""Granular cells: lattices, random packings (exact Euler / area / eq. 2 checks), shapes,
pruning, non-disc faces, a networkx cross-check of the face traversal and bad input."""

import numpy as np
import pytest

from taichi_dem.analysis import packings as P
from taichi_dem.analysis.cells import cell_polygons, find_cells, mean_order_of_z, polygon_shape, prune

SHIFT = (0.37, 1.91)   # moves discs across the periodic boundary


@pytest.mark.parametrize("shift", [(0.0, 0.0), SHIFT])
@pytest.mark.parametrize("lattice, args, c, area", [
    (P.triangular_lattice, (8, 6), 3, np.sqrt(3.0)),
    (P.square_lattice, (6, 5), 4, 4.0),
    (P.honeycomb_lattice, (4, 3), 6, 1.5 * np.sqrt(3.0) * 4.0),
])
def test_lattice_cells(lattice, args, c, area, shift):
    x, box, pairs, r = lattice(*args, radius=1.0, shift=shift)
    res = find_cells(x, box, pairs, radius=r)
    assert res.n_cells > 0 and np.all(res.order == c)
    np.testing.assert_allclose(res.area, area * r**2, rtol=1e-12)
    np.testing.assert_allclose(res.aspect_ratio, 1.0, atol=1e-7)   # regular polygons
    assert res.euler == 0 and res.V - res.E + res.F == 0
    assert abs(res.area_residual) < 1e-10 * box.prod()
    assert res.summary()["non_disc_faces"] == 0
    assert np.all((res.centroid >= 0) & (res.centroid < box))
    # consecutive members of a loop touch
    cont = {tuple(p) for p in np.sort(pairs, axis=1)}
    for k in range(0, res.n_cells, 7):
        m = res.cell_members(k)
        for a, b in zip(m, np.roll(m, -1)):
            assert (min(a, b), max(a, b)) in cont


def test_lattice_scaled_radius():
    x, box, pairs, r = P.square_lattice(5, 4, radius=0.003)
    res = find_cells(x, box, pairs, radius=r)
    np.testing.assert_allclose(res.area_over_vg, 4.0 / np.pi, rtol=1e-12)


@pytest.mark.parametrize("gen", [P.jammed_packing, P.loose_packing])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_packing_exact_relations(gen, seed):
    x, box, pairs, r = gen(2500, seed=seed)
    res = find_cells(x, box, pairs, radius=r)
    nd = res.non_disc_faces
    assert nd["wrapping"] == 0 and nd["outer"] == 0
    assert res.V - res.E + res.F == 0 == res.euler
    assert abs(res.area.sum() - box.prod()) <= 1e-10 * box.prod()
    assert res.order.sum() == 2 * res.E
    assert res.c_mean == pytest.approx(2 * res.z / (res.z - 2), rel=1e-13)   # paper eq. 2
    assert len(np.unique(res.order)) >= 5                                   # many cell orders
    assert np.all(res.area > 0)
    assert np.all((res.orientation >= 0) & (res.orientation < np.pi))
    assert np.all((res.aspect_ratio > 0) & (res.aspect_ratio <= 1))
    assert res.member_offsets[-1] == res.members.size == res.order.sum()
    assert res.z_all == pytest.approx(2 * len(pairs) / len(x))


def test_loose_packing_is_loose():
    xj, bj, pj, _ = P.jammed_packing(2500, seed=3)
    xl, bl, pl, _ = P.loose_packing(2500, seed=3)
    rj, rl = find_cells(xj, bj, pj), find_cells(xl, bl, pl)
    assert rl.z < rj.z and rl.c_mean > rj.c_mean and rl.rattler_fraction > rj.rattler_fraction
    assert rl.order.max() >= 20


def test_pairs_order_and_orientation_do_not_matter():
    x, box, pairs, r = P.jammed_packing(900, seed=5)
    a = find_cells(x, box, pairs)
    rng = np.random.default_rng(0)
    p2 = pairs[rng.permutation(len(pairs))]
    flip = rng.random(len(p2)) < 0.5
    p2[flip] = p2[flip][:, ::-1]
    b = find_cells(x, box, p2)
    assert sorted(np.round(a.area, 9)) == sorted(np.round(b.area, 9))
    assert a.F == b.F and a.E == b.E


@pytest.mark.parametrize("beta, theta", [(0.5, 0.0), (0.3, 1.0), (0.8, 2.5), (1.0, 0.4)])
def test_polygon_in_ellipse_uniform_parametric(beta, theta):
    # affine image of a regular 7-gon: the second-moment tensor is exactly diag(a^2, b^2) * k
    t = np.linspace(0, 2 * np.pi, 7, endpoint=False) + 0.3
    a, b = 2.0, 2.0 * beta
    v = np.stack([a * np.cos(t), b * np.sin(t)], 1)
    rot = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
    s = polygon_shape(v @ rot.T + [5.0, -3.0])
    assert s["aspect_ratio"] == pytest.approx(beta, rel=1e-10)
    if beta < 1:
        assert s["orientation"] == pytest.approx(theta % np.pi, abs=1e-10)
    np.testing.assert_allclose(s["centroid"], [5.0, -3.0], atol=1e-12)


def test_polygon_equal_sides_in_ellipse_bias():
    # equal-sided c-gons inscribed in an ellipse (ellipse_model): documented bias of b/a
    from taichi_dem.analysis.ellipse_model import inscribed_polygon
    for c in (6, 8, 12):
        for beta in (0.5, 0.7, 0.9):
            s = polygon_shape(inscribed_polygon(c, beta)["vertices"])
            assert abs(s["aspect_ratio"] - beta) < 0.1 * beta
            assert s["orientation"] == pytest.approx(0.0, abs=1e-8) or \
                s["orientation"] == pytest.approx(np.pi, abs=1e-8)


@pytest.mark.parametrize("scale, theta", [((1.0, 0.6), 0.0), ((0.7, 1.0), np.pi / 2)])
def test_stretched_lattice_aspect_and_orientation(scale, theta):
    x, box, pairs, _ = P.triangular_lattice(8, 6)
    res = find_cells(x * scale, box * np.array(scale), pairs)
    beta = min(scale) / max(scale)
    np.testing.assert_allclose(res.aspect_ratio, beta, rtol=1e-9)
    d = np.abs(res.orientation - theta)
    assert np.all(np.minimum(d, np.pi - d) < 1e-7)


def _cell_signature(res):
    return sorted(zip(res.order.tolist(), np.round(res.area, 9).tolist(),
                      np.round(res.centroid, 9).ravel().tolist()[::2]))


def test_dangling_chains_and_rattlers_do_not_change_cells():
    x, box, pairs, r = P.honeycomb_lattice(4, 3)
    base = find_cells(x, box, pairs, radius=r)
    n = len(x)
    # hexagon centres: centroid of cells; put a dangling disc, a rattler and a 2-chain inside
    c = base.centroid[:3]
    v0 = base.cell_members(0)[0]
    v2 = base.cell_members(2)[0]
    mid = 0.5 * (c[2] + x[v2])
    extra = np.vstack([c[0], c[1], c[2], mid])
    x2 = np.vstack([x, extra])
    p2 = np.vstack([pairs, [[v0, n]], [[v2, n + 3]], [[n + 3, n + 2]]])
    res = find_cells(x2, box, p2, radius=r)
    assert _cell_signature(res) == _cell_signature(base)
    assert res.rattler_fraction == pytest.approx(4 / len(x2))
    assert res.V == base.V and res.E == base.E and res.non_disc_faces == base.non_disc_faces


def _lattice_with_void(hole=5.0):
    x, box, pairs, r = P.triangular_lattice(20, 20)
    ctr = box / 2
    keep = np.hypot(*(x - ctr).T) > hole * r
    idx = np.cumsum(keep) - 1
    pk = pairs[keep[pairs[:, 0]] & keep[pairs[:, 1]]]
    return x[keep], box, idx[pk], r, ctr


def test_floating_cluster_in_void_detected():
    x, box, pairs, r, ctr = _lattice_with_void()
    base = find_cells(x, box, pairs, radius=r)
    n = len(x)
    tri = ctr + np.array([[0, 0], [2.0, 0], [1.0, np.sqrt(3)]])
    x2 = np.vstack([x, tri])
    p2 = np.vstack([pairs, [[n, n + 1], [n + 1, n + 2], [n, n + 2]]])
    res = find_cells(x2, box, p2, radius=r)
    nd = res.non_disc_faces
    assert nd["floating_components"] == 1 and nd["floating_discs"] == 3
    assert nd["floating_faces"] == 2 and nd["enclosing"] == 1
    assert res.summary()["non_disc_faces"] == 2
    assert res.encloses_floating.sum() == 1
    assert res.area[res.encloses_floating][0] == pytest.approx(base.area.max())
    assert _cell_signature(res) == _cell_signature(base)
    assert res.euler == 0 and abs(res.area_residual) < 1e-9
    assert not res.main_component[n:].any()


def test_non_percolating_strip_detected():
    # four rows of a triangular lattice in a tall box: percolates in x only
    x, box, _, r = P.triangular_lattice(10, 4)
    box2 = np.array([box[0], 40.0])
    pairs = P.contact_pairs(x, box2, r, 1e-6)
    res = find_cells(x, box2, pairs, radius=r)
    assert res.non_disc_faces["wrapping"] == 2
    assert res.euler != 0 and res.area_residual < -1.0
    assert np.all(res.order == 3)     # the triangles are still cells


def test_contractible_patch_outer_face_and_networkx():
    import networkx as nx  # test extra; heavy, so imported here

    x, box, pairs, r = P.loose_packing(400, seed=7)
    big = box * 3.0                    # a patch far from the boundaries: plane graph
    # keep contacts that do not cross the original boundary
    d = x[pairs[:, 1]] - x[pairs[:, 0]]
    inner = np.all(np.abs(d) < 3.0, axis=1)
    res = find_cells(x, big, pairs[inner], radius=r)
    assert res.non_disc_faces["outer"] == 1 and res.non_disc_faces["wrapping"] == 0
    assert res.euler == 2              # plane graph: V - E + F = 2 with the outer face
    # same rotation system through networkx: identical face sizes
    g = nx.PlanarEmbedding()
    main = np.flatnonzero(res.main_component)
    pk = pairs[inner][prune(pairs[inner], len(x))]
    pk = pk[res.main_component[pk[:, 0]]]
    for v in main:
        nb = np.concatenate([pk[pk[:, 0] == v, 1], pk[pk[:, 1] == v, 0]])
        ang = np.arctan2(*(x[nb] - x[v])[:, ::-1].T)
        prev = None
        for w in nb[np.argsort(ang)]:      # counter-clockwise
            if prev is None:
                g.add_half_edge(int(v), int(w))
            else:
                g.add_half_edge(int(v), int(w), ccw=int(prev))
            prev = w
    g.check_structure()                # our rotation system is a valid planar embedding
    seen, sizes = set(), []
    for u, v in g.edges():
        if (u, v) not in seen:
            f = g.traverse_face(u, v, mark_half_edges=seen)
            sizes.append(len(f))
    assert len(sizes) == res.F
    ours = sorted(res.order.tolist() + [2 * res.E - res.order.sum()])
    assert sorted(sizes) == ours
    ok, emb = nx.check_planarity(nx.Graph([tuple(p) for p in pk]))
    assert ok


def test_empty_contacts_give_empty_result():
    x, box, _, r = P.square_lattice(4, 4)
    for pairs in (np.zeros((0, 2), int), []):
        res = find_cells(x, box, pairs, radius=r)
        assert res.n_cells == 0 and res.V == res.E == res.F == 0
        assert res.order.shape == (0,) and res.member_offsets.tolist() == [0]
        assert np.isnan(res.c_mean) and res.rattler_fraction == 1.0
        s = res.summary()
        assert s["n_cells"] == 0 and s["area_residual"] == -box.prod()


@pytest.mark.parametrize("mutate, match", [
    (lambda x, b, p: (x, b, np.vstack([p, [[0, len(x)]]])), r"pairs: row \d+ is \[0, 16\]; indices must lie in \[0, 15\]"),
    (lambda x, b, p: (x, b, np.vstack([p, [[-1, 3]]])), r"pairs: row .* indices must lie"),
    (lambda x, b, p: (x, b, np.vstack([p, [[3, 3]]])), r"pairs: row \d+ is \[3, 3\], a self pair"),
    (lambda x, b, p: (x, b, np.vstack([p, p[:1, ::-1]])), r"pairs: rows 0 .* same contact"),
    (lambda x, b, p: (x, b, np.vstack([p, p[:1]])), r"pairs: rows 0 .* same contact"),
    (lambda x, b, p: (x, b, p.astype(float)), r"pairs: dtype float64"),
    (lambda x, b, p: (x, b, p[:, :1]), r"pairs: shape \(\d+, 1\)"),
    (lambda x, b, p: (np.where(np.arange(len(x))[:, None] == 2, np.nan, x), b, p), r"position: row 2 .*finite"),
    (lambda x, b, p: (x + [0.0, 100.0], b, p), r"position: row 0 .* outside the box"),
    (lambda x, b, p: (x - 1.5, b, p), r"position: row 0 .* outside the box"),
    (lambda x, b, p: (x.ravel(), b, p), r"position: shape \(32,\)"),
    (lambda x, b, p: (x, [8.0, 8.0, 1.0], p), r"box: shape \(3,\)"),
    (lambda x, b, p: (x, [8.0, -1.0], p), r"box: \[8.0, -1.0\]"),
])
def test_bad_input(mutate, match):
    x, box, pairs, r = P.square_lattice(4, 4)
    with pytest.raises(ValueError, match=match):
        find_cells(*mutate(x, box, pairs), radius=r)


def test_bad_radius_and_tiny_box():
    x, box, pairs, r = P.square_lattice(4, 4)
    with pytest.raises(ValueError, match=r"radius: -1.0"):
        find_cells(x, box, pairs, radius=-1.0)
    x2, box2, pairs2, _ = P.square_lattice(2, 2)   # branches of half the box: ambiguous image
    with pytest.raises(ValueError, match=r"box: .* too small"):
        find_cells(x2, box2, pairs2)
    with pytest.raises(ValueError, match="radius: None"):
        _ = find_cells(x, box, pairs).area_over_vg


def test_polygon_shape_semi_axes_recover_an_ellipse():
    t = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    a, b, ang = 3.0, 1.2, 0.4
    x = np.stack([a * np.cos(t), b * np.sin(t)], 1)
    rot = np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
    poly = x @ rot.T + [5.0, -2.0]
    s = polygon_shape(poly)
    a2, b2 = s["semi_axes"]
    np.testing.assert_allclose(s["centroid"], [5.0, -2.0], atol=1e-9)
    np.testing.assert_allclose([a2, b2], [a, b], rtol=1e-3)
    assert abs(np.sin(s["orientation"] - ang)) < 1e-3
    # clockwise orientation gives the same ellipse
    np.testing.assert_allclose(polygon_shape(poly[::-1])["semi_axes"], [a2, b2])
    # a square: b/a = 1, second moment of a square of side s is s^4/12 = A a^2/4 -> a = s/sqrt3
    sq = np.array([[0, 0], [2, 0], [2, 2], [0, 2]], float)
    np.testing.assert_allclose(polygon_shape(sq)["semi_axes"], [2 / np.sqrt(3)] * 2)


def test_cell_polygons_unwrap_across_the_boundary():
    box = np.array([10.0, 10.0])
    pos = np.array([[9.5, 5.0], [0.5, 5.0], [0.0, 6.5]])
    (poly,) = cell_polygons(np.array([0, 1, 2]), np.array([0, 3]), pos, box)
    np.testing.assert_allclose(poly, [[9.5, 5.0], [10.5, 5.0], [10.0, 6.5]])


def test_mean_order_of_z_is_euler_on_the_torus():
    # lattices: triangular z = 6 -> c = 3, square z = 4 -> c = 4, honeycomb z = 3 -> c = 6
    for gen, args in ((P.triangular_lattice, (6, 4)), (P.square_lattice, (5, 4)),
                      (P.honeycomb_lattice, (3, 2))):
        res = find_cells(*gen(*args)[:3])
        assert float(mean_order_of_z(res.z)) == pytest.approx(res.c_mean, rel=1e-12)
    assert np.isnan(mean_order_of_z(2.0)) and np.isnan(mean_order_of_z(1.5))
