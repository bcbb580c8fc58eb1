"""The paper's six trends tested on an ensemble (``taichi-dem ensemble DIR --trends``).

Each trend is reduced to numbers per run (a fit over the load steps, or a value at a load
step), then to a mean with its 95 % Student-t interval over the runs of a group, or a
difference between two groups with its Welch interval (:mod:`.ensemble`); the verdict follows
from the interval by the rule written next to it, so the reading can be checked and argued
with. A rule that needs an interval says "too few runs" where a group has fewer than two runs.
The rules:

1. e - log p close to a straight line: the quadratic fit e = a + b x + c x^2, x = log10(p_ext),
   per run; "reproduced" when the straight fit leaves R^2 >= R2_STRAIGHT in every run. Friction
   barely changes it: "reproduced" when no load step's difference of e between the two
   frictions exceeds FRICTION_SMALL of the drop of e over the program, else "not reproduced".
2. z depends on friction, lower mu more contacts: z(mu low) - z(mu high) per load step (Welch);
   "reproduced" at the steps where the interval lies above 0, "not reproduced" where it lies
   below, "not distinguishable from scatter" where it holds 0.
3. c = 2z/(z - 2): the largest |c_mean - 2z/(z - 2)| over all runs and load steps (z of the
   cell graph); "reproduced" when below IDENTITY_TOL (Euler's formula on the torus makes it an
   identity of the pruned contact graph).
4. many triangles, large cells early and gone late: P(c = 3) at the first and last load steps
   ("reproduced" when its interval lies above 0.5: most cells are triangles) and the area share
   of the cells of order >= 10, last minus first load step within each run ("reproduced" when
   its interval lies below 0). Whether the large cells are held up by columns of triangles is
   not measured.
5. P(v_c/v_g) a power law with exponent near 2 at low p, towards exponential at the last steps:
   alpha at the first load step ("reproduced" when its interval meets [2 - ALPHA_NEAR,
   2 + ALPHA_NEAR]), and the share of runs whose preferred tail model has a cut-off (the
   exponential or the truncated power law) at the first and at the last load step: "reproduced"
   when it is at least half at the last step and below half at the first (a change from a power
   law to a cut-off), "not reproduced" otherwise (with the reason: a cut-off already at the first
   step, or none at the last).
6. <b/a> increases with p, overall and at fixed order: the slope d<b/a>/d log10(p_ext) per run
   (least squares over the load steps), for all cells and per order class; "reproduced" when its
   interval lies above 0, "not reproduced" below 0, else "not distinguishable from scatter".
"""

from __future__ import annotations

import math

import numpy as np

from taichi_dem.tools.ensemble import (QUANTITIES, Group, RunData, Stat, compared, describe,
                                       group_stats, welch)
from taichi_dem.tools.markdown import table as markdown_table

R2_STRAIGHT = 0.98
FRICTION_SMALL = 0.1
IDENTITY_TOL = 1e-9
ALPHA_NEAR = 0.2
CUTOFF_MODELS = ("exponential", "truncated_power_law")
READ = {1: "reproduced", 0: "not distinguishable from scatter", -1: "not reproduced"}
FEW = "too few runs for an interval (n < 2)"


def _ci(s: Stat) -> str:
    return f"{s.mean:.4g} ± {s.ci95:.2g}" if math.isfinite(s.ci95) else f"{s.mean:.4g}"


def _sign(lo: float, hi: float) -> int:
    """+1 when the interval [lo, hi] lies above 0, -1 below, 0 when it holds 0 (or is nan)."""
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return 0
    return 1 if lo > 0 else -1 if hi < 0 else 0


def _col(run: RunData, name: str) -> np.ndarray:
    return run.table.get(name, np.full(len(run.table["p_ext"]), np.nan))


def _fit(x: np.ndarray, y: np.ndarray, degree: int) -> tuple[np.ndarray, float]:
    """Least-squares polynomial coefficients (highest first) and R^2 of y(x) (finite points)."""
    ok = np.isfinite(x) & np.isfinite(y)
    x, y = x[ok], y[ok]
    if x.size <= degree + 1:
        return np.full(degree + 1, np.nan), math.nan
    c = np.polyfit(x, y, degree)
    ss = float(np.sum((y - y.mean()) ** 2))
    return c, (1.0 - float(np.sum((y - np.polyval(c, x)) ** 2)) / ss) if ss > 0 else math.nan


def _per_run(group: Group, f) -> Stat:
    return describe([f(r) for r in group.runs])


def _friction(group: Group) -> float:
    return float(group.keys.get("physics.friction", group.runs[0].config["physics.friction"]))


def trend_rows(groups: list[Group]) -> list[list[str]]:
    """Rows [trend, group(s), what is measured, value ± 95 % CI, verdict] (module docstring)."""
    rows = []
    pairs = [(a, b) for a, b in compared(groups) if _friction(a) != _friction(b)]
    pairs = [(a, b) if _friction(a) < _friction(b) else (b, a) for a, b in pairs]
    for g in groups:
        x = [np.log10(r.table["p_ext"]) for r in g.runs]
        r2 = [_fit(xi, r.table["e"], 1)[1] for xi, r in zip(x, g.runs)]
        slope = describe([_fit(xi, r.table["e"], 1)[0][0] for xi, r in zip(x, g.runs)])
        curv = describe([_fit(xi, r.table["e"], 2)[0][0] for xi, r in zip(x, g.runs)])
        ok = all(math.isfinite(v) and v >= R2_STRAIGHT for v in r2)
        rows.append(["1 e – log p straight", g.label,
                     "de/dlog10 p; curvature d²e/d(log10 p)²; min R² of the line",
                     f"{_ci(slope)}; {_ci(curv)}; {min(r2):.4f}",
                     READ[1] if ok else f"{READ[-1]} (R² < {R2_STRAIGHT} in a run)"])
    for a, b in pairs:
        sa, sb = group_stats(a), group_stats(b)
        de = [welch(p.stats["e"], q.stats["e"]) for p, q in zip(sa, sb)]
        drop = abs(sa[0].stats["e"].mean - sa[-1].stats["e"].mean)
        k = int(np.nanargmax([abs(d.diff) for d in de]))
        small = abs(de[k].diff) + de[k].ci95 < FRICTION_SMALL * drop
        rows.append(["1 friction barely changes e", f"{b.label} − {a.label}",
                     f"largest Δe (step {k + 1}); drop of e over the program",
                     f"{de[k].diff:.3g} ± {de[k].ci95:.2g}; {drop:.3g}",
                     FEW if not math.isfinite(de[k].ci95) else READ[1] if small else
                     f"{READ[-1]} (Δe + its CI ≥ {FRICTION_SMALL:g} × the drop)"])
        dz = [welch(q.stats["z"], p.stats["z"]) for p, q in zip(sa, sb)]  # low mu minus high mu
        signs = [_sign(d.diff - d.ci95, d.diff + d.ci95) for d in dz]
        steps = {v: [str(i + 1) for i, s in enumerate(signs) if s == v] for v in (1, 0, -1)}
        verdict = ("; ".join(f"{READ[v]} at steps {', '.join(steps[v])}" for v in (1, 0, -1) if steps[v])
                   if all(math.isfinite(d.ci95) for d in dz) else FEW)
        rows.append(["2 lower μ, more contacts", f"{a.label} − {b.label}",
                     "Δz̄ per load step", ", ".join(f"{d.diff:.3f} ± {d.ci95:.2g}" for d in dz), verdict])
    dev = max(float(np.nanmax(np.abs(_col(r, "c_mean") - _col(r, "c_eq2")), initial=0.0))
              for g in groups for r in g.runs)
    rows.append(["3 c̄ = 2z̄/(z̄ − 2)", "all runs", "largest deviation of c̄ from 2z̄/(z̄ − 2), all runs and steps",
                 f"{dev:.2g}", READ[1] if dev < IDENTITY_TOL else READ[-1]])
    for g in groups:
        st = group_stats(g)
        p3 = [s.stats["triangle_fraction"] for s in (st[0], st[-1])]
        many = all(_sign(s.mean - s.ci95 - 0.5, s.mean + s.ci95 - 0.5) == 1 for s in p3)
        rows.append(["4 many triangles", g.label, "P(c = 3) at the first; last step",
                     f"{_ci(p3[0])}; {_ci(p3[1])}",
                     FEW if len(g.runs) < 2 else READ[1] if many else READ[-1]])
        gone = _per_run(g, lambda r: _col(r, "large_cell_area")[-1] - _col(r, "large_cell_area")[0])
        first = describe([_col(r, "large_cell_area")[0] for r in g.runs])
        rows.append(["4 large cells early, gone late", g.label,
                     "area share of c ≥ 10 at the first step; last minus first",
                     f"{_ci(first)}; {_ci(gone)}",
                     FEW if gone.n < 2 else READ[_sign(-gone.mean - gone.ci95, -gone.mean + gone.ci95)]])
        alpha = st[0].stats["tail_alpha"]
        near = (math.isfinite(alpha.ci95) and alpha.mean - alpha.ci95 <= 2 + ALPHA_NEAR
                and alpha.mean + alpha.ci95 >= 2 - ALPHA_NEAR)
        rows.append(["5 power law, α near 2 at low p", g.label, "α at the first step",
                     _ci(alpha), FEW if alpha.n < 2 else READ[1] if near else READ[-1]])
        share = [float(np.nansum([s.stats[f"tail_prefers_{m}"].mean for m in CUTOFF_MODELS]))
                 for s in (st[0], st[-1])]
        rows.append(["5 towards exponential at the last steps", g.label,
                     "share of runs preferring the exponential or truncated power law, first; "
                     "last step", f"{share[0]:.2f}; {share[1]:.2f}",
                     READ[1] if share[1] >= 0.5 > share[0] else
                     f"{READ[-1]} (a cut-off already at the first step)" if share[0] >= 0.5 else
                     f"{READ[-1]} (no cut-off at the last step)"])
        for q in [q for q in QUANTITIES if q.section == "shape" and q.name != "aspect_ratio_mean_c5"]:
            s = describe([_fit(np.log10(r.table["p_ext"]), _col(r, q.name), 1)[0][0] for r in g.runs])
            what = "all cells" if q.name == "aspect_ratio_mean" else q.label
            rows.append([f"6 ⟨b/a⟩ rises with p ({what})", g.label, "d⟨b/a⟩/dlog10 p",
                         _ci(s), FEW if s.n < 2 else READ[_sign(s.mean - s.ci95, s.mean + s.ci95)]])
    return rows


def trends_markdown(groups: list[Group]) -> str:
    """The trend rows as one Markdown table (deterministic)."""
    head = ["trend", "runs", "measured", "value ± 95 % CI", "verdict"]
    return markdown_table(head, trend_rows(groups))
