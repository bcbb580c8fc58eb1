"""Elliptical-polygon model (paper Fig. 9)."""

import numpy as np
import pytest

from taichi_dem.analysis.ellipse_model import (cell_volume_ratio, inscribed_polygon, model_curves,
                                      regular_polygon_ratio)


@pytest.mark.parametrize("c, expected", [(3, 0.551), (4, 1.273), (6, 3.308)])
def test_regular_polygon_values(c, expected):
    assert cell_volume_ratio(c, 1.0) == pytest.approx(expected, abs=5e-4)
    assert cell_volume_ratio(c, 1.0) == pytest.approx(c / np.tan(np.pi / c) / np.pi, rel=1e-12)


@pytest.mark.parametrize("c", [5, 7, 10, 16])
def test_beta_one_is_regular(c):
    assert cell_volume_ratio(c, 1.0) == pytest.approx(float(regular_polygon_ratio(c)), rel=1e-12)


@pytest.mark.parametrize("beta", [0.2, 0.45, 0.7, 0.95])
def test_square_rhombus_closed_form(beta):
    assert cell_volume_ratio(4, beta) == pytest.approx(8 * beta / (np.pi * (1 + beta**2)), rel=1e-10)
    v = inscribed_polygon(4, beta)["vertices"]
    np.testing.assert_allclose(v[:, 0] * v[:, 1], 0.0, atol=1e-9)   # vertices on the axes


@pytest.mark.parametrize("c, beta", [(5, 0.6), (8, 0.4), (12, 0.8)])
def test_polygon_geometry(c, beta):
    p = inscribed_polygon(c, beta, radius=0.5)
    v = p["vertices"]
    sides = np.hypot(*(np.roll(v, -1, 0) - v).T)
    np.testing.assert_allclose(sides, 1.0, rtol=1e-9)               # all sides 2R
    np.testing.assert_allclose((v[:, 0] / p["a"]) ** 2 + (v[:, 1] / p["b"]) ** 2, 1.0, rtol=1e-12)
    assert v[0, 1] == 0 and v[0, 0] == pytest.approx(p["a"])          # vertex 0 on the major axis
    assert p["delta"].sum() == pytest.approx(2 * np.pi)
    x, y = v.T
    shoelace = 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)
    assert p["area"] == pytest.approx(shoelace, rel=1e-12)


@pytest.mark.parametrize("c, beta, side", [(5, 0.6, 1.8), (8, 0.4, 1.5), (4, 1.0, 1.9)])
def test_polygon_with_a_shorter_side(c, beta, side):
    """Sides of side R (the mean bond 2R - overlap): every chord that long, same ellipse shape,
    the area scales with side^2."""
    p = inscribed_polygon(c, beta, radius=0.5, side=side)
    v = p["vertices"]
    np.testing.assert_allclose(np.hypot(*(np.roll(v, -1, 0) - v).T), side * 0.5, rtol=1e-9)
    np.testing.assert_allclose((v[:, 0] / p["a"]) ** 2 + (v[:, 1] / p["b"]) ** 2, 1.0, rtol=1e-12)
    assert p["b"] / p["a"] == pytest.approx(beta, rel=1e-12)
    x, y = v.T
    assert p["area"] == pytest.approx(0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y), rel=1e-12)
    full = cell_volume_ratio(c, beta)
    assert cell_volume_ratio(c, beta, side=side) == pytest.approx(full * (side / 2) ** 2, rel=1e-12)
    m = model_curves([c, 7], [beta], side=side)
    assert m["side"] == side
    np.testing.assert_allclose(m["v_over_vg"], model_curves([c, 7], [beta])["v_over_vg"] * (side / 2) ** 2,
                               rtol=1e-12)
    if beta == 1.0:
        assert regular_polygon_ratio(c, side) == pytest.approx(cell_volume_ratio(c, 1.0, side), rel=1e-9)
    with pytest.raises(ValueError, match="side: 0"):
        cell_volume_ratio(c, beta, side=0)


def test_volume_decreases_with_elongation_and_curves():
    m = model_curves([5, 8], [1.0, 0.7, 0.4])["v_over_vg"]
    assert m.shape == (3, 2) and np.all(np.diff(m, axis=0) < 0)


def test_bad_arguments():
    with pytest.raises(ValueError, match="beta: 1.5"):
        cell_volume_ratio(5, 1.5)
    with pytest.raises(ValueError, match="c: 2"):
        cell_volume_ratio(2, 0.5)
