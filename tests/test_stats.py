"""Distributions and the per-snapshot cell statistics (both shape estimators by order class,
the CSN tail fits of analysis.tailfit on v_c/v_g and on the bond-normalised volumes)."""

import math

import numpy as np
import pytest

from taichi_dem.analysis import packings as P
from taichi_dem.analysis import stats as S
from taichi_dem.analysis.cells import find_cells
from taichi_dem.analysis.shape import cell_ellipses
from taichi_dem.analysis.tailfit import tail_fit
from taichi_dem.geometry import minimum_image


def test_distributions_normalised():
    x, box, pairs, r = P.loose_packing(1500, seed=2)
    res = find_cells(x, box, pairs, radius=r)
    pc = S.order_distribution(res.order)
    assert pc["P"].sum() == pytest.approx(1.0) and pc["c"].min() == 3
    pv = S.volume_distribution(res.area_over_vg)
    assert np.sum(pv["density"] * np.diff(pv["edges"])) == pytest.approx(1.0)
    assert np.allclose(np.diff(np.log10(pv["edges"])), 1 / 8)
    pa = S.aspect_distribution(res.aspect_ratio)
    assert np.sum(pa["density"] * np.diff(pa["edges"])) == pytest.approx(1.0)
    assert S.mean_aspect_ratio(res.aspect_ratio) == pytest.approx(res.aspect_ratio.mean())
    sc = S.order_volume_scatter(res.order, res.area_over_vg)
    assert sc["c"].shape == sc["v_over_vg"].shape == (res.n_cells,)


def test_ba_table_hand_example():
    order = [3, 3, 4, 5, 6, 7, 9, 8, 10, 15]
    a = [0.9, 0.7, 0.5, 0.4, 0.6, 0.2, 0.4, 0.9, 0.3, 0.5]
    b = [1.0, 0.8, 0.6, 0.2, 0.6, 0.3, 0.3, 0.6, 0.1, 0.3]
    t = S.ba_table(order, {"area_tensor": a, "vertex_ellipse": b})
    assert list(t) == ["3", "4", "5", "6", "7-9", ">=10"]
    assert [t[k]["count"] for k in t] == [2, 1, 1, 1, 3, 2]
    assert (t["7-9"]["lo"], t["7-9"]["hi"], t[">=10"]["hi"]) == (7, 9, -1)
    np.testing.assert_allclose([t[k]["area_tensor"] for k in t], [0.8, 0.5, 0.4, 0.6, 0.5, 0.4], rtol=1e-15)
    np.testing.assert_allclose([t[k]["vertex_ellipse"] for k in t], [0.9, 0.6, 0.2, 0.6, 0.4, 0.2], rtol=1e-15)
    assert t["3"]["vertex_ellipse_sem"] == pytest.approx(np.std([1.0, 0.8], ddof=1) / np.sqrt(2))
    assert math.isnan(t["4"]["area_tensor_sem"])


@pytest.mark.parametrize("lattice, order", [(P.square_lattice, 4), (P.honeycomb_lattice, 6)])
def test_cell_statistics_of_a_stretched_lattice(lattice, order):
    """Every cell an affine image of a regular c-gon: both estimators give the stretch ratio, in
    the order class of c only; the bond length is the lattice spacing of the stretched bonds."""
    x, box, pairs, r = lattice(6, 6, radius=1.0, shift=(0.3, 0.2))
    s = np.array([1.0, 0.6])
    res = find_cells(x * s, box * s, pairs, radius=r)
    ell = cell_ellipses(x * s, box * s, res.members, res.member_offsets)
    branch = minimum_image(x[pairs[:, 1]] * s - x[pairs[:, 0]] * s, box * s)
    st = S.cell_statistics(res, ell.aspect_ratio, branch, n_boot=0)
    for key in ("aspect_ratio_mean", "ellipse_aspect_ratio_mean"):
        assert st[key] == pytest.approx(0.6, rel=1e-12)
        if order >= 5:
            assert st[key + "_c5"] == pytest.approx(0.6, rel=1e-12)
        else:
            assert math.isnan(st[key + "_c5"])
    row = st["ba_by_order"][str(order)]
    assert row["count"] == res.n_cells
    assert row["area_tensor"] == pytest.approx(0.6, rel=1e-12) and row["vertex_ellipse"] == pytest.approx(0.6, rel=1e-12)
    assert all(v["count"] == 0 for k, v in st["ba_by_order"].items() if k != str(order))
    assert st["bond_length_mean"] == pytest.approx(np.mean(np.hypot(*branch.T)), rel=1e-15)
    if res.n_cells < 50:  # the fits need a tail of 50 cells
        assert st["tail"]["preferred"] == st["tail_bond"]["preferred"] == "insufficient_data"


def test_cell_statistics_tail_fits_are_tailfit_on_the_two_normalisations():
    x, box, pairs, r = P.loose_packing(3000, seed=4)
    res = find_cells(x, box, pairs, radius=r)
    ell = cell_ellipses(x, box, res.members, res.member_offsets)
    branch = minimum_image(x[pairs[:, 1]] - x[pairs[:, 0]], box)
    st = S.cell_statistics(res, ell.aspect_ratio, branch, n_boot=20, seed=3)
    keep = ~res.encloses_floating
    assert st["tail"] == tail_fit(res.area_over_vg[keep], n_boot=20, seed=3).as_dict()
    l = np.mean(np.hypot(*branch.T))
    bond = tail_fit(res.area[keep] / (np.pi * (l / 2) ** 2), n_boot=20, seed=3).as_dict()
    assert set(st["tail_bond"]) == set(bond)
    for k, v in bond.items():  # the refit of the bond-normalised volumes, to rounding
        assert st["tail_bond"][k] == (v if isinstance(v, (str, int)) else pytest.approx(v, rel=1e-7)), k
    assert np.isfinite(st["tail"]["alpha"]) and st["tail"]["n_boot"] == 20
    # a scale change of x leaves alpha, the KS distance and the tests unchanged, x_min scales
    assert st["tail_bond"]["alpha"] == pytest.approx(st["tail"]["alpha"], rel=1e-9)
    assert st["tail_bond"]["xmin"] == pytest.approx(st["tail"]["xmin"] * (2 * r / l) ** 2, rel=1e-12)
    big = keep & (res.order >= 5)
    assert st["aspect_ratio_mean_c5"] == pytest.approx(res.aspect_ratio[big].mean())
    assert st["ellipse_aspect_ratio_mean_c5"] == pytest.approx(ell.aspect_ratio[big].mean())
    assert sum(v["count"] for v in st["ba_by_order"].values()) == keep.sum()
