"""Distributions and the power-law / exponential fits."""

import numpy as np
import pytest

from taichi_dem.analysis import packings as P
from taichi_dem.analysis import stats as S
from taichi_dem.analysis.cells import find_cells


def _powerlaw(n, alpha, xmin, seed):
    u = np.random.default_rng(seed).random(n)
    return xmin * (1 - u) ** (-1 / (alpha - 1))


@pytest.mark.parametrize("alpha, seed", [(2.0, 0), (2.5, 1), (1.8, 2)])
def test_powerlaw_exponent_recovered(alpha, seed):
    x = _powerlaw(3000, alpha, 1.0, seed)
    f = S.fit_tail(x)
    assert abs(f["alpha"] - alpha) < 4 * f["alpha_err"] + 0.03
    assert f["xmin"] < 3.0
    assert f["preferred"] == "power_law" and f["llr"] > 0 and f["p_value"] < 0.1


def test_powerlaw_xmin_found_above_a_body():
    rng = np.random.default_rng(3)
    body = rng.uniform(0.1, 2.0, 1500)
    x = np.concatenate([body, _powerlaw(3000, 2.0, 2.0, 4)])
    f = S.powerlaw_fit(x)
    assert 1.5 < f["xmin"] < 3.5 and abs(f["alpha"] - 2.0) < 0.15


@pytest.mark.parametrize("seed", [0, 1])
def test_exponential_preferred_for_exponential_data(seed):
    x = 1.0 + np.random.default_rng(seed).exponential(2.0, 3000)
    f = S.fit_tail(x)
    assert f["preferred"] == "exponential" and f["llr"] < 0
    e = S.exponential_fit(x, 1.0)
    assert e["lam"] == pytest.approx(0.5, rel=0.08)


def test_fit_few_samples_is_nan_not_crash():
    f = S.fit_tail([1.0, 2.0, 3.0])
    assert np.isnan(f["alpha"]) and f["preferred"] == "undecided"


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
    st = S.cell_statistics(res)
    assert all(isinstance(v, (float, str)) for v in st.values())
    assert np.isfinite(st["fit_alpha"]) and st["fit_preferred"] in ("power_law", "exponential", "undecided")
    assert st["fit_xmin"] == S.TAIL_XMIN  # the tail beyond triangles and squares (see stats.py)


def test_fit_tail_distinguishes_power_law_from_exponential_above_a_given_xmin():
    rng = np.random.default_rng(0)
    pw = 0.6 * (1 - rng.random(5000)) ** (-1 / 1.0)        # alpha = 2
    fp = S.fit_tail(pw, xmin=0.6)
    assert abs(fp["alpha"] - 2.0) < 0.1 and fp["preferred"] == "power_law"
    ex = 0.6 + rng.exponential(2.0, 5000)
    fe = S.fit_tail(ex, xmin=0.6)
    assert abs(fe["lam"] - 0.5) < 0.05 and fe["preferred"] == "exponential"
    assert S.fit_tail(np.array([1.0]), xmin=0.6)["preferred"] == "undecided"
