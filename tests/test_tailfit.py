"""Clauset-Shalizi-Newman tail fits against the `powerlaw` package, scipy.stats, mpmath and
synthetic samples of known law."""

import math
import warnings

import mpmath
import numpy as np
import powerlaw
import pytest
from scipy import stats

from taichi_dem.analysis import tailfit as T


def _powerlaw(n, alpha, xmin, rng):
    return xmin * (1.0 - rng.random(n)) ** (-1.0 / (alpha - 1.0))


def _samples():
    rng = np.random.default_rng(7)
    return {"pure": _powerlaw(2000, 2.5, 1.0, rng),
            "body": np.concatenate([rng.uniform(0.5, 2.0, 600), _powerlaw(1500, 2.2, 2.0, rng)])}


@pytest.mark.parametrize("name", ["pure", "body"])
def test_matches_powerlaw_package(name):
    """Against `powerlaw` (Alstott et al.): at its x_min the same alpha, KS distance and
    likelihood ratios; its own search lands on a nearby x_min. `powerlaw` takes the KS distance
    on one side of each ECDF step, we take the sup over both sides (>= theirs by <= 1/n_tail),
    which can move the minimum by a few ranks."""
    x = _samples()[name]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref = powerlaw.Fit(x, verbose=False)
        lr = {alt: ref.distribution_compare("power_law", alt) for alt in T.ALTERNATIVES}
    f = T.tail_fit(x, xmin=ref.xmin, n_boot=0)
    assert f.alpha == pytest.approx(ref.alpha, rel=1e-12)
    assert f.n_tail == int(ref.n_tail)
    assert ref.D - 1e-12 <= f.ks <= ref.D + 1.0 / f.n_tail + 1e-12
    for alt, (r, p) in lr.items():
        mine = getattr(f, f"lr_{alt}")
        assert mine <= r + 1e-6, alt                           # our alternative fits at least as well
        if alt == "lognormal" and r > 0:
            # the power law is the sigma -> inf limit of the truncated lognormal, so the supremum
            # of its likelihood is never below the power law's: R <= 0, here the limit itself
            assert mine == pytest.approx(0.0, abs=1e-6) and f.p_lognormal > 0.9
            continue
        assert mine == pytest.approx(r, rel=1e-5, abs=1e-5), alt
        assert getattr(f, f"p_{alt}") == pytest.approx(p, rel=1e-4, abs=1e-6), alt
    s = T.fit_power_law(x, max_candidates=10**6)                # full CSN search
    assert s.xmin == pytest.approx(ref.xmin, rel=0.03) and abs(s.alpha - ref.alpha) < 0.5 * s.alpha_err


def test_thinned_search_close_to_full_search():
    """200 of ~2000 candidates, evenly spaced in rank: the KS minimum of the subset may sit in
    another dip of the jagged KS(x_min) curve, alpha stays within its error."""
    x = _samples()["body"]
    full = T.fit_power_law(x, max_candidates=10**6)
    thin = T.fit_power_law(x)
    assert abs(thin.alpha - full.alpha) < thin.alpha_err and full.ks <= thin.ks < 1.25 * full.ks
    v = np.sort(x)
    d = T.fit_power_law(v[v >= thin.xmin], xmin=thin.xmin)      # fixed x_min: same tail, same fit
    assert (d.alpha, d.ks, d.n_tail) == (thin.alpha, thin.ks, thin.n_tail)


@pytest.mark.parametrize("alpha, seed", [(2.2, 0), (2.8, 1)])
def test_true_power_law_is_preferred_and_plausible(alpha, seed):
    x = _powerlaw(3000, alpha, 1.0, np.random.default_rng(seed))
    f = T.tail_fit(x, n_boot=100, seed=seed)
    assert abs(f.alpha - alpha) < 3 * f.alpha_err
    assert f.alpha_err == pytest.approx((f.alpha - 1) / math.sqrt(f.n_tail))
    assert f.p_gof > 0.1 and f.preferred == "power_law"
    assert f.verdict_exponential == "power_law" and f.lr_exponential > 0
    assert f.verdict_truncated_power_law == "undecided" and f.lam_truncated_power_law >= 0


def test_power_law_above_a_body_finds_xmin():
    rng = np.random.default_rng(3)
    x = np.concatenate([rng.uniform(0.2, 1.0, 1000), _powerlaw(3000, 2.5, 2.0, rng)])
    f = T.tail_fit(x, n_boot=60, seed=1)
    assert 1.0 < f.xmin < 2.6 and abs(f.alpha - 2.5) < 3 * f.alpha_err
    assert f.p_gof > 0.1 and f.preferred == "power_law"


# The free x_min search retreats into the far tail of an exponential or lognormal sample (a few
# hundred points over a short range look like a steep power law), so the model comparison of a
# given range is made with x_min fixed at the sample's lower bound.
def test_exponential_sample():
    x = 1.0 + np.random.default_rng(5).exponential(2.0, 3000)
    f = T.tail_fit(x, xmin=1.0, n_boot=100, seed=2)
    assert f.preferred == "exponential" and f.verdict_exponential == "exponential"
    assert f.p_gof == 0.0 and f.lr_exponential < 0
    assert f.lam_exponential == pytest.approx(0.5, rel=0.05)


def test_lognormal_sample():
    x = np.random.default_rng(6).lognormal(1.0, 0.8, 5000)
    f = T.tail_fit(x, xmin=2.0, n_boot=40, seed=3)
    assert f.preferred == "lognormal" and f.verdict_lognormal == "lognormal" and f.p_gof < 0.05
    assert f.mu_lognormal == pytest.approx(1.0, abs=0.1) and f.sigma_lognormal == pytest.approx(0.8, abs=0.06)


def test_cutoff_sample():
    rng = np.random.default_rng(8)
    y = _powerlaw(400_000, 1.5, 1.0, rng)
    x = y[rng.random(y.size) < np.exp(-(y - 1.0) / 20.0)][:4000]   # x^-1.5 e^(-x/20) on x >= 1
    f = T.tail_fit(x, xmin=1.0, n_boot=0)
    assert f.preferred == "truncated_power_law"
    assert f.alpha_truncated_power_law == pytest.approx(1.5, abs=0.1)
    assert f.lam_truncated_power_law == pytest.approx(0.05, rel=0.25)


def test_alternative_likelihoods_are_maxima_of_independent_formulas():
    """Pointwise log-likelihoods equal scipy.stats (exponential, lognormal) and an mpmath
    normaliser (cutoff power law), and the fitted parameters are stationary points of them."""
    x = np.random.default_rng(9).lognormal(1.0, 0.8, 2000)
    xmin = 2.0
    t = np.sort(x[x >= xmin])
    pl = T.fit_power_law(x, xmin=xmin)
    lam, ll_e = T._fit_exponential(t, xmin)
    np.testing.assert_allclose(ll_e, stats.expon.logpdf(t - xmin, scale=1 / lam), rtol=1e-12)
    mu, sig, ll_l = T._fit_lognormal(t, xmin, pl.alpha)

    def ll_lognormal(m, s):
        d = stats.lognorm(s=s, scale=math.exp(m))
        return d.logpdf(t) - d.logsf(xmin)
    np.testing.assert_allclose(ll_l, ll_lognormal(mu, sig), rtol=1e-10)
    ll_pl = np.log(pl.alpha - 1) - np.log(xmin) - pl.alpha * np.log(t / xmin)
    a, lc, ll_c = T._fit_cutoff(t, xmin, pl.alpha, ll_pl)

    def ll_cutoff(a_, l_):
        norm = float(mpmath.log(mpmath.gammainc(1 - a_, l_ * xmin)) + (1 - a_) * mpmath.log(1 / l_))
        return -a_ * np.log(t) - l_ * t - norm
    np.testing.assert_allclose(ll_c, ll_cutoff(a, lc), rtol=1e-10)
    for f, p in ((ll_lognormal, (mu, sig)), (ll_cutoff, (a, lc))):
        best = f(*p).sum()
        for k in range(2):
            for sgn in (-1, 1):
                q = list(p)
                q[k] *= 1 + sgn * 1e-3
                assert f(*q).sum() < best


def test_bootstrap_is_deterministic_and_seeded():
    x = _powerlaw(800, 2.3, 1.0, np.random.default_rng(11))
    a = T.tail_fit(x, n_boot=30, seed=4)
    assert a == T.tail_fit(x, n_boot=30, seed=4)
    assert T.tail_fit(x, n_boot=30, seed=np.random.SeedSequence(4)).p_gof == a.p_gof
    assert T.tail_fit(x, n_boot=30, seed=5).p_gof != a.p_gof    # the seed is used
    assert a.as_dict()["p_gof"] == a.p_gof and a.as_dict()["preferred"] == a.preferred


def test_too_few_points_and_bad_input():
    f = T.tail_fit(np.arange(1.0, 40.0), n_boot=10)
    assert f.preferred == "insufficient_data" and math.isnan(f.alpha) and f.n == 39 and f.n_tail == 0
    assert T.fit_power_law(np.arange(1.0, 40.0)) is None
    with pytest.raises(ValueError, match="x: entry 2"):
        T.tail_fit([1.0, 2.0, 0.0, 3.0])
    with pytest.raises(ValueError, match="x: entry 0"):
        T.tail_fit([np.nan, 2.0])
    with pytest.raises(ValueError, match="n_boot"):
        T.tail_fit(np.arange(1.0, 100.0), n_boot=-1)
    with pytest.raises(ValueError, match="xmin"):
        T.tail_fit(np.arange(1.0, 100.0), xmin=-1.0)
    with pytest.raises(ValueError, match="min_tail"):
        T.fit_power_law(np.arange(1.0, 100.0), min_tail=1)


def test_mean_bond_length():
    branch = np.array([[1.8, 0.0], [0.0, 2.0], [1.2, 1.6]])     # lengths 1.8, 2, 2: mean 29/15
    assert T.mean_bond_length(branch) == pytest.approx(29 / 15, rel=1e-15)
    with pytest.raises(ValueError, match="branch"):
        T.mean_bond_length(np.zeros((0, 2)))
    with pytest.raises(ValueError, match="branch"):
        T.mean_bond_length(np.zeros((3, 2)))


@pytest.mark.parametrize("factor", [0.7, 1.3])
def test_rescaled_fit_equals_the_fit_of_the_rescaled_sample(factor):
    rng = np.random.default_rng(5)
    x = np.concatenate([rng.uniform(0.5, 2.0, 400), _powerlaw(600, 2.2, 2.0, rng)])
    got = T.tail_fit(x, n_boot=30, seed=2).rescaled(factor).as_dict()
    want = T.tail_fit(factor * x, n_boot=30, seed=2).as_dict()
    assert set(got) == set(want)
    # an alternative at its power-law limit (R ~ 1e-12): R/s and its p-value are rounding noise
    degenerate = [a for a in T.ALTERNATIVES if abs(want[f"lr_{a}"]) < 1e-6]
    noise = {f"lr_{a}_norm" for a in degenerate} | {f"p_{a}" for a in degenerate}
    for k, v in want.items():
        if k in noise:
            continue
        if isinstance(v, str) or isinstance(v, int):
            assert got[k] == v, k
        else:
            assert got[k] == pytest.approx(v, rel=1e-7, abs=1e-12), k
    assert want["xmin"] == pytest.approx(factor * T.tail_fit(x, n_boot=0).xmin, rel=1e-12)
    with pytest.raises(ValueError, match="factor"):
        T.tail_fit(x, n_boot=0).rescaled(0.0)
