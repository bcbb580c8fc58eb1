"""Cell statistics (paper Figs. 7, 8, 9, 11, 12): distributions and the per-snapshot summary.

Distributions return dicts of NumPy arrays. :func:`cell_statistics` gathers what is kept per
load step: the mean aspect ratio b/a by both shape estimators (the area second-moment tensor of
:mod:`~taichi_dem.analysis.cells` and the vertex ellipse of :mod:`~taichi_dem.analysis.shape`),
overall, for c >= 5 and per order class (3, 4, 5, 6, 7-9, >= 10), and the Clauset-Shalizi-Newman
tail fit of the cell volumes (:func:`taichi_dem.analysis.tailfit.tail_fit`, the one fit
implementation), of v_c / v_g and of v_c normalised by the snapshot's mean bond length.
"""

from __future__ import annotations

import math

import numpy as np

from taichi_dem.analysis.shape import DEFAULT_ORDER_BINS, ba_by_order
from taichi_dem.analysis.tailfit import mean_bond_length, tail_fit

__all__ = ["order_distribution", "volume_distribution", "aspect_distribution", "mean_aspect_ratio",
           "order_volume_scatter", "ba_table", "cell_statistics", "ESTIMATORS"]

# the shape estimators, by the name the cells file and ``cells --json`` give them
ESTIMATORS = ("area_tensor", "vertex_ellipse")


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


def ba_table(order, aspect_ratio: dict, bins=DEFAULT_ORDER_BINS) -> dict:
    """<b/a> per order class for several estimators of the same cells.

    order: (F,) cell orders; aspect_ratio: {estimator name: (F,) b/a}. Returns {bin label ("3",
    "7-9", ">=10", ...): {"lo", "hi" (inclusive order bounds, hi = -1 open), "count",
    <name>: mean b/a (nan if empty), <name>_sem: its standard error (nan below 2 cells)}}.
    """
    out = {}
    for name, ratio in aspect_ratio.items():
        ob = ba_by_order(order, ratio, bins)
        for k, label in enumerate(ob.label):
            entry = out.setdefault(label, {"lo": int(ob.lo[k]), "hi": int(ob.hi[k]),
                                           "count": int(ob.count[k])})
            entry[name] = float(ob.mean[k])
            entry[f"{name}_sem"] = float(ob.sem[k])
    return out


def cell_statistics(result, ellipse_aspect_ratio, branch, n_boot: int = 200, seed: int = 0) -> dict:
    """Per-snapshot statistics of a :class:`taichi_dem.analysis.cells.CellResult` (needs its radius).

    ellipse_aspect_ratio: (F,) b/a of the vertex ellipse of each cell
    (:func:`taichi_dem.analysis.shape.cell_ellipses`); branch: (M, 2) contact branch vectors of the
    snapshot, m (their mean length l is the bond of the second tail fit). Cells enclosing a floating cluster are left out (their area includes the
    cluster). Returns aspect_ratio_mean, aspect_ratio_mean_c5 (c >= 5; area tensor),
    ellipse_aspect_ratio_mean, ellipse_aspect_ratio_mean_c5 (vertex ellipse), v_over_vg_mean,
    bond_length_mean (m; nan without contacts), ba_by_order (:func:`ba_table`, both estimators),
    tail (the :class:`~taichi_dem.analysis.tailfit.TailFit` of v_c / v_g as a dict) and tail_bond
    (of v_c / (pi (l/2)^2), l the mean bond length). n_boot, seed: the bootstrap of both fits.
    """
    keep = ~result.encloses_floating
    order = result.order[keep]
    area_tensor, vertex_ellipse = ESTIMATORS
    ratios = {area_tensor: result.aspect_ratio[keep],
              vertex_ellipse: np.asarray(ellipse_aspect_ratio, dtype=np.float64)[keep]}
    big = order >= 5
    v = result.area_over_vg[keep]
    tail = tail_fit(v, n_boot=n_boot, seed=seed)
    bond = mean_bond_length(branch) if len(branch) else math.nan
    out = {"aspect_ratio_mean": mean_aspect_ratio(ratios[area_tensor]),
           "aspect_ratio_mean_c5": mean_aspect_ratio(ratios[area_tensor][big]),
           "ellipse_aspect_ratio_mean": mean_aspect_ratio(ratios[vertex_ellipse]),
           "ellipse_aspect_ratio_mean_c5": mean_aspect_ratio(ratios[vertex_ellipse][big]),
           "v_over_vg_mean": float(v.mean()) if v.size else math.nan,
           "bond_length_mean": bond,
           "ba_by_order": ba_table(order, ratios),
           "tail": tail.as_dict(),
           # v_c / (pi (l/2)^2) = (v_c / v_g) (2R / l)^2: the same fit rescaled (TailFit.rescaled)
           "tail_bond": (tail.rescaled((2.0 * result.radius / bond) ** 2) if len(branch)
                         else tail_fit(np.zeros(0))).as_dict()}
    return out
