"""Power-law tails by the full Clauset-Shalizi-Newman method (SIAM Rev. 51, 661 (2009), "CSN"),
for the cell-volume distribution P(v_c/v_g) of the paper's Fig. 8 (continuous data, x > 0).

1. Fit (CSN §3): p(x) = (alpha - 1)/x_min (x/x_min)^-alpha on x >= x_min, alpha by maximum
   likelihood, alpha = 1 + n_tail / sum ln(x/x_min) (CSN eq. 3.1), standard error
   (alpha - 1)/sqrt(n_tail); x_min minimises the Kolmogorov-Smirnov distance
   D = max_x |S(x) - P(x)| between the tail's empirical and fitted CDFs over the
   candidates: every distinct sample value that leaves at least ``min_tail`` points (and is not
   the largest), thinned to at most ``max_candidates`` evenly spaced in rank.
2. Goodness of fit (CSN §4.1): semi-parametric bootstrap. Each synthetic set has n points, each
   drawn with probability n_tail/n from the fitted power law and otherwise uniformly from the
   empirical body x < x_min; it is refitted by the same procedure (x_min search included) and
   p_gof is the fraction of synthetic KS distances >= the observed one. Resolution
   about +-1/sqrt(n_boot) (CSN §4.1: n_boot >= eps^-2 / 4 for an accuracy eps). CSN rule: the
   power law is ruled out when p_gof < 0.1.
3. Alternatives on the same tail x >= x_min (CSN §5), each by maximum likelihood:
   exponential p = lam exp(-lam (x - x_min)) (lam = 1/mean(x - x_min)); lognormal truncated at
   x_min, p = phi((ln x - mu)/sigma) / (x sigma Phi((mu - ln x_min)/sigma)); power law with
   exponential cutoff p = x^-alpha' e^-lam' x / int_x_min^inf t^-alpha' e^-lam' t dt (lam' >= 0,
   alpha' any real; the power law is its lam' = 0 case). Log-likelihood ratio R = sum_i
   (ln p_pl(x_i) - ln p_alt(x_i)) (R > 0 favours the power law), normalised R/(s sqrt n) with s
   the standard deviation of the pointwise differences. p-value: Vuong's two-sided
   erfc(|R| / (s sqrt(2n))) for the non-nested exponential and lognormal (CSN §5);
   chi-square with one degree of freedom, erfc(sqrt(|R|)), for the nested cutoff (CSN §5). Verdict at ``significance`` (0.1): "power_law" when R > 0 and p < significance,
   the alternative when R < 0 and p < significance, else "undecided". The nested test can only
   ever favour the cutoff; the power law is also the sigma -> inf, mu = -(alpha - 1) sigma^2
   limit of the truncated lognormal, so at the lognormal's maximum likelihood R <= 0 too (R ~ 0,
   p ~ 1 on a true power law) and that test, too, can only reject the power law.
   The alternatives are fitted as exponential families on y = ln(x/x_min) >= 0 (convex negative
   log-likelihoods, L-BFGS-B with analytic gradients, normalisers by adaptive quadrature).

Caveat of the free x_min search: on an exponential or lognormal sample it tends to retreat into
the far tail, where a few hundred points over a short range look like a steep power law that
neither the bootstrap nor the likelihood ratios reject at n ~ 3000; to compare models over a
given range, fix ``xmin`` (or raise ``min_tail``).

The overall reading ``TailFit.preferred`` (rule, in this order):

* "insufficient_data": fewer than ``min_tail`` points above every candidate x_min;
* an alternative, when its likelihood-ratio test favours it over the power law; if several do,
  the one with the lowest AIC = 2k - 2 ln L (k = 1 exponential, 2 lognormal, 2 cutoff power
  law; ties in the order exponential, lognormal, truncated_power_law);
* "none" when no alternative is favoured but the bootstrap rules the power law out
  (p_gof < significance);
* "power_law" otherwise (plausible by the bootstrap, or bootstrap not run with n_boot = 0, and
  not beaten by an alternative: CSN's "moderate" or better support).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace

import numpy as np
from scipy import integrate, optimize

__all__ = ["PowerLawFit", "TailFit", "fit_power_law", "tail_fit", "mean_bond_length", "ALTERNATIVES"]

ALTERNATIVES = ("exponential", "lognormal", "truncated_power_law")
_N_PARAMETERS = {"exponential": 1, "lognormal": 2, "truncated_power_law": 2}


@dataclass(frozen=True)
class PowerLawFit:
    """CSN power-law fit: xmin (units of x), alpha, alpha_err = (alpha - 1)/sqrt(n_tail),
    n_tail (points >= xmin), n (all points), ks (KS distance of the tail to the fit)."""

    xmin: float
    alpha: float
    alpha_err: float
    n_tail: int
    n: int
    ks: float


@dataclass(frozen=True)
class TailFit:
    """Power-law fit, bootstrap goodness of fit and likelihood-ratio tests of one sample.

    Fields are plain floats/ints/strings (``as_dict`` for JSON). xmin in the units of x; alpha,
    alpha_err, n_tail, n, ks as :class:`PowerLawFit`; p_gof the bootstrap p-value (nan when
    n_boot = 0), n_boot; fitted alternatives: lam_exponential (1/units of x), mu_lognormal and
    sigma_lognormal (of ln x), alpha_truncated_power_law and lam_truncated_power_law (1/units of
    x); per alternative ``alt``: lr_<alt> (R = ln L_pl - ln L_alt), lr_<alt>_norm, p_<alt> and
    verdict_<alt>; significance; preferred (module docstring).
    """

    xmin: float
    alpha: float
    alpha_err: float
    n_tail: int
    n: int
    ks: float
    p_gof: float
    n_boot: int
    lam_exponential: float
    mu_lognormal: float
    sigma_lognormal: float
    alpha_truncated_power_law: float
    lam_truncated_power_law: float
    lr_exponential: float
    lr_exponential_norm: float
    p_exponential: float
    verdict_exponential: str
    lr_lognormal: float
    lr_lognormal_norm: float
    p_lognormal: float
    verdict_lognormal: str
    lr_truncated_power_law: float
    lr_truncated_power_law_norm: float
    p_truncated_power_law: float
    verdict_truncated_power_law: str
    significance: float
    preferred: str

    def as_dict(self) -> dict:
        """All fields as a dict of Python floats, ints and strings."""
        return asdict(self)

    def rescaled(self, factor: float) -> TailFit:
        """The fit of the sample ``factor`` * x, from this fit of x (factor > 0).

        Every step of the analysis is scale-covariant: the x_min candidates are the same ranks,
        the KS distances, alpha and its error, the likelihood ratios and their tests do not
        change, and the bootstrap draws the same sets scaled (same seed), so p_gof does not
        either; x_min and the cut-off scales follow: xmin * f, lam / f, mu + ln f. Equal to
        refitting to rounding (tests/test_tailfit.py) at none of the cost (the bootstrap is
        ~0.1 s per set at 8000 cells)."""
        f = float(factor)
        if not (math.isfinite(f) and f > 0):
            raise ValueError(f"factor: {factor!r}; must be finite and > 0")
        return replace(self, xmin=self.xmin * f, lam_exponential=self.lam_exponential / f,
                       mu_lognormal=self.mu_lognormal + math.log(f),
                       lam_truncated_power_law=self.lam_truncated_power_law / f)


# ----------------------------------------------------------------------------- input
def _sample(x) -> np.ndarray:
    """Sorted float64 copy of x (n,), all finite and > 0, or ValueError."""
    v = np.asarray(x, dtype=np.float64)
    if v.ndim != 1:
        raise ValueError(f"x: shape {v.shape}; expected a 1-D sample (n,)")
    bad = ~np.isfinite(v) | (v <= 0)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(f"x: entry {i} is {v[i]!r}; a power-law sample must be finite and > 0")
    return np.sort(v)


def _check_options(min_tail, max_candidates, xmin, n_boot=0, significance=0.1) -> None:
    if int(min_tail) != min_tail or min_tail < 2:
        raise ValueError(f"min_tail: {min_tail!r}; must be an integer >= 2")
    if int(max_candidates) != max_candidates or max_candidates < 1:
        raise ValueError(f"max_candidates: {max_candidates!r}; must be an integer >= 1")
    if xmin is not None and not (np.isfinite(xmin) and xmin > 0):
        raise ValueError(f"xmin: {xmin!r}; must be None (search) or a finite number > 0")
    if int(n_boot) != n_boot or n_boot < 0:
        raise ValueError(f"n_boot: {n_boot!r}; must be an integer >= 0 (0 skips the bootstrap)")
    if not 0.0 < significance < 1.0:
        raise ValueError(f"significance: {significance!r}; must lie in (0, 1)")


# ----------------------------------------------------------------------------- power law
def _candidates(v: np.ndarray, min_tail: int, max_candidates: int) -> np.ndarray:
    """Start indices (C,) in sorted v of the x_min candidates (module docstring)."""
    idx = np.flatnonzero(np.r_[True, v[1:] != v[:-1]])
    idx = idx[(v.size - idx >= min_tail) & (v[idx] < v[-1])]
    if idx.size > max_candidates:
        idx = idx[np.linspace(0, idx.size - 1, max_candidates).astype(np.int64)]
    return idx


def _scan(logv: np.ndarray, idx: np.ndarray, logx: np.ndarray):
    """MLE alpha (C,) and KS distance (C,) of the tails v[i:] for i in idx of sorted v (logv = ln v)
    with ln x_min = logx (C,). One pass per candidate over its tail, in place: with
    G_k = m F(v_k) - k (m = tail size, k = 0..m-1 its ranks), D = max(1 - min G, max G) / m."""
    n = logv.size
    suffix = np.cumsum(logv[::-1])[::-1]
    nt = n - idx
    alpha = 1.0 + nt / (suffix[idx] - nt * logx)
    rank = np.arange(n, dtype=np.float64)
    ks = np.empty(idx.size)
    buf = np.empty(n)
    for j, i in enumerate(idx):
        m = int(nt[j])
        g = buf[:m]
        np.subtract(logv[i:], logx[j], out=g)
        g *= 1.0 - alpha[j]
        np.expm1(g, out=g)                             # -F = (x/x_min)^(1-alpha) - 1
        g *= -m
        g -= rank[:m]
        ks[j] = max(1.0 - g.min(), g.max()) / m
    return alpha, ks


def _fit_sorted(v: np.ndarray, xmin: float | None, min_tail: int, max_candidates: int) -> PowerLawFit | None:
    """Power-law fit of sorted v; None when no admissible tail exists."""
    logv = np.log(v)
    if xmin is None:
        idx = _candidates(v, min_tail, max_candidates)
        if idx.size == 0:
            return None
        alpha, ks = _scan(logv, idx, logv[idx])
        best = int(np.argmin(ks))
        i, a, d = int(idx[best]), float(alpha[best]), float(ks[best])
    else:
        i = int(np.searchsorted(v, xmin, side="left"))
        if v.size - i < min_tail or v[i] == v[-1]:
            return None
        alpha, ks = _scan(logv, np.array([i]), np.array([math.log(xmin)]))
        a, d = float(alpha[0]), float(ks[0])
    nt = v.size - i
    return PowerLawFit(xmin=float(v[i]) if xmin is None else float(xmin), alpha=a,
                       alpha_err=(a - 1.0) / math.sqrt(nt), n_tail=int(nt), n=int(v.size), ks=d)


def fit_power_law(x, xmin: float | None = None, min_tail: int = 50,
                  max_candidates: int = 200) -> PowerLawFit | None:
    """CSN power-law fit of a sample x (n,) > 0 (module docstring, step 1).

    xmin: None searches it by minimum KS distance; a number fixes it (units of x). Returns None
    when fewer than ``min_tail`` points lie above every candidate (or the fixed xmin).
    """
    _check_options(min_tail, max_candidates, xmin)
    return _fit_sorted(_sample(x), xmin, int(min_tail), int(max_candidates))


def _bootstrap(v: np.ndarray, fit: PowerLawFit, search: bool, min_tail: int, max_candidates: int,
               n_boot: int, seed) -> float:
    """CSN §4.1 semi-parametric bootstrap p-value (module docstring, step 2)."""
    rng = np.random.default_rng(seed)
    body = v[v < fit.xmin]
    q = fit.n_tail / fit.n if body.size else 1.0
    exceed = 0
    for _ in range(n_boot):
        n_pl = int(rng.binomial(fit.n, q))
        pl = fit.xmin * (1.0 - rng.random(n_pl)) ** (-1.0 / (fit.alpha - 1.0))
        syn = np.sort(np.concatenate([pl, body[rng.integers(0, body.size, fit.n - n_pl)]]))
        f = _fit_sorted(syn, None if search else fit.xmin, min_tail, max_candidates)
        exceed += f is None or f.ks >= fit.ks         # a synthetic set with no tail fits no better
    return exceed / n_boot


# ----------------------------------------------------------------------------- alternatives
def _fit_exponential(t: np.ndarray, xmin: float):
    lam = 1.0 / np.mean(t - xmin)
    return lam, np.log(lam) - lam * (t - xmin)


def _normaliser(logw, ystar: float, slope: float, curv: float, stats):
    """ln Z and E[s(y)] for s in ``stats`` of the weight exp(logw(y)) on y >= 0, Z its integral.

    The weight must be log-concave with its maximum on [0, inf) at ``ystar``, where logw has
    derivative ``slope`` (<= 0; 0 at an interior maximum) and second derivative -``curv``. It is
    integrated in pieces around ystar of width W = 1/max(-slope, sqrt(curv)), scaled by its
    maximum (no overflow for any parameters).
    """
    top = logw(ystar)

    def weight(y):
        arg = logw(y) - top
        return math.exp(arg) if arg > -745.0 else 0.0

    width = 1.0 / max(-slope, math.sqrt(curv))
    lo, hi = max(0.0, ystar - 40.0 * width), ystar + 40.0 * width
    near = [(a, b) for a, b in ((lo, ystar), (ystar, hi)) if b > a]
    far = [(a, b) for a, b in ((0.0, lo), (hi, math.inf)) if b > a]

    def integral(f):
        core = sum(integrate.quad(f, a, b, epsabs=0.0, epsrel=1e-12, limit=200)[0] for a, b in near)
        tol = 1e-15 * abs(core)      # absolute: a far piece that vanishes needs no relative accuracy
        return core + sum(integrate.quad(f, a, b, epsabs=tol, epsrel=1e-12, limit=200)[0] for a, b in far)

    z = integral(weight)
    means = [integral(lambda y, s=s: s(y) * w if (w := weight(y)) else 0.0) / z for s in stats]
    return top + math.log(z), means


def _lognormal_normaliser(e1: float, e2: float):
    """ln Z, E[y], E[y^2] for the weight exp(e1 y + e2 y^2), e2 < 0, on y = ln(x/x_min) >= 0."""
    ystar = max(0.0, -e1 / (2.0 * e2))
    return _normaliser(lambda y: e1 * y + e2 * y * y, ystar, e1 + 2.0 * e2 * ystar, -2.0 * e2,
                       (lambda y: y, lambda y: y * y))


def _cutoff_normaliser(alpha: float, z: float):
    """ln I, E[y], E[e^y - 1] for I = int_0^inf exp((1 - alpha) y - z (e^y - 1)) dy, z > 0.

    With u = x/x_min = e^y, I = int_1^inf u^-alpha e^(-z (u - 1)) du is the cutoff power law's
    normaliser in units of x_min.
    """
    b = 1.0 - alpha
    ystar = math.log(b / z) if b > z else 0.0
    return _normaliser(lambda y: b * y - z * math.expm1(min(y, 700.0)), ystar, b - z * math.exp(ystar),
                       z * math.exp(ystar), (lambda y: y, lambda y: math.expm1(min(y, 700.0))))


def _minimise(nll, starts, bounds):
    """L-BFGS-B from the best of ``starts`` of a smooth convex ``nll`` returning (value, gradient)."""
    x0 = min(starts, key=lambda p: nll(p)[0])
    res = optimize.minimize(nll, x0, jac=True, method="L-BFGS-B", bounds=bounds,
                            options={"ftol": 1e-15, "gtol": 1e-11, "maxiter": 500})
    return float(res.x[0]), float(res.x[1])


def _fit_lognormal(t: np.ndarray, xmin: float, alpha_pl: float):
    """Truncated-lognormal MLE: mu, sigma of ln x and the pointwise ln p (n,).

    In y = ln(x/x_min) the truncated lognormal is the exponential family exp(e1 y + e2 y^2 - ln Z)
    / x with e2 = -1/(2 sigma^2), e1 = (mu - ln x_min)/sigma^2, so the negative log-likelihood
    is convex in (e1, e2). Its e2 -> 0 limit is the power law of exponent 1 - e1, which is one of
    the starts (the lognormal likelihood is never below the power law's, up to 1e-12 in e2)."""
    y = np.log(t / xmin)
    y1, y2 = float(y.mean()), float(np.mean(y * y))

    def nll(p):
        lnz, (ey, ey2) = _lognormal_normaliser(p[0], p[1])
        return -p[0] * y1 - p[1] * y2 + lnz, np.array([ey - y1, ey2 - y2])

    var = max(y2 - y1 * y1, 1e-300)
    e2_max = -1e-12 / y2
    e1, e2 = _minimise(nll, [np.array([1.0 - alpha_pl, 1e3 * e2_max]), np.array([y1 / var, -0.5 / var])],
                       [(None, None), (None, e2_max)])
    lnz = _lognormal_normaliser(e1, e2)[0]
    sig2 = -0.5 / e2
    return e1 * sig2 + math.log(xmin), math.sqrt(sig2), e1 * y + e2 * y * y - lnz - np.log(t)


def _fit_cutoff(t: np.ndarray, xmin: float, alpha_pl: float, ll_pl: np.ndarray):
    """Power law with exponential cutoff, MLE of (alpha', z = lam' x_min) over |alpha'| <= 50,
    1e-12 <= z <= 1e8: alpha', lam' and the pointwise ln p (n,). The negative log-likelihood is
    convex in (alpha', z) (exponential family); when the optimum is the z -> 0 boundary the power
    law itself is returned (lam' = 0)."""
    u = t / xmin
    y1, u1 = float(np.mean(np.log(u))), float(np.mean(u - 1.0))

    def nll(p):
        lni, (ey, et) = _cutoff_normaliser(p[0], p[1])
        return p[0] * y1 + p[1] * u1 + lni, np.array([y1 - ey, u1 - et])

    a, z = _minimise(nll, [np.array([alpha_pl, 1e-3 / u1]), np.array([0.0, 1.0 / u1])],
                     [(-50.0, 50.0), (1e-12, 1e8)])
    ll = -a * np.log(u) - z * (u - 1.0) - _cutoff_normaliser(a, z)[0] - math.log(xmin)
    if ll.sum() <= ll_pl.sum():
        return alpha_pl, 0.0, ll_pl
    return a, z / xmin, ll


def _lr_test(ll_pl: np.ndarray, ll_alt: np.ndarray, nested: bool, significance: float, alt: str):
    """(R, R normalised, p, verdict) of power law vs ``alt`` (module docstring, step 3)."""
    d = ll_pl - ll_alt
    r, n, s = float(d.sum()), d.size, float(d.std())
    norm = r / (s * math.sqrt(n)) if s > 0 else 0.0
    if nested:
        p = math.erfc(math.sqrt(abs(r)))
    else:
        p = math.erfc(abs(r) / (s * math.sqrt(2.0 * n))) if s > 0 else 1.0
    verdict = "undecided" if p >= significance else ("power_law" if r > 0 else alt)
    return r, norm, p, verdict


# ----------------------------------------------------------------------------- entry points
def _insufficient(n: int, n_boot: int, significance: float) -> TailFit:
    nan = math.nan
    alts = {}
    for alt in ALTERNATIVES:
        alts.update({f"lr_{alt}": nan, f"lr_{alt}_norm": nan, f"p_{alt}": nan, f"verdict_{alt}": "undecided"})
    return TailFit(xmin=nan, alpha=nan, alpha_err=nan, n_tail=0, n=n, ks=nan, p_gof=nan, n_boot=n_boot,
                   lam_exponential=nan, mu_lognormal=nan, sigma_lognormal=nan,
                   alpha_truncated_power_law=nan, lam_truncated_power_law=nan, **alts,
                   significance=significance, preferred="insufficient_data")


def tail_fit(x, xmin: float | None = None, min_tail: int = 50, max_candidates: int = 200,
             n_boot: int = 200, seed: int | np.random.SeedSequence = 0,
             significance: float = 0.1) -> TailFit:
    """Full CSN analysis of a sample x (n,), all finite and > 0 (e.g. v_c/v_g of the cells).

    xmin: None searches it (module docstring, step 1); a number fixes it, and the bootstrap then
        refits with that fixed xmin too.
    min_tail: fewest points a tail may have (default 50); max_candidates: most x_min values tried.
    n_boot: bootstrap sets for p_gof (default 200: resolution +-0.07; 0 skips it, p_gof = nan).
    seed: seed of the ``numpy.random.Generator`` of the bootstrap (same seed, same p_gof).
    significance: level of the likelihood-ratio verdicts and of the p_gof rule (default 0.1).

    Returns a :class:`TailFit`; preferred = "insufficient_data" (all numbers nan) when no
    admissible tail exists. Raises ValueError for a non-positive or non-finite sample or options.
    """
    _check_options(min_tail, max_candidates, xmin, n_boot, significance)
    v = _sample(x)
    fit = _fit_sorted(v, xmin, int(min_tail), int(max_candidates))
    if fit is None:
        return _insufficient(int(v.size), int(n_boot), float(significance))
    p_gof = (_bootstrap(v, fit, xmin is None, int(min_tail), int(max_candidates), int(n_boot), seed)
             if n_boot else math.nan)
    t = v[v >= fit.xmin]
    ll_pl = math.log(fit.alpha - 1.0) - math.log(fit.xmin) - fit.alpha * np.log(t / fit.xmin)
    lam, ll_exp = _fit_exponential(t, fit.xmin)
    mu, sigma, ll_ln = _fit_lognormal(t, fit.xmin, fit.alpha)
    a_c, lam_c, ll_c = _fit_cutoff(t, fit.xmin, fit.alpha, ll_pl)
    ll = {"exponential": ll_exp, "lognormal": ll_ln, "truncated_power_law": ll_c}
    tests, favoured = {}, []
    for alt in ALTERNATIVES:
        r, norm, p, verdict = _lr_test(ll_pl, ll[alt], alt == "truncated_power_law", significance, alt)
        tests.update({f"lr_{alt}": r, f"lr_{alt}_norm": norm, f"p_{alt}": p, f"verdict_{alt}": verdict})
        if verdict == alt:
            favoured.append((2 * _N_PARAMETERS[alt] - 2.0 * float(ll[alt].sum()), len(favoured), alt))
    if favoured:
        preferred = min(favoured)[2]
    elif p_gof < significance:                          # False for nan (bootstrap not run)
        preferred = "none"
    else:
        preferred = "power_law"
    return TailFit(xmin=fit.xmin, alpha=fit.alpha, alpha_err=fit.alpha_err, n_tail=fit.n_tail, n=fit.n,
                   ks=fit.ks, p_gof=float(p_gof), n_boot=int(n_boot), lam_exponential=float(lam),
                   mu_lognormal=mu, sigma_lognormal=sigma, alpha_truncated_power_law=float(a_c),
                   lam_truncated_power_law=float(lam_c), **tests, significance=float(significance),
                   preferred=preferred)


def mean_bond_length(branch) -> float:
    """Mean contact branch length l = mean |branch| (m) of a snapshot, i.e. 2R minus the mean
    overlap: the bond of the bond-normalised cell volumes v_c / (pi (l/2)^2) (their tail is
    :meth:`TailFit.rescaled` by (2R/l)^2) and of the elliptical-polygon model of Fig. 9. Unlike
    v_g = pi R^2 it follows the bonds as they shorten under load.

    branch: (M, 2) contact branch vectors in m, M >= 1. Raises ValueError for bad shapes, no
    contacts or l <= 0."""
    d = np.asarray(branch, dtype=np.float64)
    if d.ndim != 2 or d.shape[1] != 2 or d.shape[0] == 0:
        raise ValueError(f"branch: shape {d.shape}; expected (M, 2) contact branch vectors in m, M >= 1")
    length = float(np.mean(np.hypot(d[:, 0], d[:, 1])))
    if not (np.isfinite(length) and length > 0):
        raise ValueError(f"branch: mean length {length!r} m; must be finite and > 0")
    return length
