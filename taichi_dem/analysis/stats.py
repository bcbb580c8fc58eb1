"""Cell statistics (paper Figs. 7, 8, 9, 11, 12) and the fits that decide power law vs exponential.

Distributions return dicts of NumPy arrays; fits return plain dicts of floats (plus the string
``preferred``). Fits follow Clauset, Shalizi & Newman (SIAM Rev. 51, 661, 2009):

* power law p(x) = (alpha - 1)/x_min (x/x_min)^-alpha on x >= x_min, alpha by maximum likelihood
  alpha = 1 + n / sum ln(x/x_min), x_min chosen to minimise the Kolmogorov-Smirnov distance;
* shifted exponential p(x) = lam exp(-lam (x - x_min)) on the same tail, lam = 1/mean(x - x_min);
* Vuong's likelihood-ratio test: R = sum (ln p_pl - ln p_exp), normalised R/(sigma sqrt n),
  two-sided p-value erfc(|R| / (sigma sqrt(2 n))). R > 0 favours the power law.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["order_distribution", "volume_distribution", "aspect_distribution", "mean_aspect_ratio",
           "order_volume_scatter", "powerlaw_fit", "exponential_fit", "vuong_test",
           "fit_tail", "cell_statistics"]


def order_distribution(order) -> dict:
    """P(c) (paper Fig. 7): {"c": (K,) int orders present, "P": (K,) probabilities summing to 1}."""
    o = np.asarray(order, dtype=np.int64)
    if o.size == 0:
        return {"c": np.zeros(0, np.int64), "P": np.zeros(0)}
    c, n = np.unique(o, return_counts=True)
    return {"c": c, "P": n / o.size}


def volume_distribution(v_over_vg, bins_per_decade: int = 8) -> dict:
    """P(v_c/v_g) with logarithmic bins (paper Fig. 8).

    Returns {"edges" (K+1,), "centers" (K,) geometric means, "density" (K,) probability density
    per unit v_c/v_g (integrates to 1), "count" (K,)}.
    """
    v = np.asarray(v_over_vg, dtype=np.float64)
    v = v[v > 0]
    if v.size == 0:
        e = np.zeros(1)
        return {"edges": e, "centers": np.zeros(0), "density": np.zeros(0), "count": np.zeros(0, int)}
    lo, hi = np.floor(np.log10(v.min()) * bins_per_decade), np.ceil(np.log10(v.max()) * bins_per_decade)
    hi = max(hi, lo + 1)
    edges = 10.0 ** (np.arange(lo, hi + 1) / bins_per_decade)
    count, _ = np.histogram(v, edges)
    return {"edges": edges, "centers": np.sqrt(edges[1:] * edges[:-1]),
            "density": count / (v.size * np.diff(edges)), "count": count}


def aspect_distribution(aspect_ratio, n_bins: int = 20) -> dict:
    """P(b/a) on [0, 1] (paper Fig. 11): {"edges" (n_bins+1,), "centers", "density", "count"}."""
    a = np.asarray(aspect_ratio, dtype=np.float64)
    edges = np.linspace(0.0, 1.0, n_bins + 1)
    count, _ = np.histogram(a, edges)
    dens = count / (a.size * np.diff(edges)) if a.size else np.zeros(n_bins)
    return {"edges": edges, "centers": 0.5 * (edges[1:] + edges[:-1]), "density": dens, "count": count}


def mean_aspect_ratio(aspect_ratio) -> float:
    """<b/a> (paper Fig. 12); nan without cells."""
    a = np.asarray(aspect_ratio, dtype=np.float64)
    return float(a.mean()) if a.size else float("nan")


def order_volume_scatter(order, v_over_vg) -> dict:
    """c versus v_c/v_g scatter data (paper Fig. 9): {"c" (F,), "v_over_vg" (F,)}."""
    return {"c": np.asarray(order, dtype=np.int64), "v_over_vg": np.asarray(v_over_vg, dtype=np.float64)}


# ----------------------------------------------------------------------------- fits
def _alpha(tail: np.ndarray, xmin: float) -> float:
    return 1.0 + tail.size / np.sum(np.log(tail / xmin))


def _ks_powerlaw(tail: np.ndarray, xmin: float, alpha: float) -> float:
    """KS distance between the sorted tail (n,) and the fitted power-law CDF."""
    n = tail.size
    cdf = 1.0 - (tail / xmin) ** (1.0 - alpha)
    i = np.arange(n)
    return float(max(np.max(np.abs((i + 1) / n - cdf)), np.max(np.abs(i / n - cdf))))


def powerlaw_fit(x, xmin: float | None = None, min_tail: int = 20, max_candidates: int = 200,
                 min_tail_fraction: float = 0.5) -> dict:
    """Continuous power-law MLE with x_min by minimum KS distance (Clauset et al. 2009).

    x: (n,) positive samples (e.g. v_c/v_g). Candidates for x_min are the distinct sample values
    leaving at least max(``min_tail``, ``min_tail_fraction`` * n) points in the tail, thinned to
    at most ``max_candidates`` (evenly spaced in rank). The tail-fraction floor (a deviation from
    plain CSN) stops the KS search from retreating into the last few per cent of an exponential
    sample, where any distribution looks like a steep power law and the Vuong test has no power. Returns {"alpha", "alpha_err" ((alpha-1)/sqrt(n_tail)), "xmin",
    "ks", "n_tail", "n"}; nan entries when there are too few samples.
    """
    v = np.sort(np.asarray(x, dtype=np.float64))
    v = v[v > 0]
    nan = {"alpha": math.nan, "alpha_err": math.nan, "xmin": math.nan, "ks": math.nan,
           "n_tail": 0.0, "n": float(v.size)}
    if v.size < min_tail:
        return nan
    if xmin is None:
        uniq_idx = np.flatnonzero(np.r_[True, v[1:] != v[:-1]])
        need = max(min_tail, int(np.ceil(min_tail_fraction * v.size)))
        uniq_idx = uniq_idx[(v.size - uniq_idx >= need) & (v[uniq_idx] < v[-1])]
        if uniq_idx.size == 0:
            return nan
        if uniq_idx.size > max_candidates:
            uniq_idx = uniq_idx[np.linspace(0, uniq_idx.size - 1, max_candidates).astype(int)]
        best = (math.inf, None)
        for i in uniq_idx:                       # <= max_candidates passes, each O(n)
            tail = v[i:]
            a = _alpha(tail, v[i])
            d = _ks_powerlaw(tail, v[i], a)
            if d < best[0]:
                best = (d, i)
        xmin = float(v[best[1]])
    tail = v[v >= xmin]
    if tail.size < 2 or np.all(tail == xmin):
        return nan
    a = _alpha(tail, xmin)
    return {"alpha": float(a), "alpha_err": float((a - 1) / np.sqrt(tail.size)), "xmin": float(xmin),
            "ks": _ks_powerlaw(tail, xmin, a), "n_tail": float(tail.size), "n": float(v.size)}


def exponential_fit(x, xmin: float) -> dict:
    """Shifted exponential MLE on x >= xmin: {"lam" (1/units of x), "xmin", "ks", "n_tail"}."""
    v = np.sort(np.asarray(x, dtype=np.float64))
    tail = v[v >= xmin]
    if tail.size < 2 or not np.isfinite(xmin):
        return {"lam": math.nan, "xmin": float(xmin), "ks": math.nan, "n_tail": float(tail.size)}
    lam = 1.0 / np.mean(tail - xmin)
    n = tail.size
    cdf = 1.0 - np.exp(-lam * (tail - xmin))
    i = np.arange(n)
    ks = max(np.max(np.abs((i + 1) / n - cdf)), np.max(np.abs(i / n - cdf)))
    return {"lam": float(lam), "xmin": float(xmin), "ks": float(ks), "n_tail": float(n)}


def vuong_test(x, xmin: float, alpha: float, lam: float, significance: float = 0.1) -> dict:
    """Vuong likelihood-ratio test power law vs shifted exponential on x >= xmin.

    Returns {"llr" (sum of log-likelihood ratios), "llr_normalized", "p_value", "preferred":
    "power_law" | "exponential" | "undecided" (undecided when p_value >= significance)}.
    """
    v = np.asarray(x, dtype=np.float64)
    tail = v[v >= xmin]
    n = tail.size
    if n < 2 or not (np.isfinite(alpha) and np.isfinite(lam)):
        return {"llr": math.nan, "llr_normalized": math.nan, "p_value": math.nan, "preferred": "undecided"}
    l_pl = np.log(alpha - 1.0) - np.log(xmin) - alpha * np.log(tail / xmin)
    l_ex = np.log(lam) - lam * (tail - xmin)
    d = l_pl - l_ex
    r = float(d.sum())
    sigma = float(d.std())
    if sigma == 0:
        return {"llr": r, "llr_normalized": math.nan, "p_value": math.nan, "preferred": "undecided"}
    p = math.erfc(abs(r) / (sigma * math.sqrt(2.0 * n)))
    pref = "undecided" if p >= significance else ("power_law" if r > 0 else "exponential")
    return {"llr": r, "llr_normalized": r / (sigma * math.sqrt(n)), "p_value": p, "preferred": pref}


def fit_tail(x, xmin: float | None = None, min_tail: int = 20, min_tail_fraction: float = 0.5) -> dict:
    """Power-law fit, exponential fit on the same tail and Vuong test, flattened into one dict:
    alpha, alpha_err, xmin, ks_powerlaw, n_tail, n, lam, ks_exponential, llr, llr_normalized,
    p_value, preferred."""
    pl = powerlaw_fit(x, xmin=xmin, min_tail=min_tail, min_tail_fraction=min_tail_fraction)
    ex = exponential_fit(x, pl["xmin"])
    vt = vuong_test(x, pl["xmin"], pl["alpha"], ex["lam"])
    return {"alpha": pl["alpha"], "alpha_err": pl["alpha_err"], "xmin": pl["xmin"],
            "ks_powerlaw": pl["ks"], "n_tail": pl["n_tail"], "n": pl["n"], "lam": ex["lam"],
            "ks_exponential": ex["ks"], **vt}


# The volume fits are made on cells with v_c / v_g >= TAIL_XMIN. In a cohesive packing most
# cells are triangles (v_c / v_g = 0.55) and squares (1.27); a free Clauset-Shalizi-Newman x_min
# that must keep half the data lands on that spike, and both models then describe the spike,
# not the tail the paper's claim is about (Fig. 8). Measured on the N = 9000 runs: with x_min = 2
# the test prefers the power law (alpha ~ 1.6) at the first steps and the exponential at the last.
TAIL_XMIN = 2.0


def cell_statistics(result, min_tail: int = 20, xmin: float | None = TAIL_XMIN) -> dict:
    """Per-snapshot statistics of a :class:`taichi_dem.analysis.cells.CellResult` (needs its radius).

    Cells enclosing a floating cluster are excluded from the fits (their area includes the
    cluster). Returns plain floats: aspect_ratio_mean, aspect_ratio_mean_c5 (cells with c >= 5),
    v_over_vg_mean, the volume fit on v_c / v_g >= ``xmin`` (``fit_tail`` keys prefixed by
    ``fit_``; ``xmin=None`` chooses x_min by minimum KS distance).
    """
    keep = ~result.encloses_floating
    v = result.area_over_vg[keep]
    big = keep & (result.order >= 5)
    out = {"aspect_ratio_mean": mean_aspect_ratio(result.aspect_ratio[keep]),
           "aspect_ratio_mean_c5": mean_aspect_ratio(result.aspect_ratio[big]) if big.any() else math.nan,
           "v_over_vg_mean": float(v.mean()) if v.size else math.nan}
    out.update({f"fit_{k}": val for k, val in fit_tail(v, xmin=xmin, min_tail=min_tail).items()})
    return out
